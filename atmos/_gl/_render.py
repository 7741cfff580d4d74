"""Headless rendering through the generated GLSL shader: moderngl on an EGL context.

With no display, ``moderngl.create_standalone_context(backend="egl")`` gives an OpenGL
context on whatever EGL driver is installed (on a CPU-only machine, Mesa's llvmpipe;
Debian packages ``libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri``). The ``glsl`` (or
``webgl``) shader from :func:`atmos.generate_shader` is drawn over one full-screen triangle
into two RGBA32F colour attachments, radiance and transmittance, which are read back and
flipped so that row 0 is the top of the image, as in :func:`atmos.render`.

``scattering="multiple"`` first runs the four table passes
(:func:`atmos._glsl.generate_table_shader`: transmittance, the Mie phase's moments λ_l, the
moments Ψ_lm of the light of orders ≥ 2, the sky's irradiance of the ground), each into an
RGBA32F texture one fragment per texel, and binds the last three to the main shader
(:func:`render_tables`; :func:`glsl_tables` reads them back for comparison with
:func:`atmos._render.atmosphere_tables`).

moderngl is imported only when a context is first needed, so the rest of atmos works
without it.
"""

from __future__ import annotations

import numpy as np

from .. import _schema
from .._camera import Camera
from .._errors import InputError, SceneError
from .._glsl import (
    MAX_GAUSS_SUN_STEPS,
    MAX_SUN_STEPS,
    MAX_VIEW_STEPS,
    REALTIME_TABLES,
    SHADER_MODES,
    SKY_VIEW_SIZE,
    SKY_VIEW_TEXTURES,
    TABLE_PASSES,
    TABLE_UNIFORMS,
    VIEW_TABLES,
    generate_shader,
    generate_sky_view_shader,
    generate_table_shader,
    table_shape,
    with_defines,
)
from .._integrator import DEFAULT_TABLE_SIZES, QUADRATURES, SCATTERINGS
from .._render import check_outside_planet, check_quadrature, check_scattering, check_steps, scaled_sun_direction

__all__ = ["GLUnavailableError", "gl_context", "gl_info", "host_has_fma", "render_glsl", "render_scene_glsl",
           "render_shadertoy", "render_tables", "glsl_tables", "camera_uniforms", "glsl_camera_rays", "frame_times"]

#: Texture units of the tables mode: unit 0 is the ray texture's, then the sky-view table's three
#: textures (read by the image shader), then the tables its pass reads.
_SKY_VIEW_UNITS = {name: 1 + k for k, name in enumerate(SKY_VIEW_TEXTURES)}
_TABLE_UNITS = {name: 1 + len(SKY_VIEW_TEXTURES) + k for k, name in enumerate(TABLE_PASSES)}
#: The cells pass's flags (split_draws), after those.
_CELLS_UNIT = 1 + len(SKY_VIEW_TEXTURES) + len(TABLE_PASSES)

_VERTEX_SHADER = """
// One triangle that covers the viewport: vertices (-1, -1), (3, -1), (-1, 3).
void main() {
  vec2 corner = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(corner * 2.0 - 1.0, 0.0, 1.0);
}
"""
_VERTEX_VERSION = {"glsl": "#version 330 core\n", "webgl": "#version 300 es\nprecision highp float;\n"}

_FP64 = "GL_ARB_gpu_shader_fp64"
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
#: Margin of atmosphere_scissor's cone [rad] (~2 pixels of the 45° space view at 720 rows): the
#: shader's rays, and JAX's, differ from its float64 projection by far less.
_SCISSOR_MARGIN = 2e-3
_context = None
_programs: dict = {}


class GLUnavailableError(InputError):
    """No OpenGL context could be made (moderngl missing, or no working EGL driver)."""

    def __init__(self, reason: str):
        super().__init__("--backend glsl", reason)


