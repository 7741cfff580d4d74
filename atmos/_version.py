"""The package version, in a leaf module that any module can import."""

__version__ = "0.1.0"
