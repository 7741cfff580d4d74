"""A Shadertoy image shader run headlessly, to check the Shadertoy export."""

from __future__ import annotations

import numpy as np

from .._glsl import shadertoy_harness
from ._context import gl_context
from ._programs import _VERTEX_SHADER, _VERTEX_VERSION, _read, _set


def render_shadertoy(source: str, width: int, height: int, time: float = 0.0) -> np.ndarray:
    """Run a Shadertoy image shader (e.g. ``generate_shader("shadertoy")``) headlessly
    through :func:`atmos._glsl.shadertoy_harness`; returns its (height, width, 4) output,
    row 0 the top."""
    ctx = gl_context()
    program = ctx.program(vertex_shader=_VERTEX_VERSION["webgl"] + _VERTEX_SHADER, fragment_shader=shadertoy_harness(source))
    resources = [program]
    try:
        vao = ctx.vertex_array(program, [])
        colour = ctx.texture((width, height), 4, dtype="f4")
        framebuffer = ctx.framebuffer(color_attachments=[colour])
        resources += [vao, colour, framebuffer]
        _set(program, "iResolution", np.array([width, height, 1.0], dtype=np.float32))
        _set(program, "iTime", np.float32(time))
        framebuffer.use()
        ctx.viewport = (0, 0, width, height)
        vao.render(vertices=3)
        ctx.finish()
        return np.ascontiguousarray(_read(framebuffer, 0, width, height)[::-1])
    finally:
        for resource in reversed(resources):
            resource.release()
