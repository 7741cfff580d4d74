"""Fitting atmosphere parameters to images (least squares through the JAX renderer).

The fitting API arrives with the "Fitting" issue; this package exists so that the
distribution layout (``atmos`` renders, ``fitting`` fits) is fixed from the start.
"""
