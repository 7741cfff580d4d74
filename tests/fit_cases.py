"""Targets and helpers shared by the fit tests (test_fit, test_fit_multiple, test_fit_options).

No target here is rendered by the model that fits it (an inverse crime: such a fit comes
back exact whatever its model's error). Every target is rendered in float64 with
Gauss–Legendre quadrature at 128 view × 32 sun steps (:data:`FINE`), 8× and 4× the fit's
steps; the fits model it with Gauss at 16 × 8 (:data:`MODEL`). See tests/test_fit.py's
docstring for how far apart the two are.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import numpy as np

import atmos
import fitting

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
TARGETS = sorted(p.stem for p in DATA.glob("*.exr"))
FIVE = fitting.DEFAULT_FREE

#: The integrator of every target: Gauss–Legendre, 8× the fit's view and 4× its sun steps.
FINE = dict(quadrature="gauss", view_steps=128, sun_steps=32)
#: The model of the recovery fits: Gauss–Legendre at the fit's default step counts.
MODEL = dict(quadrature="gauss", view_steps=16, sun_steps=8)
#: Width and height of the re-rendered targets [pixels].
SIZE = 16
#: How close a fit from a far start comes to the scene-start fit's solution (relative, per
#: parameter): both stop at the solver's tolerance 1e-8, which in the direction that the image
#: barely constrains (K_M against H_M) leaves up to 7e-9 (measured: terminator_dusk from 2×, g − 0.2).
FAR_TOLERANCE = 1e-7
#: O'Neil's demo aerosol has g = 0.99, beyond the default fit bound |g| ≤ 0.98: its truth
#: must be inside the bounds for a fit to reach it (every start below is inside both).
BOUNDS = {"oneil": {"g": (-0.995, 0.995)}}


def load_target(name):
    """The committed 64×64 target EXR (an inverse-crime render: only for input checks and the CLI), scene and truth."""
    target, _ = atmos.read_image(DATA / f"{name}.exr")
    scene = atmos.load_scene(DATA / f"{name}.scene.json")
    truth = atmos.load_atmosphere(DATA / f"{name}.truth.json")
    return target, scene, truth


def render64(atmosphere, camera, sun, **quadrature):
    """A float64 render as a writable NumPy array."""
    with jax.enable_x64(True):
        return np.array(atmos.render(atmosphere, camera, sun, **quadrature), np.float64)


@functools.cache
def fine_target(name, size=SIZE):
    """``(target, scene, truth)``: the scene at size×size, its truth rendered with :data:`FINE`."""
    _, scene, truth = load_target(name)
    scene = scene.replace(camera=scene.camera.resized(size, size))
    target = render64(truth, scene.camera, scene.sun_direction, **FINE)
    target.setflags(write=False)  # shared between tests
    return target, scene, truth


def values_of(atmosphere, keys=FIVE):
    return np.array([float(getattr(atmosphere, k)) for k in keys])


def max_relative_error(fitted, truth, keys=FIVE):
    return float(np.max(np.abs(values_of(fitted, keys) / values_of(truth, keys) - 1)))


def scaled_start(truth, factor, dg):
    return truth.replace(**{k: factor * float(getattr(truth, k)) for k in ("K_R", "K_M", "H_R", "H_M")},
                         g=float(np.clip(float(truth.g) + dg, -0.95, 0.95)))


@functools.cache
def model_error(name, quadrature="gauss", view_steps=16, sun_steps=8):
    """``(e, bias)`` of a model on :func:`fine_target`: ``e`` its largest pixel error over the
    target's peak radiance at the truth, ``bias`` the relative first-order bias of the five
    parameters it implies, ``−J⁺(model(truth) − target)`` (J by central differences, relative step 1e-5)."""
    target, scene, truth = fine_target(name)
    model = dict(quadrature=quadrature, view_steps=view_steps, sun_steps=sun_steps)
    x = values_of(truth)
    columns = []
    for k, key in enumerate(FIVE):
        h = 1e-5 * x[k]
        up, down = (render64(truth.replace(**{key: x[k] + s * h}), scene.camera, scene.sun_direction, **model)
                    for s in (1, -1))
        columns.append(((up - down) / (2 * h)).reshape(-1))
    residual = render64(truth, scene.camera, scene.sun_direction, **model) - target
    bias = -np.linalg.lstsq(np.stack(columns, axis=1), residual.reshape(-1), rcond=None)[0] / x
    return float(np.max(np.abs(residual)) / np.max(target)), bias


@functools.cache
def fit_from_scene_start(name):
    """The :data:`MODEL` fit of :func:`fine_target` from the scene's own start (earth-preset values)."""
    target, scene, _ = fine_target(name)
    return fitting.fit(target, scene.camera, scene.sun_direction, scene.atmosphere, bounds=BOUNDS.get(name), **MODEL)


def tiny_scene(width=16, height=12):
    """A ground view toward a low sun: sky over the horizon, few rays, one compile bucket."""
    camera = atmos.Camera(position=[0.0, 0.0, 6360.5], look_at=[0.0, 1.0, 6360.7], up=[0, 0, 1],
                          width=width, height=height, fov_deg=70)
    return camera, np.array([0.0, 1.0, 0.25])


def tiny_render(atmosphere, camera, sun):
    """A target: the :data:`FINE` float64 render (the fits below model it with :data:`MODEL`)."""
    return render64(atmosphere, camera, sun, **FINE)
