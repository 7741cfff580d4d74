"""Automatic masks: the pixels of a real image that a sky model should not be fitted to.

:func:`auto_mask` flags four kinds of pixel, each by a documented rule, and returns them in a
:class:`MaskReport` whose ``mask`` (True = fitted) goes straight to ``fitting.fit(mask=...)``:

``outside_image``
    Not a ray at all: outside a fisheye's image circle (:func:`atmos.pixel_mask`).
``below_horizon``
    The pixel's ray meets the planet (the ground, buildings, trees in a photo): its origin
    ``o`` is outside the sphere of ``planet_radius`` R, so the ray meets it ahead iff it
    points inward (``o·d < 0``) and passes within R of the centre (``|o × d|² < R²``). Exact
    in float64, not :func:`atmos.internal.rays_meet_sphere`, whose margin (which keeps rays
    in the renderer that rounding might drop) would flag every upward ray of a camera less
    than ~60 m above the ground.
``sun_disc``
    Within ``sun_disc_deg`` of the sun's direction: the disc (0.267° radius) is many
    thousand times brighter than the sky and smeared by the lens (bloom, flare), so the
    default is five radii, 1.33°.
``saturated``
    Any channel at the sensor's clip: ≥ ``saturated`` × the image's largest value (clipped
    images pile up at their maximum), or ≥ ``clip_level`` where that is given (1.0 for an
    image decoded from 8-bit sRGB or any display-referred file).

A pixel may break several rules; every rule's array and count is kept, and for a display the
first rule in :data:`MASK_REASONS` order names it (:meth:`MaskReport.reason_index`).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

import atmos
from atmos import InputError
from atmos.internal import check_sun_direction, view_rays, view_shape

__all__ = ["MASK_REASONS", "SATURATED_FRACTION", "SUN_DISC_DEG", "SUN_RADIUS_DEG", "MaskReport", "auto_mask"]

#: Why a pixel is not fitted, in the order that names a pixel flagged by several rules.
MASK_REASONS = ("outside_image", "below_horizon", "sun_disc", "saturated")

#: The sun's angular radius seen from the Earth [degrees] (959.6″ at 1 AU).
SUN_RADIUS_DEG = 0.2666

#: Default half-angle of the masked sun disc [degrees]: five solar radii, for bloom.
SUN_DISC_DEG = 5 * SUN_RADIUS_DEG

#: Default saturation threshold as a fraction of the image's largest channel value.
SATURATED_FRACTION = 0.999


@dataclasses.dataclass(frozen=True, eq=False)
class MaskReport:
    """Which pixels :func:`auto_mask` keeps, and why it drops the others.

    Attributes
    ----------
    mask
        (H, W) bool ((n,) for :class:`atmos.Rays`), True for the pixels to fit
        (``fitting.fit(mask=report.mask)``).
    outside_image, below_horizon, sun_disc, saturated
        Of the mask's shape, True where that rule flags the pixel (see the module docstring); a rule
        that was switched off is all False. They may overlap.
    settings
        The thresholds used (``saturated``, ``clip_level``, ``sun_disc_deg``, ``horizon``,
        ``outside_image``, and ``saturation_level``: the absolute level applied, or None).
    """

    mask: np.ndarray
    outside_image: np.ndarray
    below_horizon: np.ndarray
    sun_disc: np.ndarray
    saturated: np.ndarray
    settings: dict = dataclasses.field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.mask.shape

    @property
    def kept(self) -> int:
        """Pixels fitted."""
        return int(self.mask.sum())

    @property
    def removed(self) -> int:
        """Pixels masked out by at least one rule (``kept + removed`` = all pixels)."""
        return int(self.mask.size - self.mask.sum())

    def reason(self, name: str) -> np.ndarray:
        """The bool array (the mask's shape) of one rule, by name (one of :data:`MASK_REASONS`)."""
        if name not in MASK_REASONS:
            raise InputError("reason", f"must be one of {', '.join(MASK_REASONS)}, got {name!r}")
        return getattr(self, name)

    @property
    def counts(self) -> dict[str, int]:
        """Pixels each rule flags (a pixel flagged by two rules counts in both)."""
        return {name: int(self.reason(name).sum()) for name in MASK_REASONS}

    def reason_index(self) -> np.ndarray:
        """Int, the mask's shape: 0 for kept pixels, else 1 + the index in :data:`MASK_REASONS` of the
        first rule that flags the pixel (what the report colours it by)."""
        index = np.zeros(self.shape, dtype=np.int64)
        for k, name in reversed(list(enumerate(MASK_REASONS, start=1))):
            index[self.reason(name)] = k
        return index

    @property
    def first_reason_counts(self) -> dict[str, int]:
        """Removed pixels by their first reason (:meth:`reason_index`); these sum to ``removed``."""
        index = self.reason_index()
        return {name: int(np.sum(index == k)) for k, name in enumerate(MASK_REASONS, start=1)}

    def summary(self) -> str:
        """One line: kept pixels and the count of each rule that flagged any."""
        flagged = ", ".join(f"{name.replace('_', ' ')} {n}" for name, n in self.counts.items() if n)
        return f"mask: {self.kept} of {self.mask.size} pixels fitted" + (f" (masked: {flagged})" if flagged else "")

    def to_dict(self) -> dict:
        """Counts and settings as plain JSON values (no per-pixel arrays)."""
        return {"kept": self.kept, "removed": self.removed, "counts": self.counts,
                "first_reason_counts": self.first_reason_counts, "settings": dict(self.settings)}


def _optional_positive(value, field: str, *, upper: float | None = None, closed_upper: bool = True):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(field, f"must be a number or None, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InputError(field, f"must be > 0 and finite, got {value:g}")
    if upper is not None and (value > upper if closed_upper else value >= upper):
        raise InputError(field, f"must be {'≤' if closed_upper else '<'} {upper:g}, got {value:g}")
    return value


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def auto_mask(
    target,
    camera: atmos.Camera | atmos.Rays,
    sun_direction,
    atmosphere: atmos.Atmosphere,
    *,
    saturated: float | None = SATURATED_FRACTION,
    clip_level: float | None = None,
    sun_disc_deg: float | None = SUN_DISC_DEG,
    horizon: bool = True,
    outside_image: bool = True,
) -> MaskReport:
    """Mask the pixels of ``target`` that the sky model cannot explain.

    Parameters
    ----------
    target
        (H, W, C) linear image matching ``camera``'s size, C at least the atmosphere's
        channels (extra channels are ignored); (n, C) for :class:`atmos.Rays`. Non-finite
        values count as saturated (a broken sensor value is no sky).
    camera
        The image's camera (any projection), or :class:`atmos.Rays` (the report's arrays
        are then (n,)).
    sun_direction
        Toward the sun, as for :func:`atmos.render` (need not be unit).
    atmosphere
        Its ``planet_radius`` [km] defines the ground for ``horizon``.
    saturated
        Fraction in (0, 1] of the image's largest channel value at or above which a pixel's
        channel is clipped; None disables this rule. The default 0.999 flags a clipped
        plateau; on an unclipped HDR image it flags only the few pixels within 0.1% of the
        brightest (pass None there).
    clip_level
        An absolute level > 0 [the image's units] at or above which a channel is clipped
        (1.0 for 8-bit or display-referred images); None (default) for none. With both rules
        given, a channel is clipped if either fires.
    sun_disc_deg
        Half-angle in (0, 180) [degrees] around the sun direction to mask; None disables.
    horizon
        Mask rays that meet the planet.
    outside_image
        Mask pixels that are not rays (outside a fisheye's circle).

    Returns
    -------
    MaskReport

    Raises
    ------
    InputError
        ``target`` of the wrong shape; ``saturated``, ``clip_level``, ``sun_disc_deg`` out of
        range; ``sun_direction`` invalid (:class:`atmos.SceneError`).

    Examples
    --------
    >>> import numpy as np, atmos
    >>> cam = atmos.Camera([0, 0, 6361], [1, 0, 6361], up=[0, 0, 1], fov_deg=90, width=8, height=8)
    >>> report = auto_mask(np.ones((8, 8, 3)) * 0.1, cam, [1, 0, 0.2], atmos.preset("earth"), saturated=None)
    >>> report.counts["below_horizon"], report.counts["sun_disc"], report.kept
    (32, 0, 32)
    """
    shape = view_shape(camera)
    channels = int(np.size(atmosphere.wavelengths))
    image = np.asarray(target, dtype=np.float64)
    if image.ndim != len(shape) + 1 or image.shape[:-1] != shape or image.shape[-1] < channels:
        raise InputError("target", f"must have shape {shape + (channels,)} to match the camera, got {image.shape}")
    image = image[..., :channels]
    fraction = _optional_positive(saturated, "saturated", upper=1.0)
    clip = _optional_positive(clip_level, "clip_level")
    disc = _optional_positive(sun_disc_deg, "sun_disc_deg", upper=180.0, closed_upper=False)
    sun = _unit_rows(check_sun_direction(sun_direction))

    # float64 rays: the horizon and sun-disc tests compare against thresholds that float32
    # rounding (~1e-7 rad) would blur at a camera ~1 m above the ground.
    with jax.enable_x64(True):
        origins, directions, in_image = view_rays(camera)
        origins, directions = (np.asarray(a, dtype=np.float64).reshape(shape + (3,)) for a in (origins, directions))
    in_image = in_image.reshape(shape)
    outside = ~in_image if outside_image else np.zeros(shape, bool)
    directions = _unit_rows(directions)

    ground = np.zeros(shape, bool)
    if horizon:
        radius = float(atmosphere.planet_radius)
        inward = np.sum(origins * directions, axis=-1) < 0
        # |o × d|² is the squared closest approach, without the cancellation of |o|² − (o·d)².
        closest2 = np.sum(np.cross(origins, directions) ** 2, axis=-1)
        ground = inward & (closest2 < radius * radius) & in_image

    sun_pixels = np.zeros(shape, bool)
    if disc is not None:
        # atan2(|d × s|, d·s): accurate at small angles, where arccos(d·s) loses half its digits.
        angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(directions, sun), axis=-1), directions @ sun))
        sun_pixels = (angle <= disc) & in_image

    clipped = np.zeros(shape, bool)
    level = None
    finite = np.isfinite(image).all(axis=-1)
    if fraction is not None or clip is not None:
        values = image[in_image & finite]
        peak = float(values.max()) if values.size else 0.0
        levels = ([fraction * peak] if fraction is not None and peak > 0 else []) + ([clip] if clip is not None else [])
        if levels:
            level = min(levels)
            clipped = np.any(image >= level, axis=-1)
    clipped = (clipped | ~finite) & in_image

    keep = ~(outside | ground | sun_pixels | clipped)
    settings = {"saturated": fraction, "clip_level": clip, "saturation_level": level, "sun_disc_deg": disc,
                "horizon": bool(horizon), "outside_image": bool(outside_image)}
    return MaskReport(mask=keep, outside_image=outside, below_horizon=ground, sun_disc=sun_pixels,
                      saturated=clipped, settings=settings)
