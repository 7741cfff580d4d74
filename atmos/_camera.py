"""A pinhole camera and the rays through its pixel centres."""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._errors import SceneError
from ._schema import is_real_array

__all__ = ["Camera", "camera_rays", "camera_frame", "MAX_IMAGE_SIDE", "MAX_PIXELS", "BYTES_PER_PIXEL", "MAX_COORDINATE"]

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
_CAMERA_KEYS = ("position", "look_at", "up", "fov_deg", "width", "height")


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
    """Pinhole camera.

    Parameters
    ----------
    position
        Camera centre [km], planet-centred coordinates.
    look_at
        A point the camera looks at [km].
    up
        Approximate up direction; must not be parallel to the view direction.
    fov_deg
        Vertical field of view in degrees, in (0, 180).
    width, height
        Image size in pixels (static: part of the compiled shape), 1 to 32768 a side and
        at most ``MAX_PIXELS`` (2^25) in all.

    Notes
    -----
    Pixel (0, 0) is the top-left; rays go through pixel centres;
    ``right = normalize(forward × up)`` and the image's up is ``right × forward``.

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

    def __init__(self, position, look_at, up=(0.0, 0.0, 1.0), fov_deg=45.0, width=640, height=480):
        self.position = _point(position, "camera.position")
        self.look_at = _point(look_at, "camera.look_at")
        self.up = _vector(up, "camera.up")
        if isinstance(fov_deg, bool) or not isinstance(fov_deg, (int, float, np.floating, np.integer)):
            raise SceneError("camera.fov_deg", f"must be a number, got {fov_deg!r}")
        if not 0 < float(fov_deg) < 180:
            raise SceneError("camera.fov_deg", f"must be in (0, 180) degrees, got {fov_deg:g}")
        if not 0 < np.float32(fov_deg) < 180:
            raise SceneError("camera.fov_deg", f"must be in (0, 180) degrees in float32 (the renderer's precision), got {fov_deg!r}")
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
        """The same camera with another image size (the vertical fov is kept)."""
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


def camera_rays(camera: Camera) -> tuple[Float[Array, "H W 3"], Float[Array, "H W 3"]]:
    """Origins and unit directions of the rays through every pixel centre.

    Returns
    -------
    origins, directions
        Arrays of shape (height, width, 3) in the working precision.
    """
    position, forward, right, true_up, tan_half = camera_frame(camera)
    aspect = camera.width / camera.height
    dtype = forward.dtype
    u = ((jnp.arange(camera.width, dtype=dtype) + 0.5) / camera.width * 2.0 - 1.0) * tan_half * aspect
    v = (1.0 - (jnp.arange(camera.height, dtype=dtype) + 0.5) / camera.height * 2.0) * tan_half
    directions = _normalize(
        forward + u[None, :, None] * right + v[:, None, None] * true_up
    )
    origins = jnp.broadcast_to(position, directions.shape)
    return origins, directions
