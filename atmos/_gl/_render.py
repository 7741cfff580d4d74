"""The renderer: an image through the generated GLSL shader, headlessly.

The ``glsl`` (or ``webgl``) shader from :func:`atmos.generate_shader` is drawn over one
full-screen triangle into two RGBA32F colour attachments, radiance and transmittance, which are
read back and flipped so that row 0 is the top of the image, as in :func:`atmos.render`.
``scattering="multiple"`` first runs the table passes (:func:`atmos._gl.render_tables`) and binds
the last three to the main shader; the tables mode runs, each frame, the sky-view pass before the
image (:func:`_sky_view_setup`, :func:`_draw_sky_view`) and on llvmpipe splits the image into two
draws (:func:`_draw_image`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from .._camera import Camera
from .._errors import InputError, SceneError
from .._glsl import (
    MAX_SHADER_SUN_STEPS,
    MAX_VIEW_STEPS,
    REALTIME_TABLES,
    SHADER_MODES,
    SKY_VIEW_SIZE,
    SKY_VIEW_TEXTURES,
    TABLE_PASSES,
    TABLE_UNIFORMS,
    VIEW_TABLES,
    direct_tile_grid,
)
from .._render import check_outside_planet, check_quadrature, check_scattering, check_steps, scaled_sun_direction
from ._context import _exact_fma_default, gl_context
from ._geometry import atmosphere_scissor, camera_uniforms
from ._programs import _miss_fill, _program, _read, _set, _set_atmosphere, shader_physics
from ._tables import render_tables

#: Texture units of the tables mode: unit 0 is the ray texture's, then the sky-view table's three
#: textures (read by the image shader), then the tables its pass reads.
_SKY_VIEW_UNITS = {name: 1 + k for k, name in enumerate(SKY_VIEW_TEXTURES)}
_TABLE_UNITS = {name: 1 + len(SKY_VIEW_TEXTURES) + k for k, name in enumerate(TABLE_PASSES)}
#: The cells pass's flags (split_draws), after those; then the lookup's transmittance, which the tiles pass
#: reads, and the tiles, which the second draw's vertex shader reads (atmos._glsl._direct_tiles).
_CELLS_UNIT = 1 + len(SKY_VIEW_TEXTURES) + len(TABLE_PASSES)
_IMAGE_TRANSMITTANCE_UNIT = _CELLS_UNIT + 1
_TILES_UNIT = _CELLS_UNIT + 2


def render_glsl(
    atmosphere,
    camera: Camera,
    sun_direction,
    *,
    view_steps: int = 16,
    sun_steps: int = 8,
    quadrature: str = "midpoint",
    scattering: str = "single",
    return_transmittance: bool = False,
    directions=None,
    target: str = "glsl",
    exact_fma: bool | None = None,
    timed_frames: int = 0,
    mode: str = "direct",
    direct_pixels: bool = True,
    split_draws: bool = True,
    direct_tiles: bool = False,
):
    """Render an image through the generated GLSL shader, headlessly (float32).

    Parameters
    ----------
    atmosphere, camera, sun_direction, view_steps, sun_steps, quadrature, scattering, return_transmittance
        As for :func:`atmos.render`; steps at most 512 (view) and 256 (sun; 64 for gauss),
        the shader's loop bounds. ``scattering="multiple"`` runs the table passes
        (:func:`render_tables`) before the image. The shader has three channels: a spectral
        atmosphere is rendered as :func:`atmos.rgb_atmosphere` makes it (680, 550, 440 nm).
    directions
        Optional (height, width, 3) unit view directions (row 0 the top), fed to the shader
        as a float texture instead of the rays it computes from the camera uniforms; the
        origin is still ``camera.position``.
    target
        ``"glsl"`` or ``"webgl"`` (both compile on a desktop context).
    exact_fma
        Compile with ``ATMOS_EXACT_FMA``: the shader's ``mad()`` (the ray-sphere
        discriminants and dot products) is evaluated with one rounding, as XLA evaluates
        the JAX renderer on CPUs with FMA; Mesa's llvmpipe otherwise rounds the products
        first (see docs/glsl.md). Needs the ``glsl`` target and ``GL_ARB_gpu_shader_fp64``.
        The default: where both are there and this CPU has FMA, in the direct mode; never in the
        tables mode, whose error is the table's interpolation (~1e-3, far above a rounding) and
        whose frames it slows (double-precision products in every pixel's ray tests).
    timed_frames
        Draw this many more frames after the first, each ended by ``ctx.finish()``, and
        return their wall-clock seconds as a third value (for benchmarks; the table passes
        run once, before the first frame, and are not counted: time them with
        :func:`render_tables`). In the tables mode a frame is the sky-view pass and the image.
    mode
        ``"direct"`` (the default; the reference): the shader marches each pixel's ray with
        the quadrature and steps given. ``"tables"``: the table passes of
        :data:`atmos._glsl.REALTIME_TABLES` run once, then each frame the sky-view pass
        (:func:`atmos._glsl.generate_sky_view_shader`, :data:`atmos._glsl.SKY_VIEW_SIZE`
        texels into three RGBA32F textures) and the image shader of
        ``generate_shader(mode="tables")``, which looks every pixel up in it;
        ``view_steps``, ``sun_steps`` and ``quadrature`` are then checked but not used.
    direct_pixels
        Tables mode only: integrate directly the pixels whose texels straddle the planet's
        shadow (the default; p99 ≤ 1 % against JAX), or leave them to the lookup
        (``#define SKY_VIEW_DIRECT 0``: faster on llvmpipe, up to ~20 % off at p99 from space).
    split_draws
        Tables mode with ``direct_pixels``: draw the image twice, the lookup of every pixel
        (``SKY_VIEW_PASS 1``, which flags the pixels to integrate directly in a depth buffer) and
        then their direct integral (``SKY_VIEW_PASS 2``) under the depth test (the default: llvmpipe
        skips the unflagged pixels' shading), or once, with the direct integral in a branch
        (``SKY_VIEW_PASS 0``, what the viewer draws on a GPU; on llvmpipe every pixel pays for the branch).
    direct_tiles
        Split draws only: the second draw over only the screen tiles that hold a flagged pixel, found
        by a tiles pass (what the viewer draws on SwiftShader, which shades every pixel a draw covers:
        atmos._glsl._direct_tiles), instead of one triangle over the image (the default: on llvmpipe,
        whose early depth test skips the unflagged pixels, the tiles pass only adds a wait).

    Returns
    -------
    (height, width, 3) float32 radiance, or ``(radiance, transmittance)``; then the list of
    frame times if ``timed_frames``.
    """
    quadrature, scattering, view_steps, sun_steps = _checked_settings(quadrature, scattering, mode, view_steps,
                                                                      sun_steps)
    sun = scaled_sun_direction(sun_direction)
    check_outside_planet(atmosphere, camera.position[None])
    width, height = camera.width, camera.height
    ctx = gl_context()
    limit = int(ctx.info["GL_MAX_TEXTURE_SIZE"])
    if max(width, height) > limit:
        raise SceneError("camera.width", f"the GLSL backend renders at most {limit} pixels a side, got {width}×{height}")
    exact_fma = _exact_fma_default(target, False if exact_fma is None and mode == "tables" else exact_fma)
    # The image's draws: one program, or in the tables mode with direct_pixels two (SKY_VIEW_PASS 1, the lookup,
    # which flags the pixels to integrate directly in the depth buffer, then 2, their direct integral under the
    # depth test): llvmpipe runs a branch's code for every pixel, but skips the pixels that fail an early depth test.
    two_draws = mode == "tables" and bool(direct_pixels) and bool(split_draws)
    physics = shader_physics(atmosphere)
    tiles = two_draws and bool(direct_tiles)
    draws = [_program(target, directions is not None, exact_fma, quadrature, scattering, mode=mode,
                      direct_pixels=bool(direct_pixels), sky_view_pass=k, physics=physics, tiles=tiles)
             for k in ((1, 2) if two_draws else (0,))]
    programs = [program for program, _ in draws]
    sun32 = _sun32(sun)
    _set_frame_uniforms(programs, camera, sun32, view_steps, sun_steps)

    resources = []
    times = []
    sky_view = None  # the tables mode's (program, vao, framebuffer, cells)
    try:
        if mode == "tables":
            sky_view = _sky_view_setup(atmosphere, camera, sun32, target, exact_fma, scattering, programs, resources,
                                       cells=two_draws, physics=physics)
        elif scattering == "multiple":
            _bind_view_tables(atmosphere, target, exact_fma, programs[0], resources)
        # After the passes, which use the same uniform names in their own programs.
        for program in programs:
            _set_atmosphere(program, atmosphere)
        if directions is not None:
            _bind_ray_texture(directions, width, height, programs, resources)
        framebuffer, split = _image_framebuffer(atmosphere, camera, target, two_draws, tiles, draws, resources)
        framebuffer.use()
        ctx.viewport = (0, 0, width, height)
        for frame in range(1 + timed_frames):
            start = time.perf_counter()
            if sky_view is not None:
                _draw_sky_view(sky_view, framebuffer, width, height)
            _draw_image(framebuffer, draws, split, width, height)
            ctx.finish()
            if frame:
                times.append(time.perf_counter() - start)
        # Rows come back bottom-up (OpenGL's origin); flip so row 0 is the top.
        radiance = _read(framebuffer, 0, width, height)[::-1, :, :3]
        trans = _read(framebuffer, 1, width, height)[::-1, :, :3]
    finally:
        for resource in reversed(resources):
            resource.release()
    radiance, trans = np.ascontiguousarray(radiance), np.ascontiguousarray(trans)
    result = (radiance, trans) if return_transmittance else radiance
    return (result, times) if timed_frames else result


def _checked_settings(quadrature: str, scattering: str, mode: str, view_steps: int, sun_steps: int):
    """(quadrature, scattering, view_steps, sun_steps) checked as :func:`atmos.render` checks them, and
    within the shader's loop bounds; an unknown ``mode`` is an InputError."""
    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    if mode not in SHADER_MODES:
        raise InputError("mode", f"unknown shader mode {mode!r} (known: {', '.join(SHADER_MODES)})")
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    max_sun = MAX_SHADER_SUN_STEPS[quadrature]
    if view_steps > MAX_VIEW_STEPS or sun_steps > max_sun:
        raise SceneError(
            "view_steps" if view_steps > MAX_VIEW_STEPS else "sun_steps",
            f"the GLSL backend allows at most {MAX_VIEW_STEPS} view and {max_sun} sun steps ({quadrature}), "
            f"got {view_steps}×{sun_steps}",
        )
    return quadrature, scattering, view_steps, sun_steps


def _sun32(sun):
    """The unit sun direction in float32, normalised after rounding as render_rays normalises it."""
    import jax.numpy as jnp

    sun32 = jnp.asarray(sun, dtype=jnp.float32)
    return sun32 / jnp.linalg.norm(sun32)


def _set_frame_uniforms(programs, camera: Camera, sun32, view_steps: int, sun_steps: int) -> None:
    """The camera, viewport, sun and step uniforms of the image programs."""
    for program in programs:
        for name, value in camera_uniforms(camera).items():
            _set(program, name, value)
        _set(program, "u_resolution", np.array([camera.width, camera.height], dtype=np.float32))
        _set(program, "u_sun_direction", np.asarray(sun32, dtype=np.float32))
        _set(program, "u_view_steps", np.int32(view_steps))
        _set(program, "u_sun_steps", np.int32(sun_steps))


def _bind_view_tables(atmosphere, target: str, exact_fma: bool, program, resources: list) -> None:
    """The direct mode of ``scattering="multiple"``: run the table passes and bind the tables the image
    shader reads (:data:`atmos._glsl.VIEW_TABLES`) to units 1, 2, 3 (unit 0 is the ray texture's)."""
    tables = render_tables(atmosphere, target=target, exact_fma=exact_fma)
    resources += list(tables.values())
    for unit, name in enumerate(VIEW_TABLES, start=1):
        tables[name].use(location=unit)
        _set(program, TABLE_UNIFORMS[name], np.int32(unit))


def _bind_ray_texture(directions, width: int, height: int, programs, resources: list) -> None:
    """``directions`` (height, width, 3) as the float texture ``u_ray_directions`` on unit 0."""
    rays = np.ascontiguousarray(directions, dtype=np.float32)
    if rays.shape != (height, width, 3):
        raise SceneError("directions", f"must be ({height}, {width}, 3), got {rays.shape}")
    ray_texture = gl_context().texture((width, height), 3, rays.tobytes(), dtype="f4")
    resources.append(ray_texture)
    ray_texture.use(location=0)
    for program in programs:
        _set(program, "u_ray_directions", np.int32(0))


def _image_framebuffer(atmosphere, camera: Camera, target: str, two_draws: bool, tiles: bool, draws, resources: list):
    """The image's framebuffer (radiance and transmittance, RGBA32F; with ``two_draws`` a depth buffer
    for the flags) and the split draws' :class:`_Split` (``None`` without ``two_draws``; with ``tiles``
    the tiles pass's)."""
    ctx = gl_context()
    width, height = camera.width, camera.height
    colour = ctx.texture((width, height), 4, dtype="f4")
    transmittance = ctx.texture((width, height), 4, dtype="f4")
    resources += [colour, transmittance]
    depth = None
    split = None
    if two_draws:  # the flags of the pixels to integrate directly
        depth = ctx.depth_renderbuffer((width, height))
        resources.append(depth)
        # From space the lookup draws only the box around the atmosphere; a fill draw writes the rest.
        scissor = atmosphere_scissor(camera, float(atmosphere.atmosphere_radius))
        split = _Split(scissor, _miss_fill(target) if scissor is not None else None)
        if tiles:  # the tiles pass reads the lookup's transmittance (its alpha: the flags), a texel a tile
            grid = direct_tile_grid(width, height)
            tile_flags = ctx.texture(grid, 1, dtype="f4")
            tile_flags.filter = (ctx.NEAREST, ctx.NEAREST)
            tiles_framebuffer = ctx.framebuffer(color_attachments=[tile_flags])
            resources += [tile_flags, tiles_framebuffer]
            tiles_program, tiles_vao = _program(target, False, False, table="direct_tiles")
            for program in (tiles_program, draws[1][0]):
                _set(program, "u_image_transmittance", np.int32(_IMAGE_TRANSMITTANCE_UNIT))
                _set(program, "u_resolution", np.array([width, height], dtype=np.float32))
                _set(program, "u_direct_tiles", np.int32(_TILES_UNIT))
            transmittance.use(location=_IMAGE_TRANSMITTANCE_UNIT)
            tile_flags.use(location=_TILES_UNIT)
            split = split._replace(tiles=tiles_vao, tiles_framebuffer=tiles_framebuffer, grid=grid)
    framebuffer = ctx.framebuffer(color_attachments=[colour, transmittance], depth_attachment=depth)
    resources.append(framebuffer)
    return framebuffer, split


class _Split(NamedTuple):
    """The split draws' state: the lookup's scissor box (``None``: the whole image) and the fill draw
    of the rest; with ``direct_tiles`` the tiles pass (vertex array, framebuffer) and its (columns,
    rows)."""

    scissor: tuple[int, int, int, int] | None
    fill: object
    tiles: object = None
    tiles_framebuffer: object = None
    grid: tuple[int, int] = (0, 0)


def _draw_sky_view(sky_view, framebuffer, width: int, height: int) -> None:
    """The tables mode's per-frame pass (and the cells pass), then back to the image's framebuffer."""
    ctx = gl_context()
    _, sky_vao, sky_framebuffer, cells = sky_view
    sky_framebuffer.use()
    ctx.viewport = (0, 0, *SKY_VIEW_SIZE)
    sky_vao.render(vertices=3)
    if cells is not None:
        cells[1].use()
        cells[0].render(vertices=3)
    framebuffer.use()
    ctx.viewport = (0, 0, width, height)


def _draw_image(framebuffer, draws, split: _Split | None, width: int, height: int) -> None:
    """The image: one draw over a cleared framebuffer, or with ``split`` the split draws (the lookup,
    then the direct integral of the flagged pixels under the depth test; with the tiles, over the
    flagged tiles only: atmos._glsl._direct_tiles)."""
    ctx = gl_context()
    if split is None:
        framebuffer.clear(0.0, 0.0, 0.0, 0.0)
        draws[0][1].render(vertices=3)
        return
    # No clear (4 ms at 1280×720 on llvmpipe): the first draw writes every pixel's colour and depth.
    ctx.enable(ctx.DEPTH_TEST)
    ctx.depth_func = "1"  # always: the lookup writes every pixel's flag
    if split.scissor is not None:
        split.fill.render(vertices=3)  # depth 0.5: not flagged
        ctx.scissor = split.scissor
    draws[0][1].render(vertices=3)
    ctx.depth_func = "<"  # depth 0.5 < 1: only the flagged pixels
    if split.tiles is None:
        draws[1][1].render(vertices=3)
    else:
        ctx.scissor = None
        ctx.disable(ctx.DEPTH_TEST)
        split.tiles_framebuffer.use()
        ctx.viewport = (0, 0, *split.grid)
        split.tiles.render(vertices=3)
        framebuffer.use()
        ctx.viewport = (0, 0, width, height)
        ctx.enable(ctx.DEPTH_TEST)
        draws[1][1].render(vertices=6, instances=split.grid[0] * split.grid[1])
    ctx.scissor = None
    ctx.disable(ctx.DEPTH_TEST)


def _sky_view_setup(atmosphere, camera: Camera, sun32, target: str, exact_fma: bool, scattering: str, image_programs,
                    resources: list, cells: bool = False, physics: tuple[str, ...] = ()):
    """The tables mode's one-off work: the table passes, the sky-view program with its uniforms and
    inputs bound, its three RGBA32F textures (bound for the image programs) and with ``cells`` the
    cells pass (split_draws; the textures then filtered LINEAR for the SKY_VIEW_PASS 1 lookup);
    returns (program, vao, framebuffer, None or (cells vao, cells framebuffer)). Everything it makes
    is appended to ``resources``."""
    ctx = gl_context()
    tables = render_tables(atmosphere, target=target, exact_fma=exact_fma, names=REALTIME_TABLES[scattering])
    resources += list(tables.values())
    program, vao = _program(target, False, exact_fma, scattering=scattering, table="sky_view", physics=physics)
    _set_atmosphere(program, atmosphere)
    _set(program, "u_camera_position", np.asarray(camera_uniforms(camera)["u_camera_position"], dtype=np.float32))
    _set(program, "u_sun_direction", np.asarray(sun32, dtype=np.float32))
    for name, texture in tables.items():
        texture.use(location=_TABLE_UNITS[name])
        # The image program reads the multiple-scattering tables too, where it integrates directly.
        for reader in (program, *image_programs):
            _set(reader, TABLE_UNIFORMS[name], np.int32(_TABLE_UNITS[name]))
    textures = []
    for name in SKY_VIEW_TEXTURES:
        texture = ctx.texture(SKY_VIEW_SIZE, 4, dtype="f4")
        # texelFetch (the one draw, the cells pass) ignores the filter; SKY_VIEW_PASS 1 filters.
        texture.filter = (ctx.LINEAR, ctx.LINEAR) if cells else (ctx.NEAREST, ctx.NEAREST)
        texture.repeat_x = texture.repeat_y = False
        resources.append(texture)
        textures.append(texture)
        texture.use(location=_SKY_VIEW_UNITS[name])
        for image_program in image_programs:
            _set(image_program, name, np.int32(_SKY_VIEW_UNITS[name]))
    framebuffer = ctx.framebuffer(color_attachments=textures)
    resources.append(framebuffer)
    cells_pass = None
    if cells:
        cells_program, cells_vao = _program(target, False, exact_fma, scattering=scattering, table="sky_view_cells")
        for name in SKY_VIEW_TEXTURES:
            _set(cells_program, name, np.int32(_SKY_VIEW_UNITS[name]))
        flags = ctx.texture(SKY_VIEW_SIZE, 1, dtype="f4")
        flags.filter = (ctx.NEAREST, ctx.NEAREST)
        resources.append(flags)
        flags.use(location=_CELLS_UNIT)
        for image_program in image_programs:
            _set(image_program, "u_sky_view_cells", np.int32(_CELLS_UNIT))
        cells_framebuffer = ctx.framebuffer(color_attachments=[flags])
        resources.append(cells_framebuffer)
        cells_pass = (cells_vao, cells_framebuffer)
    return program, vao, framebuffer, cells_pass


def frame_times(atmosphere, camera: Camera, sun_direction, *, mode: str = "direct", frames: int = 5,
                **kwargs) -> list[float]:
    """Wall-clock seconds of ``frames`` frames of :func:`render_glsl` after a first, untimed one
    (each ended by ``ctx.finish()``; in the tables mode the sky-view pass and the image, the
    per-frame cost; the table passes run once before). Keyword arguments go to :func:`render_glsl`
    (``view_steps``, ``sun_steps``, ``scattering``, ``exact_fma``, ...). For benchmarks."""
    if frames < 1:
        raise InputError("frames", f"must be at least 1, got {frames}")
    _, times = render_glsl(atmosphere, camera, sun_direction, mode=mode, timed_frames=frames, **kwargs)
    return times



def render_scene_glsl(scene, **kwargs):
    """:func:`render_glsl` of an :class:`atmos.Scene` (keyword arguments are passed on)."""
    kwargs = {"view_steps": scene.view_steps, "sun_steps": scene.sun_steps, "quadrature": scene.quadrature,
              "scattering": scene.scattering, **kwargs}
    return render_glsl(scene.atmosphere, scene.camera, scene.sun_direction, **kwargs)