def gl_context():
    """The process's headless moderngl context (made on first use, then reused).

    Raises
    ------
    GLUnavailableError
        If moderngl is not installed or EGL cannot create a context.
    """
    global _context
    if _context is None:
        try:
            import moderngl
        except ImportError:
            raise GLUnavailableError("needs moderngl (pip install moderngl)") from None
        try:
            _context = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as e:  # moderngl raises plain Exceptions for EGL failures
            first = (str(e).strip().splitlines() or ["unknown error"])[0]
            raise GLUnavailableError(
                f"cannot create a headless OpenGL context through EGL ({first}); "
                "install libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"
            ) from None
    return _context


def gl_info() -> dict[str, str]:
    """Vendor, renderer and version strings of the context."""
    info = gl_context().info
    return {k: str(info[k]) for k in ("GL_VENDOR", "GL_RENDERER", "GL_VERSION")}


def _program(target: str, ray_texture: bool, exact_fma: bool, quadrature: str = "midpoint", scattering: str = "single",
             table: str | None = None, mode: str = "direct", direct_pixels: bool = True, sky_view_pass: int = 0):
    key = (target, ray_texture, exact_fma, quadrature, scattering, table, mode, direct_pixels, sky_view_pass)
    if key not in _programs:
        if target not in _VERTEX_VERSION:
            raise InputError("target", f"the GL backend renders the glsl and webgl targets, not {target!r}")
        if table in ("sky_view", "sky_view_cells"):
            fragment = with_defines(generate_sky_view_shader(target, cells=table == "sky_view_cells"),
                                    f"ATMOS_SCATTERING {SCATTERINGS.index(scattering)}")
        elif table is not None:
            fragment = generate_table_shader(table, target)
        else:
            fragment = with_defines(generate_shader(target, mode=mode), f"ATMOS_QUADRATURE {QUADRATURES.index(quadrature)}",
                                    f"ATMOS_SCATTERING {SCATTERINGS.index(scattering)}")
            if mode == "tables":
                fragment = with_defines(fragment, f"SKY_VIEW_DIRECT {int(direct_pixels)}", f"SKY_VIEW_PASS {sky_view_pass}")
        if ray_texture:
            fragment = with_defines(fragment, "ATMOS_RAY_TEXTURE")
        if exact_fma:
            fragment = with_defines(fragment, "ATMOS_EXACT_FMA", extensions=(_FP64,))
        ctx = gl_context()
        program = ctx.program(vertex_shader=_VERTEX_VERSION[target] + _VERTEX_SHADER, fragment_shader=fragment)
        _programs[key] = (program, ctx.vertex_array(program, []))
    return _programs[key]


def camera_uniforms(camera: Camera) -> dict[str, np.ndarray]:
    """``u_camera_*``, ``u_tan_half_fov``, ``u_projection`` and ``u_half_fov`` computed as
    :func:`atmos.camera_rays` does (in JAX, in its working precision), so the shader's rays
    match the JAX renderer's. The basis is :func:`atmos._camera.projection_basis`'s (for
    equirectangular: the horizontal forward, right and the zenith)."""
    import math

    import jax.numpy as jnp

    from .._camera import PROJECTIONS, camera_frame, projection_basis

    position, _, _, _, tan_half = camera_frame(camera)
    forward, right, up = projection_basis(camera)
    half_fov = jnp.asarray(camera.fov_deg, dtype=forward.dtype) * (math.pi / 360.0)
    values = {"u_camera_position": position, "u_camera_forward": forward, "u_camera_right": right,
              "u_camera_up": up, "u_tan_half_fov": tan_half, "u_half_fov": half_fov}
    out = {k: np.asarray(v, dtype=np.float32) for k, v in values.items()}
    out["u_projection"] = np.int32(PROJECTIONS.index(camera.projection))
    return out


