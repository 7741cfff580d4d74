"""The compiled programs (made once per configuration and cached), their uniforms, and reading back
a framebuffer's colour attachment."""

from __future__ import annotations

import numpy as np

from .. import _schema
from .._errors import InputError
from .._glsl import (
    generate_direct_tiles_shader,
    generate_shader,
    generate_sky_view_shader,
    generate_table_shader,
    with_defines,
)
from .._integrator import SCATTERINGS, glsl_scheme_index
from .._rgb import rgb_atmosphere
from ._context import _FP64, gl_context

_VERTEX_SHADER = """
// One triangle that covers the viewport: vertices (-1, -1), (3, -1), (-1, 3).
void main() {
  vec2 corner = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(corner * 2.0 - 1.0, 0.0, 1.0);
}
"""
_VERTEX_VERSION = {"glsl": "#version 330 core\n", "webgl": "#version 300 es\nprecision highp float;\n"}

# What the split draws' lookup leaves outside its scissor box (atmosphere_scissor): the rays that miss
# the atmosphere, no light and transmittance 1 (sky_view_radiance's), and depth 0.5 (not flagged).
_MISS_FILL = """
layout(location = 0) out vec4 frag_color;
layout(location = 1) out vec4 frag_transmittance;
void main() {
  frag_color = vec4(0.0, 0.0, 0.0, 1.0);
  frag_transmittance = vec4(1.0);
}
"""
#: (program, vertex array) by configuration, compiled once on the process's context.
_programs: dict = {}


def _quadrature_define(quadrature: str) -> str:
    """The ``#define`` that picks the image shader's quadrature: ``ATMOS_QUADRATURE`` is the scheme's
    :func:`atmos._integrator.glsl_scheme_index` (atmos._glsl._source._quadrature_defines)."""
    return f"ATMOS_QUADRATURE {glsl_scheme_index(quadrature)}"


def _program(target: str, ray_texture: bool, exact_fma: bool, quadrature: str = "midpoint", scattering: str = "single",
             table: str | None = None, mode: str = "direct", direct_pixels: bool = True, sky_view_pass: int = 0,
             physics: tuple[str, ...] = (), tiles: bool = False):
    r"""The compiled (program, vertex array) of one configuration: a table pass (``table`` one of
    :data:`atmos._glsl.TABLE_PASSES`), the sky-view or cells pass (``"sky_view"``, ``"sky_view_cells"``)
    or the split draws' tiles pass (``"direct_tiles"``) or, with ``table=None``, the image shader (with
    ``sky_view_pass=2`` and ``tiles``, over the tile vertex shader: atmos._glsl._direct_tiles); made on
    first use, then reused. ``physics``: the ``#define``\ s of :func:`shader_physics` (none: every term
    compiled in)."""
    key = (target, ray_texture, exact_fma, quadrature, scattering, table, mode, direct_pixels, sky_view_pass, physics,
           tiles)
    if key not in _programs:
        if target not in _VERTEX_VERSION:
            raise InputError("target", f"the GL backend renders the glsl and webgl targets, not {target!r}")
        vertex = _VERTEX_VERSION[target] + _VERTEX_SHADER
        if table == "direct_tiles":
            fragment = generate_direct_tiles_shader(target, "tiles")
        elif table in ("sky_view", "sky_view_cells"):
            fragment = with_defines(generate_sky_view_shader(target, cells=table == "sky_view_cells"),
                                    f"ATMOS_SCATTERING {SCATTERINGS.index(scattering)}")
        elif table is not None:
            fragment = generate_table_shader(table, target)
        else:
            fragment = with_defines(generate_shader(target, mode=mode), _quadrature_define(quadrature),
                                    f"ATMOS_SCATTERING {SCATTERINGS.index(scattering)}")
            if mode == "tables":
                fragment = with_defines(fragment, f"SKY_VIEW_DIRECT {int(direct_pixels)}", f"SKY_VIEW_PASS {sky_view_pass}")
                if sky_view_pass == 2 and tiles:
                    vertex = generate_direct_tiles_shader(target, "vertex")
        if physics:
            fragment = with_defines(fragment, *physics)
        if ray_texture:
            fragment = with_defines(fragment, "ATMOS_RAY_TEXTURE")
        if exact_fma:
            fragment = with_defines(fragment, "ATMOS_EXACT_FMA", extensions=(_FP64,))
        ctx = gl_context()
        program = ctx.program(vertex_shader=vertex, fragment_shader=fragment)
        _programs[key] = (program, ctx.vertex_array(program, []))
    return _programs[key]


