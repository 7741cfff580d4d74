"""Headless rendering through the generated GLSL shader: moderngl on an EGL context.

- :mod:`._context`: the process's context (made on first use; moderngl is imported only then, so
  the rest of atmos works without it), what the host and the driver offer;
- :mod:`._programs`: the compiled programs (cached; the terms an atmosphere does not need compiled
  out, :func:`shader_physics`), their uniforms, reading back;
- :mod:`._geometry`: the camera uniforms, the shader's own rays, the scissor box of the atmosphere;
- :mod:`._tables`: the table passes of ``scattering="multiple"`` and their textures read back;
- :mod:`._render`: :func:`render_glsl`, an image (the direct and the tables modes), and its frame times;
- :mod:`._shadertoy`: a Shadertoy image shader run headlessly.
"""

from ._context import GLUnavailableError, gl_context, gl_info, host_has_fma
from ._geometry import atmosphere_scissor, camera_uniforms, glsl_camera_rays
from ._programs import (
    _VERTEX_SHADER,  # noqa: F401 (white-box tests and benchmarks compile their own fragment shaders)
    _VERTEX_VERSION,  # noqa: F401
    shader_physics,
)
from ._render import frame_times, render_glsl, render_scene_glsl
from ._shadertoy import render_shadertoy
from ._tables import glsl_tables, render_tables

__all__ = ["GLUnavailableError", "gl_context", "gl_info", "host_has_fma", "render_glsl", "render_scene_glsl",
           "render_shadertoy", "render_tables", "glsl_tables", "camera_uniforms", "glsl_camera_rays", "frame_times",
           "atmosphere_scissor", "shader_physics"]