def glsl_camera_rays(camera: Camera, *, target: str = "glsl") -> tuple[np.ndarray, np.ndarray]:
    """The view directions the shader computes from the camera uniforms (``ATMOS_CAMERA_RAYS``),
    row 0 the top: (height, width, 3) float32 directions and the (height, width) bool mask of
    the pixels that are rays, to compare with :func:`atmos.camera_rays` and
    :func:`atmos.pixel_mask`."""
    if target not in _VERTEX_VERSION:
        raise InputError("target", f"the GL backend renders the glsl and webgl targets, not {target!r}")
    ctx = gl_context()
    width, height = camera.width, camera.height
    fragment = with_defines(generate_shader(target), "ATMOS_CAMERA_RAYS")
    program = ctx.program(vertex_shader=_VERTEX_VERSION[target] + _VERTEX_SHADER, fragment_shader=fragment)
    resources = [program]
    try:
        vao = ctx.vertex_array(program, [])
        colour = ctx.texture((width, height), 4, dtype="f4")
        framebuffer = ctx.framebuffer(color_attachments=[colour])
        resources += [vao, colour, framebuffer]
        for name, value in camera_uniforms(camera).items():
            _set(program, name, value)
        _set(program, "u_resolution", np.array([width, height], dtype=np.float32))
        framebuffer.use()
        ctx.viewport = (0, 0, width, height)
        vao.render(vertices=3)
        ctx.finish()
        texels = np.ascontiguousarray(_read(framebuffer, 0, width, height)[::-1])
    finally:
        for resource in reversed(resources):
            resource.release()
    return np.ascontiguousarray(texels[..., :3]), texels[..., 3] > 0.5


def _set(program, name: str, value) -> None:
    # The GLSL compiler drops uniforms that the shader does not use (e.g. the camera basis
    # when rays come from a texture); setting those is not an error.
    if name in program:
        array = np.asarray(value)
        program[name].value = array.item() if array.shape == () else tuple(array.tolist())


def host_has_fma() -> bool:
    """Whether this CPU has fused multiply-add instructions (which XLA then uses)."""
    import platform

    if platform.machine().lower() in ("aarch64", "arm64"):
        return True
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            return any(line.startswith("flags") and " fma" in line for line in f)
    except OSError:
        return False


def _set_atmosphere(program, atmosphere) -> None:
    for p in _schema.PARAMETERS:
        _set(program, f"u_{p.key}", np.asarray(getattr(atmosphere, p.key), dtype=np.float32))


def _exact_fma_default(target: str, exact_fma: bool | None) -> bool:
    fp64 = _FP64 in gl_context().extensions
    if exact_fma is None:
        return target == "glsl" and fp64 and host_has_fma()
    if exact_fma and (target != "glsl" or not fp64):
        raise InputError("exact_fma", f"needs the glsl target and {_FP64} (got {target!r}, "
                         f"{'with' if fp64 else 'without'} the extension)")
    return bool(exact_fma)


