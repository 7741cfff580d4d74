"""Camera geometry for the shaders: the camera uniforms (as JAX computes its rays), the rays the
shader computes from them, and the scissor box of the pixels that can see the atmosphere."""

from __future__ import annotations

import math

import numpy as np

from .._camera import PROJECTIONS, Camera, camera_frame, projection_basis
from .._errors import InputError
from .._glsl import generate_shader, with_defines
from ._programs import _VERTEX_VERSION, draw_once

#: Margin of atmosphere_scissor's cone [rad] (~2 pixels of the 45° space view at 720 rows): the
#: shader's rays, and JAX's, differ from its float64 projection by far less.
_SCISSOR_MARGIN = 2e-3


def camera_uniforms(camera: Camera) -> dict[str, np.ndarray]:
    """``u_camera_*``, ``u_tan_half_fov``, ``u_projection`` and ``u_half_fov`` computed as
    :func:`atmos.camera_rays` does (in JAX, in its working precision), so the shader's rays
    match the JAX renderer's. The basis is :func:`atmos._camera.projection_basis`'s (for
    equirectangular: the horizontal forward, right and the zenith)."""
    import jax.numpy as jnp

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
    width, height = camera.width, camera.height
    uniforms = {**camera_uniforms(camera), "u_resolution": np.array([width, height], dtype=np.float32)}
    texels = draw_once(target, with_defines(generate_shader(target), "ATMOS_CAMERA_RAYS"), width, height, uniforms)
    return np.ascontiguousarray(texels[..., :3]), texels[..., 3] > 0.5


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
    return tuple(np.asarray(v) for v in camera_frame(camera))
