"""Cameras (pinhole, equidistant fisheye, equirectangular) and the rays through their pixel
centres; docs/cameras.md gives the formulas."""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._errors import SceneError
from ._schema import is_real_array

__all__ = ["Camera", "PROJECTIONS", "camera_rays", "camera_frame", "pixel_mask", "projection_basis", "MAX_IMAGE_SIDE", "MAX_PIXELS", "BYTES_PER_PIXEL", "MAX_COORDINATE"]

#: Most pixels on either side of an image.
MAX_IMAGE_SIDE = 32768
#: Bytes :func:`atmos.render` holds per pixel in float32 (twice that in float64): n×3 arrays
#: of ray origins and directions (device and host copies), radiance and transmittance
#: (host buffers, then the returned arrays), 8 for the index of the rays that meet the
#: atmosphere and 1 for its mask: 8 × 12 + 9 ≈ 105, measured 108 (a 4K render takes 0.9 GB).
BYTES_PER_PIXEL = 108
#: Most pixels in an image (2^25: 8K UHD, 7680×4320, fits): about 3.6 GB at
#: ``BYTES_PER_PIXEL`` (7.2 GB in float64). Larger requests are refused before anything is
#: allocated; each side alone may be up to ``MAX_IMAGE_SIDE``.
MAX_PIXELS = 1 << 25
#: Farthest a camera's position or look_at may be from the planet's centre [km]. Lengths
#: are float32 in the renderer: with every radius and scale height at most 1e9 km (the
#: schema's bounds) the largest intermediate, about 8·|position|² (a ray's far end, squared),
#: is 8e24, far inside float32's 3.4e38, and 1e12 (≈ 6700 au) is exactly representable to
#: float32 rounding.
MAX_COORDINATE = 1e12
#: Largest angle [rad] between the look direction in float32 (the renderer's precision:
#: look_at − position of the rounded points) and in float64.
MAX_LOOK_ERROR = 1e-3
_CAMERA_KEYS = ("position", "look_at", "up", "fov_deg", "width", "height", "projection")
#: Camera projections, in the order of the GLSL uniform ``u_projection`` (0, 1, 2):
#: ``"pinhole"`` (perspective), ``"fisheye"`` (equidistant: the angle from the view direction
#: grows linearly with the radius from the image centre) and ``"equirectangular"`` (the full
#: sphere, longitude across and polar angle down: an HDR environment map).
PROJECTIONS = ("pinhole", "fisheye", "equirectangular")
#: Largest fov_deg of each projection, and whether it is included (the equirectangular one
#: ignores fov_deg but still checks it is a sane angle).
_FOV_LIMITS = {"pinhole": (180.0, False), "fisheye": (360.0, True), "equirectangular": (360.0, True)}


