"""A Shadertoy image shader run headlessly, to check the Shadertoy export."""

from __future__ import annotations

import numpy as np

from .._glsl import shadertoy_harness
from ._programs import draw_once


def render_shadertoy(source: str, width: int, height: int, time: float = 0.0) -> np.ndarray:
    """Run a Shadertoy image shader (e.g. ``generate_shader("shadertoy")``) headlessly
    through :func:`atmos._glsl.shadertoy_harness`; returns its (height, width, 4) output,
    row 0 the top."""
    uniforms = {"iResolution": np.array([width, height, 1.0], dtype=np.float32), "iTime": np.float32(time)}
    return draw_once("webgl", shadertoy_harness(source), width, height, uniforms)
