"""The table passes of ``scattering="multiple"`` run on the GL context, and their textures read back.

The four passes (:func:`atmos._glsl.generate_table_shader`: transmittance, the Mie phase's moments
λ_l, the moments Ψ_lm of the light of orders ≥ 2, the sky's irradiance of the ground) each render
into an RGBA32F texture one fragment per texel (:func:`render_tables`); :func:`glsl_tables` reads
them back for comparison with :func:`atmos._render.atmosphere_tables`.
"""

from __future__ import annotations

import time

import numpy as np

from .._errors import InputError
from .._glsl import TABLE_PASSES, TABLE_UNIFORMS, table_shape
from .._integrator import REALTIME_TABLE_SIZES
from ._context import _exact_fma_default, gl_context
from ._programs import _program, _set, _set_atmosphere


def render_tables(atmosphere, *, target: str = "glsl", exact_fma: bool | None = None, times: list | None = None,
                  names: tuple[str, ...] = TABLE_PASSES) -> dict:
    """Run the table passes of ``scattering="multiple"`` for ``atmosphere``.

    Each pass draws a full-screen triangle into an RGBA32F texture of
    :func:`atmos._glsl.table_shape` texels (one fragment per texel), reading the textures of
    the passes before it through ``texelFetch``.

    Parameters
    ----------
    atmosphere
        The :class:`atmos.Atmosphere` (its values go in as float32 uniforms; a spectral one's
        as :func:`atmos.rgb_atmosphere` makes them).
    target, exact_fma
        As for :func:`render_glsl`.
    times
        If a list, each pass's wall-clock seconds (ended by ``ctx.finish()``) are appended.
    names
        The passes to run, a prefix of :data:`atmos._glsl.TABLE_PASSES` (the tables mode of
        single scattering needs only ``("transmittance",)``).

    Returns
    -------
    ``{name: moderngl.Texture}`` for every pass in ``names``; the caller releases them.
    """
    if tuple(names) != TABLE_PASSES[:len(names)]:
        raise InputError("names", f"must be a prefix of {TABLE_PASSES}, got {tuple(names)}")
    ctx = gl_context()
    exact_fma = _exact_fma_default(target, exact_fma)
    textures: dict = {}
    try:
        for name in names:
            program, vao = _program(target, False, exact_fma, table=name)
            _set_atmosphere(program, atmosphere)
            for unit, earlier in enumerate(textures):
                textures[earlier].use(location=unit)
                _set(program, TABLE_UNIFORMS[earlier], np.int32(unit))
            width, height = table_shape(name)
            texture = ctx.texture((width, height), 4, dtype="f4")
            texture.filter = (ctx.NEAREST, ctx.NEAREST)
            textures[name] = texture
            framebuffer = ctx.framebuffer(color_attachments=[texture])
            try:
                framebuffer.use()
                ctx.viewport = (0, 0, width, height)
                start = time.perf_counter()
                vao.render(vertices=3)
                ctx.finish()
                if times is not None:
                    times.append(time.perf_counter() - start)
            finally:
                framebuffer.release()
    except BaseException:
        for texture in textures.values():
            texture.release()
        raise
    return textures


def glsl_tables(atmosphere, **kwargs) -> dict[str, np.ndarray]:
    """The table passes' textures read back as arrays shaped like
    :func:`atmos._render.atmosphere_tables`' fields: transmittance (n_r, n_μ, 3), mie_moments
    (3,), multiple (n_h, n_μs, 6, 3), irradiance (n_μs, 3). Keyword arguments go to
    :func:`render_tables`."""
    textures = render_tables(atmosphere, **kwargs)
    try:
        out = {}
        for name, texture in textures.items():
            width, height = texture.size
            texels = np.frombuffer(texture.read(), dtype=np.float32).reshape(height, width, 4)[..., :3]
            # Texture rows are the second index j: table[i, j] = texel (i, j) = texels[j, i].
            table = np.ascontiguousarray(texels.transpose(1, 0, 2))
            if name == "multiple":
                # Texel (l n_h + i, j) is [i, j, l]: split the columns into the moments' blocks.
                moments = width // REALTIME_TABLE_SIZES.multiple[0]
                table = np.ascontiguousarray(table.reshape(moments, -1, height, 3).transpose(1, 2, 0, 3))
            elif name == "irradiance":
                table = table[:, 0]
            elif name == "mie_moments":
                table = table[0, 0]  # channel l is λ_l
            out[name] = table
        return out
    finally:
        for texture in textures.values():
            texture.release()