def shader_physics(atmosphere) -> tuple[str, ...]:
    r"""The ``#define``\ s that compile out the terms ``atmosphere`` does not need, as
    :class:`atmos.internal.Physics` leaves them out of the JAX programs: ``ATMOS_OZONE 0`` where
    ``K_O`` is 0 in all three channels (its density lengths would multiply 0: integrals.glsl) and
    ``ATMOS_SPECTRAL_AEROSOL 0`` where ``angstrom_exponent`` is 0 (the factor would be 1) and
    ``ATMOS_TWO_LOBES 0`` where ``g2_weight`` is 0 (the second Mie lobe would weigh 0: both in
    atmosphere.glsl). Either way every bit of the image is the same; the programs are cheaper on a
    CPU rasteriser, which runs both sides of a uniform branch. The viewer's ``physicsDefines`` is
    this function in JavaScript.

    Examples
    --------
    >>> from atmos import preset
    >>> shader_physics(preset("earth"))
    ('ATMOS_OZONE 0', 'ATMOS_SPECTRAL_AEROSOL 0', 'ATMOS_TWO_LOBES 0')
    >>> shader_physics(preset("earth_full", angstrom_exponent=1.3, g2_weight=0.2))
    ('ATMOS_OZONE 1', 'ATMOS_SPECTRAL_AEROSOL 1', 'ATMOS_TWO_LOBES 1')
    """
    rgb = rgb_atmosphere(atmosphere)
    ozone = bool(np.any(np.asarray(rgb.K_O) != 0.0))
    spectral = bool(np.asarray(rgb.angstrom_exponent) != 0.0)
    two_lobes = bool(np.asarray(rgb.g2_weight) != 0.0)
    return (f"ATMOS_OZONE {int(ozone)}", f"ATMOS_SPECTRAL_AEROSOL {int(spectral)}", f"ATMOS_TWO_LOBES {int(two_lobes)}")


def _miss_fill(target: str):
    """The vertex array of the split draws' fill (``_MISS_FILL``), made once per target."""
    key = ("miss_fill", target)
    if key not in _programs:
        ctx = gl_context()
        program = ctx.program(vertex_shader=_VERTEX_VERSION[target] + _VERTEX_SHADER,
                              fragment_shader=_VERTEX_VERSION[target] + _MISS_FILL)
        _programs[key] = (program, ctx.vertex_array(program, []))
    return _programs[key][1]


def _set(program, name: str, value) -> None:
    # The GLSL compiler drops uniforms that the shader does not use (e.g. the camera basis
    # when rays come from a texture); setting those is not an error.
    if name in program:
        array = np.asarray(value)
        program[name].value = array.item() if array.shape == () else tuple(array.tolist())


def _set_atmosphere(program, atmosphere) -> None:
    """Every ``u_<key>`` uniform of ``atmosphere`` in the shaders' three channels (a spectral
    atmosphere through :func:`atmos.rgb_atmosphere`: the one place where the GL backend takes it)."""
    atmosphere = rgb_atmosphere(atmosphere)
    for p in _schema.PARAMETERS:
        _set(program, f"u_{p.key}", np.asarray(getattr(atmosphere, p.key), dtype=np.float32))


def _read(framebuffer, attachment: int, width: int, height: int) -> np.ndarray:
    data = framebuffer.read(components=4, attachment=attachment, dtype="f4")
    return np.frombuffer(data, dtype=np.float32).reshape(height, width, 4)


def draw_once(target: str, fragment_shader: str, width: int, height: int, uniforms: dict) -> np.ndarray:
    """Compile ``fragment_shader`` for ``target``'s vertex shader (uncached: a one-off check),
    set ``uniforms``, draw the full-screen triangle into a fresh RGBA32F target and return its
    (height, width, 4) texels, row 0 the top; every GL object is released."""
    ctx = gl_context()
    program = ctx.program(vertex_shader=_VERTEX_VERSION[target] + _VERTEX_SHADER, fragment_shader=fragment_shader)
    resources = [program]
    try:
        vao = ctx.vertex_array(program, [])
        colour = ctx.texture((width, height), 4, dtype="f4")
        framebuffer = ctx.framebuffer(color_attachments=[colour])
        resources += [vao, colour, framebuffer]
        for name, value in uniforms.items():
            _set(program, name, value)
        framebuffer.use()
        ctx.viewport = (0, 0, width, height)
        vao.render(vertices=3)
        ctx.finish()
        return np.ascontiguousarray(_read(framebuffer, 0, width, height)[::-1])
    finally:
        for resource in reversed(resources):
            resource.release()