def _vector(value, field: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise SceneError(field, f"must be a list of 3 numbers, got {value!r}") from None
    if array.shape != (3,) or not is_real_array(value):
        raise SceneError(field, f"must be a list of 3 numbers, got {value!r}")
    if not np.all(np.isfinite(array)):
        raise SceneError(field, "must be finite")
    return array


def _scaled(v: np.ndarray) -> np.ndarray:
    """``v`` times the power of two that puts its largest component in [0.5, 1): exact, so
    the working precision's normalisation gives the same bits, but a direction such as
    (1e39, 0, 0) or (1e-40, 0, 0) can no longer overflow or underflow in float32."""
    _, exponent = np.frexp(np.max(np.abs(v)))
    return np.ldexp(v, -exponent)


def _point(value, field: str) -> np.ndarray:
    array = _vector(value, field)
    if np.max(np.abs(array)) > MAX_COORDINATE or np.linalg.norm(array) > MAX_COORDINATE:
        raise SceneError(field, f"must be within {MAX_COORDINATE:g} km of the planet's centre (float32 coordinates)")
    return array


def _image_side(value, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) and not (
        isinstance(value, float) and value.is_integer()
    ):
        raise SceneError(field, f"must be a whole number of pixels, got {value!r}")
    value = int(value)
    if not 1 <= value <= MAX_IMAGE_SIDE:
        raise SceneError(field, f"must be between 1 and {MAX_IMAGE_SIDE} pixels, got {value}")
    return value


class Camera(eqx.Module):
    """A camera: pinhole (perspective), equidistant fisheye or equirectangular.

    Parameters
    ----------
    position
        Camera centre [km], planet-centred coordinates.
    look_at
        A point the camera looks at [km].
    up
        Approximate up direction; must not be parallel to the view direction. For
        ``"equirectangular"`` it is the zenith (the top row of the image).
    fov_deg
        Field of view [°]: ``"pinhole"``, vertical, in (0, 180); ``"fisheye"``, across the
        image circle (inscribed in the shorter side), in (0, 360] (180: an all-sky camera);
        ``"equirectangular"``, ignored (the image is always the full sphere) but checked to be
        in (0, 360].
    width, height
        Image size in pixels (static: part of the compiled shape), 1 to 32768 a side and
        at most ``MAX_PIXELS`` (2^25) in all.
    projection
        One of :data:`PROJECTIONS` (static); ``"pinhole"`` by default.

    Notes
    -----
    Pixel (0, 0) is the top-left; rays go through pixel centres;
    ``right = normalize(forward × up)`` and the image's up is ``right × forward``.

    ``"fisheye"``: a pixel centre at distance r [px] from the image centre, R = min(width,
    height)/2, looks θ = (r / R) · fov/2 away from forward, towards its offset along right
    and the image's up; pixels with r > R are not rays (:func:`pixel_mask`).

    ``"equirectangular"``: zenith z = normalize(up); column x has longitude
    φ = 2π ((x + ½)/width − ½) (0 at the centre column: the azimuth of forward; positive
    towards right), row y polar angle θ = π (y + ½)/height (zenith at the top, nadir at the
    bottom); the ray is sin θ (cos φ h + sin φ right) + cos θ z with h = z × right, the
    horizontal forward. width = 2·height gives square pixels.

    Examples
    --------
    >>> cam = Camera(position=[0, 0, 20000], look_at=[0, 0, 0], up=[0, 1, 0], fov_deg=45, width=4, height=3)
    >>> origins, directions = camera_rays(cam)
    >>> directions.shape
    (3, 4, 3)
    """

    position: Float[Array, 3]
    look_at: Float[Array, 3]
    up: Float[Array, 3]
    fov_deg: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    projection: str = eqx.field(static=True)

    def __init__(self, position, look_at, up=(0.0, 0.0, 1.0), fov_deg=45.0, width=640, height=480, projection="pinhole"):
        self.position = _point(position, "camera.position")
        self.look_at = _point(look_at, "camera.look_at")
        self.up = _vector(up, "camera.up")
        if not isinstance(projection, str) or projection not in PROJECTIONS:
            raise SceneError("camera.projection", f"must be one of {', '.join(PROJECTIONS)}, got {projection!r}")
        self.projection = projection
        if isinstance(fov_deg, bool) or not isinstance(fov_deg, (int, float, np.floating, np.integer)):
            raise SceneError("camera.fov_deg", f"must be a number, got {fov_deg!r}")
        limit, closed = _FOV_LIMITS[projection]
        interval = f"(0, {limit:g}{']' if closed else ')'}"
        where = "" if projection == "pinhole" else f" for the {projection} projection"

        def inside(x) -> bool:
            return bool(0 < x <= limit) if closed else bool(0 < x < limit)

        if not inside(float(fov_deg)):
            raise SceneError("camera.fov_deg", f"must be in {interval} degrees{where}, got {fov_deg:g}")
        if not inside(np.float32(fov_deg)):
            raise SceneError("camera.fov_deg", f"must be in {interval} degrees{where} in float32 (the renderer's precision), got {fov_deg!r}")
        self.fov_deg = np.float64(fov_deg)
        self.width = _image_side(width, "camera.width")
        self.height = _image_side(height, "camera.height")
        if self.width * self.height > MAX_PIXELS:
            raise SceneError(
                "camera.width",
                f"width × height must be at most {MAX_PIXELS} pixels (2^25; a render holds about "
                f"{BYTES_PER_PIXEL} bytes per pixel), got {self.width}×{self.height} = {self.width * self.height}",
            )
        forward = self.look_at - self.position
        distance = np.linalg.norm(forward)
        if not distance > 1e-9 * max(1.0, np.linalg.norm(self.position)):
            raise SceneError("camera.look_at", "must differ from camera.position")
        # The renderer forms look_at − position from the float32-rounded points.
        forward32 = (np.float32(self.look_at) - np.float32(self.position)).astype(np.float64)
        distance32 = np.linalg.norm(forward32)
        error = math.pi if distance32 == 0 else float(np.arccos(np.clip(forward32 @ forward / (distance32 * distance), -1, 1)))
        if error > MAX_LOOK_ERROR:
            raise SceneError(
                "camera.look_at",
                f"is too close to camera.position for float32 coordinates (the look direction is off by "
                f"{math.degrees(error):.2g}°, at most {math.degrees(MAX_LOOK_ERROR):.2g}°): move it farther "
                "along the view direction",
            )
        up = _scaled(self.up) if np.any(self.up != 0) else self.up
        norm_up = np.linalg.norm(up)
        if norm_up == 0 or min(np.linalg.norm(np.cross(f / np.linalg.norm(f), up / norm_up))
                               for f in (forward, forward32)) < 1e-6:
            raise SceneError("camera.up", "must not be zero or parallel to the view direction")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values."""
        return {
            "position": [float(v) for v in self.position],
            "look_at": [float(v) for v in self.look_at],
            "up": [float(v) for v in self.up],
            "fov_deg": float(self.fov_deg),
            "width": self.width,
            "height": self.height,
            # Only where it is not the default, so that pinhole scenes (and image headers)
            # read exactly as before projections existed.
            **({} if self.projection == "pinhole" else {"projection": self.projection}),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Camera:
        """From parsed JSON; unknown keys are errors."""
        if not isinstance(data, dict):
            raise SceneError("camera", "must be an object")
        unknown = sorted(set(data) - set(_CAMERA_KEYS))
        if unknown:
            raise SceneError(f"camera.{unknown[0]}", f"is not a camera field (known: {', '.join(_CAMERA_KEYS)})")
        for key in ("position", "look_at"):
            if key not in data:
                raise SceneError(f"camera.{key}", "is required")
        return cls(**data)

    def resized(self, width: int | None = None, height: int | None = None) -> Camera:
        """The same camera with another image size (the fov and the projection are kept)."""
        data = self.to_dict()
        data["width"] = data["width"] if width is None else width
        data["height"] = data["height"] if height is None else height
        return Camera(**data)


def _normalize(v):
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def camera_frame(camera: Camera):
    """The camera's centre, unit forward, right and up vectors and tan(fov/2), in the
    working precision (what :func:`camera_rays` and the GLSL backend's uniforms use)."""
    position = jnp.asarray(camera.position)
    forward = _normalize(jnp.asarray(camera.look_at) - position)
    right = _normalize(jnp.cross(forward, jnp.asarray(_scaled(camera.up))))
    true_up = jnp.cross(right, forward)
    tan_half = jnp.tan(jnp.asarray(camera.fov_deg) * (math.pi / 360.0))
    return position, forward, right, true_up, tan_half


def pixel_mask(camera: Camera) -> np.ndarray:
    """Which pixels are rays: all of them, except outside a fisheye's image circle.

    A fisheye pixel (column x, row y) is a ray when its centre is within R = min(width,
    height)/2 pixels of the image centre: (2x + 1 − width)² + (2y + 1 − height)² ≤
    min(width, height)², evaluated in integers (exactly, as the GLSL shader does).

    Returns
    -------
    (height, width) bool array.

    Examples
    --------
    >>> cam = Camera([0, 0, 6361], [0, 0, 6362], up=[0, 1, 0], fov_deg=180, width=4, height=4, projection="fisheye")
    >>> pixel_mask(cam).astype(int)
    array([[0, 1, 1, 0],
           [1, 1, 1, 1],
           [1, 1, 1, 1],
           [0, 1, 1, 0]])
    """
    if camera.projection != "fisheye":
        return np.ones((camera.height, camera.width), dtype=bool)
    dx = 2 * np.arange(camera.width, dtype=np.int64) + 1 - camera.width
    dy = 2 * np.arange(camera.height, dtype=np.int64) + 1 - camera.height
    side = min(camera.width, camera.height)
    return dx[None, :] ** 2 + dy[:, None] ** 2 <= side * side


def projection_basis(camera: Camera):
    """The orthonormal (forward, right, up) that :func:`camera_rays` builds directions from,
    in the working precision: :func:`camera_frame`'s for pinhole and fisheye; for
    equirectangular the horizontal forward ``zenith × right``, right and the zenith
    ``normalize(up)``. These are the GLSL shader's ``u_camera_forward``, ``u_camera_right``
    and ``u_camera_up``."""
    _, forward, right, true_up, _ = camera_frame(camera)
    if camera.projection != "equirectangular":
        return forward, right, true_up
    zenith = _normalize(jnp.asarray(_scaled(camera.up), dtype=forward.dtype))
    # right ⟂ zenith already (right ∝ forward × up), so zenith × right is unit and horizontal.
    horizontal = jnp.cross(zenith, right)
    return horizontal, right, zenith


def camera_rays(camera: Camera) -> tuple[Float[Array, "H W 3"], Float[Array, "H W 3"]]:
    """Origins and unit directions of the rays through every pixel centre.

    Directions are finite unit vectors everywhere: pixels that are not rays
    (:func:`pixel_mask`) get the forward direction.

    Parameters
    ----------
    camera
        Any projection (:data:`atmos.PROJECTIONS`); pixel (0, 0) is the top-left.

    Returns
    -------
    origins, directions
        Arrays of shape (height, width, 3) in the working precision: every origin is the
        camera position [km, planet-centred]; directions are unit vectors (dimensionless).

    Examples
    --------
    A 2×2 pinhole image looking down the −z axis: the four rays lean out symmetrically.

    >>> import numpy as np
    >>> cam = Camera(position=[0, 0, 20000], look_at=[0, 0, 0], up=[0, 1, 0], fov_deg=90, width=2, height=2)
    >>> origins, directions = camera_rays(cam)
    >>> origins.shape, np.asarray(origins[0, 0]).tolist()
    ((2, 2, 3), [0.0, 0.0, 20000.0])
    >>> [round(float(c), 4) for c in directions[0, 0]]  # the top-left pixel: left (−x) and up (+y)
    [-0.4082, 0.4082, -0.8165]
    >>> np.allclose(np.linalg.norm(np.asarray(directions), axis=-1), 1.0)
    True
    """
    if camera.projection == "pinhole":
        position, forward, right, true_up, tan_half = camera_frame(camera)
        aspect = camera.width / camera.height
        dtype = forward.dtype
        u = ((jnp.arange(camera.width, dtype=dtype) + 0.5) / camera.width * 2.0 - 1.0) * tan_half * aspect
        v = (1.0 - (jnp.arange(camera.height, dtype=dtype) + 0.5) / camera.height * 2.0) * tan_half
        directions = _normalize(
            forward + u[None, :, None] * right + v[:, None, None] * true_up
        )
    elif camera.projection == "fisheye":
        directions = _fisheye_directions(camera)
    else:
        directions = _equirectangular_directions(camera)
    position = jnp.asarray(camera.position)
    origins = jnp.broadcast_to(position, directions.shape)
    return origins, directions


def _fisheye_directions(camera: Camera):
    forward, right, up = projection_basis(camera)
    dtype = forward.dtype
    # Twice the pixel centre's offset from the image centre, in whole numbers (exact).
    dx = jnp.asarray(2 * np.arange(camera.width) + 1 - camera.width, dtype=dtype)[None, :]
    dy = jnp.asarray(camera.height - 2 * np.arange(camera.height) - 1, dtype=dtype)[:, None]
    r2 = dx * dx + dy * dy
    centre = r2 == 0
    r = jnp.sqrt(jnp.where(centre, 1.0, r2))  # "double where": no 0/0 at an odd image's centre
    theta = r / min(camera.width, camera.height) * (jnp.asarray(camera.fov_deg, dtype=dtype) * (math.pi / 360.0))
    cos_a = jnp.where(centre, 0.0, dx / r)
    sin_a = jnp.where(centre, 0.0, dy / r)
    sin_t = jnp.sin(theta)[..., None]
    directions = jnp.cos(theta)[..., None] * forward + sin_t * (cos_a[..., None] * right + sin_a[..., None] * up)
    directions = jnp.where(jnp.asarray(pixel_mask(camera))[..., None], directions, forward)
    return _normalize(directions)


def _equirectangular_directions(camera: Camera):
    horizontal, right, zenith = projection_basis(camera)
    dtype = horizontal.dtype
    phi = ((jnp.arange(camera.width, dtype=dtype) + 0.5) / camera.width - 0.5) * (2.0 * math.pi)
    theta = (jnp.arange(camera.height, dtype=dtype) + 0.5) / camera.height * math.pi
    sin_t = jnp.sin(theta)[:, None, None]
    around = jnp.cos(phi)[None, :, None] * horizontal + jnp.sin(phi)[None, :, None] * right
    return _normalize(sin_t * around + jnp.cos(theta)[:, None, None] * zenith)
