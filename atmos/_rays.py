"""Rays in arbitrary directions (a measured sky scan, a sensor's sample points) and the one
place that tells them from a :class:`~atmos.Camera`.

:class:`Rays` holds n origins and n unit directions. :func:`atmos.render`, ``fitting.fit``,
``fitting.fit_many``, ``fitting.FitImage`` and ``fitting.auto_mask`` accept one wherever they
accept a camera, with radiance, targets and predictions of shape (n, C) instead of
(height, width, C), and masks and weights of shape (n,) instead of (height, width). They ask
about either kind of view only through the functions here (:func:`view_shape`,
:func:`view_rays`, :func:`view_positions`, :func:`view_size`), so a third kind would be added
in this module alone.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._camera import MAX_COORDINATE, MAX_PIXELS, Camera, camera_rays, pixel_mask
from ._errors import SceneError
from ._schema import is_real_array

__all__ = ["Rays", "view_shape", "view_rays", "view_positions", "view_size", "check_view"]

_RAYS_KEYS = ("origins", "directions")


def _real_rows(value, field: str, what: str) -> np.ndarray:
    """``value`` as a float64 array of rows of 3 (or one row of 3), SceneError naming ``field``."""
    real = (isinstance(value, (np.ndarray, jax.Array)) and np.dtype(value.dtype).kind in "iuf") or is_real_array(value)
    if not real:
        raise SceneError(field, f"must be {what} of real numbers, got {type(value).__name__}")
    array = np.asarray(value, dtype=np.float64)
    if array.ndim not in (1, 2) or array.shape[-1] != 3 or (array.ndim == 2 and array.shape[0] == 0):
        raise SceneError(field, f"must be {what}, got shape {list(array.shape)}")
    if not np.all(np.isfinite(array)):
        row = int(np.flatnonzero(~np.all(np.isfinite(array.reshape(-1, 3)), axis=-1))[0])
        raise SceneError(field, f"must be finite (no NaN or infinity), row {row} is not")
    return array


def _unit_rows(directions: np.ndarray) -> np.ndarray:
    """Each row divided by its length in float64, after scaling it by the power of two that
    puts its largest component in [0.5, 1) (exact, so no row can overflow or underflow).
    Rows already unit to float64 rounding (4 ulps) are kept as given, so that normalising
    twice (a JSON round trip) changes no bit."""
    largest = np.max(np.abs(directions), axis=-1, keepdims=True)
    _, exponent = np.frexp(largest)
    scaled = np.ldexp(directions, -exponent)
    norm = np.linalg.norm(scaled, axis=-1, keepdims=True)
    unit = np.abs(norm - 1.0) <= 4 * np.finfo(np.float64).eps
    return np.where(unit, directions, scaled / norm)


class Rays(eqx.Module):
    """Rays from given origins in given directions: a view that is not an image.

    Accepted wherever a :class:`~atmos.Camera` is (:func:`atmos.render`, ``fitting.fit``,
    ``fitting.FitImage``, ``fitting.auto_mask``): radiance comes back as (n, C), one row per
    ray (C, the atmosphere's channels, one per ``wavelengths``), and masks and weights are (n,).

    Parameters
    ----------
    origins
        (n, 3) ray origins [km], planet-centred coordinates, or one (3,) origin shared by
        every ray; finite and within ``MAX_COORDINATE`` (1e12 km) of the centre. They must be
        outside the planet when rendered (checked against the atmosphere by the renderer).
    directions
        (n, 3) view directions, any non-zero finite length: normalised here, in float64.
        1 to ``MAX_PIXELS`` (2^25) rays.

    Attributes
    ----------
    origins
        (n, 3) float64 [km] (a shared origin is broadcast, not copied).
    directions
        (n, 3) float64 unit vectors.

    Raises
    ------
    SceneError
        Naming ``origins`` or ``directions``: the wrong shape, a non-finite or zero
        direction, an origin too far out, too many rays.

    Examples
    --------
    Two rays from 1 km above the north pole, up and towards the horizon (normalised):

    >>> import atmos
    >>> rays = atmos.Rays([0, 0, 6361], [[0, 0, 2], [1, 0, 1]])
    >>> len(rays), rays.origins.shape, rays.directions.round(4).tolist()
    (2, (2, 3), [[0.0, 0.0, 1.0], [0.7071, 0.0, 0.7071]])
    >>> atmos.render(atmos.preset("earth"), rays, [0, 0, 1]).shape  # (rays, channels)
    (2, 3)
    >>> atmos.Rays([0, 0, 6361], [[0, 0, 0]])
    Traceback (most recent call last):
    atmos._errors.SceneError: directions: must not be zero, row 0 is
    """

    origins: Float[Array, "n 3"]
    directions: Float[Array, "n 3"]

    def __init__(self, origins, directions):
        directions = _real_rows(directions, "directions", "an (n, 3) array of directions")
        if directions.ndim == 1:
            raise SceneError("directions", "must be an (n, 3) array of directions, got one direction of shape [3]: "
                             "give [[x, y, z]]")
        n = directions.shape[0]
        if n > MAX_PIXELS:
            raise SceneError("directions", f"must hold at most {MAX_PIXELS} rays (2^25, like a camera's pixels), got {n}")
        zero = ~np.any(directions != 0, axis=-1)
        if zero.any():
            raise SceneError("directions", f"must not be zero, row {int(np.flatnonzero(zero)[0])} is")
        origins = _real_rows(origins, "origins", "a (3,) origin or an (n, 3) array of origins")
        if origins.ndim == 2 and origins.shape[0] != n:
            raise SceneError("origins", f"must be one (3,) origin or one per direction ({n}), got {origins.shape[0]}")
        reach = np.maximum(np.max(np.abs(origins), axis=-1), np.linalg.norm(origins, axis=-1))
        if np.any(reach > MAX_COORDINATE):
            raise SceneError("origins", f"must be within {MAX_COORDINATE:g} km of the planet's centre (float32 coordinates)")
        self.origins = np.broadcast_to(origins, (n, 3)) if origins.ndim == 1 else origins
        self.directions = _unit_rows(directions)

    def __len__(self) -> int:
        return int(self.directions.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values: ``origins`` one [x, y, z] when every ray shares it, else one per ray."""
        shared = bool(np.all(self.origins == self.origins[0]))
        origins = [float(v) for v in self.origins[0]] if shared else self.origins.tolist()
        return {"origins": origins, "directions": self.directions.tolist()}

    @classmethod
    def from_dict(cls, data: Any, field: str = "rays") -> Rays:
        """From parsed JSON (:meth:`to_dict`'s keys, both required); unknown keys are errors,
        and errors name ``field.key``."""
        if not isinstance(data, dict):
            raise SceneError(field, "must be an object")
        unknown = sorted(set(data) - set(_RAYS_KEYS))
        if unknown:
            raise SceneError(f"{field}.{unknown[0]}", f"is not a rays field (known: {', '.join(_RAYS_KEYS)})")
        for key in _RAYS_KEYS:
            if key not in data:
                raise SceneError(f"{field}.{key}", "is required")
        try:
            return cls(data["origins"], data["directions"])
        except SceneError as error:
            raise SceneError(f"{field}.{error.field}", error.rule) from None


# -- the views: a Camera or Rays ---------------------------------------------------------------


def check_view(view, field: str = "camera"):
    """``view`` if it is a :class:`~atmos.Camera` or :class:`Rays`, else SceneError naming ``field``."""
    if not isinstance(view, (Camera, Rays)):
        raise SceneError(field, f"must be an atmos.Camera or atmos.Rays, got {type(view).__name__}")
    return view


def view_shape(view) -> tuple[int, ...]:
    """The shape of one channel of a render of ``view``: (height, width) for a camera, (n,) for
    rays (a render is this shape plus the channel axis; masks and weights are this shape).

    Examples
    --------
    >>> import atmos
    >>> view_shape(atmos.Camera([0, 0, 6361], [0, 1, 6361], width=4, height=3)), view_shape(atmos.Rays([0, 0, 6361], [[0, 0, 1]]))
    ((3, 4), (1,))
    """
    check_view(view)
    return (view.height, view.width) if isinstance(view, Camera) else (len(view),)


def view_size(view) -> str:
    """The view's size for messages (``f"a {size} render"``): ``"640×480"`` for a camera,
    ``"80-ray"`` for rays."""
    check_view(view)
    return f"{view.width}×{view.height}" if isinstance(view, Camera) else f"{len(view)}-ray"


def view_rays(view):
    """The rays of ``view``, flat: ``(origins, directions, valid)``.

    Returns
    -------
    origins, directions
        (n, 3) arrays in the working precision (float32, or float64 under
        ``jax_enable_x64``), n = the product of :func:`view_shape`: a camera's
        :func:`~atmos.camera_rays` in row-major pixel order, or the rays' own.
    valid
        (n,) NumPy bool, True where an entry is a ray: a camera's
        :func:`~atmos.pixel_mask` (False outside a fisheye's circle), all True for rays.
    """
    check_view(view)
    if isinstance(view, Camera):
        origins, directions = camera_rays(view)
        return origins.reshape(-1, 3), directions.reshape(-1, 3), pixel_mask(view).reshape(-1)
    return jnp.asarray(view.origins), jnp.asarray(view.directions), np.ones(len(view), bool)


def view_positions(view):
    """The view's distinct ray origins as given, (k, 3), for the checks against the planet
    (:func:`atmos.internal.check_outside_planet`): a camera's position, the rays' shared
    origin, or all of their origins (all of them too where they are traced, under ``jax.jit``)."""
    check_view(view)
    if isinstance(view, Camera):
        return view.position[None]
    origins = view.origins
    if isinstance(origins, jax.core.Tracer):
        return origins
    origins = np.asarray(origins, np.float64)
    return origins[:1] if np.all(origins == origins[0]) else origins