def render_tables(atmosphere, *, target: str = "glsl", exact_fma: bool | None = None, times: list | None = None,
                  names: tuple[str, ...] = TABLE_PASSES) -> dict:
    """Run the table passes of ``scattering="multiple"`` for ``atmosphere``.

    Each pass draws a full-screen triangle into an RGBA32F texture of
    :func:`atmos._glsl.table_shape` texels (one fragment per texel), reading the textures of
    the passes before it through ``texelFetch``.

    Parameters
    ----------
    atmosphere
        The :class:`atmos.Atmosphere` (its values go in as float32 uniforms).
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
    import time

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
                moments = width // DEFAULT_TABLE_SIZES.multiple[0]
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
):
    """Render an image through the generated GLSL shader, headlessly (float32).

    Parameters
    ----------
    atmosphere, camera, sun_direction, view_steps, sun_steps, quadrature, scattering, return_transmittance
        As for :func:`atmos.render`; steps at most 512 (view) and 256 (sun; 64 for gauss),
        the shader's loop bounds. ``scattering="multiple"`` runs the table passes
        (:func:`render_tables`) before the image.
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
        The default: where both are there and this CPU has FMA.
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
        (``SKY_VIEW_PASS 0``, what the viewer draws; on llvmpipe every pixel pays for the branch).

    Returns
    -------
    (height, width, 3) float32 radiance, or ``(radiance, transmittance)``; then the list of
    frame times if ``timed_frames``.
    """
    import time

    quadrature = check_quadrature(quadrature)
    scattering = check_scattering(scattering)
    if mode not in SHADER_MODES:
        raise InputError("mode", f"unknown shader mode {mode!r} (known: {', '.join(SHADER_MODES)})")
    view_steps, sun_steps = check_steps(view_steps, sun_steps, quadrature)
    max_sun = MAX_GAUSS_SUN_STEPS if quadrature == "gauss" else MAX_SUN_STEPS
    if view_steps > MAX_VIEW_STEPS or sun_steps > max_sun:
        raise SceneError(
            "view_steps" if view_steps > MAX_VIEW_STEPS else "sun_steps",
            f"the GLSL backend allows at most {MAX_VIEW_STEPS} view and {max_sun} sun steps ({quadrature}), "
            f"got {view_steps}×{sun_steps}",
        )
    sun = scaled_sun_direction(sun_direction)
    check_outside_planet(atmosphere, camera.position[None])
    width, height = camera.width, camera.height
    ctx = gl_context()
    limit = int(ctx.info["GL_MAX_TEXTURE_SIZE"])
    if max(width, height) > limit:
        raise SceneError("camera.width", f"the GLSL backend renders at most {limit} pixels a side, got {width}×{height}")
    exact_fma = _exact_fma_default(target, exact_fma)
    # The image's draws: one program, or in the tables mode with direct_pixels two (SKY_VIEW_PASS 1, the lookup,
    # which flags the pixels to integrate directly in the depth buffer, then 2, their direct integral under the
    # depth test): llvmpipe runs a branch's code for every pixel, but skips the pixels that fail an early depth test.
    two_draws = mode == "tables" and bool(direct_pixels) and bool(split_draws)
    draws = [_program(target, directions is not None, exact_fma, quadrature, scattering, mode=mode,
                      direct_pixels=bool(direct_pixels), sky_view_pass=k) for k in ((1, 2) if two_draws else (0,))]
    programs = [program for program, _ in draws]

    import jax.numpy as jnp

    sun32 = jnp.asarray(sun, dtype=jnp.float32)
    sun32 = sun32 / jnp.linalg.norm(sun32)  # as render_rays normalises it
    for program in programs:
        for name, value in camera_uniforms(camera).items():
            _set(program, name, value)
        _set(program, "u_resolution", np.array([width, height], dtype=np.float32))
        _set(program, "u_sun_direction", np.asarray(sun32, dtype=np.float32))
        _set(program, "u_view_steps", np.int32(view_steps))
        _set(program, "u_sun_steps", np.int32(sun_steps))

    resources = []
    times = []
    sky_view = None  # the tables mode's (program, vao, framebuffer)
    try:
        if mode == "tables":
            sky_view = _sky_view_setup(atmosphere, camera, sun32, target, exact_fma, scattering, programs, resources,
                                       cells=two_draws)
        elif scattering == "multiple":
            tables = render_tables(atmosphere, target=target, exact_fma=exact_fma)
            resources += list(tables.values())
            # Units 1, 2, 3 (unit 0 is the ray texture's).
            for unit, name in enumerate(VIEW_TABLES, start=1):
                tables[name].use(location=unit)
                _set(programs[0], TABLE_UNIFORMS[name], np.int32(unit))
        # After the passes, which use the same uniform names in their own programs.
        for program in programs:
            _set_atmosphere(program, atmosphere)
        if directions is not None:
            rays = np.ascontiguousarray(directions, dtype=np.float32)
            if rays.shape != (height, width, 3):
                raise SceneError("directions", f"must be ({height}, {width}, 3), got {rays.shape}")
            ray_texture = ctx.texture((width, height), 3, rays.tobytes(), dtype="f4")
            resources.append(ray_texture)
            ray_texture.use(location=0)
            for program in programs:
                _set(program, "u_ray_directions", np.int32(0))
        colour = ctx.texture((width, height), 4, dtype="f4")
        transmittance = ctx.texture((width, height), 4, dtype="f4")
        resources += [colour, transmittance]
        depth = None
        scissor = None
        if two_draws:  # the flags of the pixels to integrate directly
            depth = ctx.depth_renderbuffer((width, height))
            resources.append(depth)
            # From space the lookup draws only the box around the atmosphere; a fill draw writes the rest.
            scissor = atmosphere_scissor(camera, float(atmosphere.atmosphere_radius))
            fill = _miss_fill(target) if scissor is not None else None
        framebuffer = ctx.framebuffer(color_attachments=[colour, transmittance], depth_attachment=depth)
        resources.append(framebuffer)
        framebuffer.use()
        ctx.viewport = (0, 0, width, height)
        for frame in range(1 + timed_frames):
            start = time.perf_counter()
            if sky_view is not None:
                _, sky_vao, sky_framebuffer, cells = sky_view
                sky_framebuffer.use()
                ctx.viewport = (0, 0, *SKY_VIEW_SIZE)
                sky_vao.render(vertices=3)
                if cells is not None:
                    cells[1].use()
                    cells[0].render(vertices=3)
                framebuffer.use()
                ctx.viewport = (0, 0, width, height)
            if two_draws:
                # No clear (4 ms at 1280×720 on llvmpipe): the first draw writes every pixel's colour and depth.
                ctx.enable(ctx.DEPTH_TEST)
                ctx.depth_func = "1"  # always: the lookup writes every pixel's flag
                if scissor is not None:
                    fill.render(vertices=3)  # depth 0.5: not flagged
                    ctx.scissor = scissor
                draws[0][1].render(vertices=3)
                ctx.depth_func = "<"  # the triangle's depth 0.5 < 1: only the flagged pixels
                draws[1][1].render(vertices=3)
                ctx.scissor = None
                ctx.disable(ctx.DEPTH_TEST)
                ctx.depth_func = "<"
            else:
                framebuffer.clear(0.0, 0.0, 0.0, 0.0)
                draws[0][1].render(vertices=3)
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


def _sky_view_setup(atmosphere, camera: Camera, sun32, target: str, exact_fma: bool, scattering: str, image_programs,
                    resources: list, cells: bool = False):
    """The tables mode's one-off work: the table passes, the sky-view program with its uniforms and
    inputs bound, its three RGBA32F textures (bound for the image programs) and with ``cells`` the
    cells pass (split_draws; the textures then filtered LINEAR for the SKY_VIEW_PASS 1 lookup);
    returns (program, vao, framebuffer, None or (cells vao, cells framebuffer)). Everything it makes
    is appended to ``resources``."""
    ctx = gl_context()
    tables = render_tables(atmosphere, target=target, exact_fma=exact_fma, names=REALTIME_TABLES[scattering])
    resources += list(tables.values())
    program, vao = _program(target, False, exact_fma, scattering=scattering, table="sky_view")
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


def _miss_fill(target: str):
    """The vertex array of the split draws' fill (``_MISS_FILL``), made once per target."""
    key = ("miss_fill", target)
    if key not in _programs:
        ctx = gl_context()
        program = ctx.program(vertex_shader=_VERTEX_VERSION[target] + _VERTEX_SHADER,
                              fragment_shader=_VERTEX_VERSION[target] + _MISS_FILL)
        _programs[key] = (program, ctx.vertex_array(program, []))
    return _programs[key][1]


