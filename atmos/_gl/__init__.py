"""Headless rendering through the generated GLSL shader (see :mod:`atmos._gl._render`)."""

from ._render import *  # noqa: F403
from ._render import _VERTEX_SHADER, _VERTEX_VERSION, atmosphere_scissor  # noqa: F401
from ._render import __all__  # noqa: F401