def atmosphere_scissor(camera: Camera, atmosphere_radius: float) -> tuple[int, int, int, int] | None:
    """The pixels of a pinhole ``camera`` outside the atmosphere that can see it, as a GL scissor box
    ``(x, y, width, height)`` (x from the left, y from the bottom), or None for the whole image (a
    camera inside the atmosphere, or one that sees the atmosphere's cone partly behind it, or a
    fisheye or equirectangular projection).

    The directions that meet the sphere of radius R_a form the cone about -o / |o| of half-angle
    asin(R_a / |o|); the box bounds the pinhole projection of 256 directions on its rim, widened by
    ``_SCISSOR_MARGIN`` and one pixel on every side (float64 on the host: rays outside it miss the
    atmosphere, whatever the shader's rounding).

    Examples
    --------
    >>> from atmos import Camera
    >>> cam = Camera([0, 0, 20000.0], [0, 0, 0], up=[0, 1, 0], fov_deg=45, width=160, height=90)
    >>> x, y, w, h = atmosphere_scissor(cam, 6420.0)
    >>> 0 < x and x + w < 160 and 0 <= y and y + h <= 90
    True
    >>> atmosphere_scissor(Camera([0, 0, 6400.0], [0, 1, 6400.0], fov_deg=45, width=160, height=90), 6420.0) is None
    True
    """
    import math

    if camera.projection != "pinhole":
        return None
    position, forward, right, up, tan_half = (np.asarray(v, dtype=np.float64) for v in _camera_frame64(camera))
    distance = float(np.linalg.norm(position))
    if distance <= atmosphere_radius:
        return None
    half_angle = math.asin(atmosphere_radius / distance) + _SCISSOR_MARGIN
    if half_angle >= math.pi / 2:
        return None
    axis = -position / distance
    side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    other = np.cross(axis, side)
    turn = np.linspace(0.0, 2.0 * math.pi, 256, endpoint=False)[:, None]
    rim = math.cos(half_angle) * axis + math.sin(half_angle) * (np.cos(turn) * side + np.sin(turn) * other)
    ahead = rim @ forward
    if ahead.min() <= 1e-3:
        return None
    width, height = camera.width, camera.height
    # The shader's pinhole rays, inverted: u = d.right / d.forward over tan(fov/2) aspect, v likewise.
    columns = (rim @ right / ahead / (tan_half * width / height) + 1.0) / 2.0 * width
    rows = (rim @ up / ahead / tan_half + 1.0) / 2.0 * height  # from the bottom, as gl_FragCoord.y
    x0 = max(int(math.floor(columns.min())) - 1, 0)
    x1 = min(int(math.ceil(columns.max())) + 1, width)
    y0 = max(int(math.floor(rows.min())) - 1, 0)
    y1 = min(int(math.ceil(rows.max())) + 1, height)
    return x0, y0, max(x1 - x0, 0), max(y1 - y0, 0)


def _camera_frame64(camera: Camera):
    """:func:`atmos._camera.camera_frame` (centre, forward, right, up, tan(fov/2)) as NumPy arrays."""
    from .._camera import camera_frame

    return tuple(np.asarray(v) for v in camera_frame(camera))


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


def _read(framebuffer, attachment: int, width: int, height: int) -> np.ndarray:
    data = framebuffer.read(components=4, attachment=attachment, dtype="f4")
    return np.frombuffer(data, dtype=np.float32).reshape(height, width, 4)


def render_shadertoy(source: str, width: int, height: int, time: float = 0.0) -> np.ndarray:
    """Run a Shadertoy image shader (e.g. ``generate_shader("shadertoy")``) headlessly
    through :func:`atmos._glsl.shadertoy_harness`; returns its (height, width, 4) output,
    row 0 the top."""
    from .._glsl import shadertoy_harness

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


def render_scene_glsl(scene, **kwargs):
    """:func:`render_glsl` of an :class:`atmos.Scene` (keyword arguments are passed on)."""
    kwargs = {"view_steps": scene.view_steps, "sun_steps": scene.sun_steps, "quadrature": scene.quadrature,
              "scattering": scene.scattering, **kwargs}
    return render_glsl(scene.atmosphere, scene.camera, scene.sun_direction, **kwargs)
