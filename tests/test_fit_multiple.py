"""A fit with multiple scattering of a fine multiple-scattering render (its own file: one
long test, which pytest-xdist can run beside the other fit files)."""

from __future__ import annotations

import pytest
from fit_cases import FINE, MODEL, max_relative_error, render64

import atmos
import fitting


@pytest.mark.slow
def test_multiple_scattering_fit_recovers_earth_full():
    """A fit with scattering="multiple" of a FINE multiple-scattering render of earth_full
    (absorption, ozone, a lit ground), from a start 20–30% off, lands within its model's bias
    of the truth, the tables' derivatives included; the same target fitted with the
    single-scattering model is far more biased (what the mode removes).

    The model, Gauss at 16 × 8 steps, is 1.7% of the peak radiance off this target (0.4% at
    32 × 16: the ozone tent's kinks and the lit ground, which the thin earth preset of the
    other tests lacks), which biases the fit measurably: K_R −1.9%, g −0.5%, H_R +1.7%, and
    the correlated pair K_M +16%, H_M −8.3%. The tolerances are those, rounded up: 3% on K_R,
    g, H_R and 25% on K_M, H_M. The single-scattering model is off by 24–29% on K_R, g and
    H_R (and 334% on K_M), so it is held to more than 10% on the worst of those three."""
    truth = atmos.preset("earth_full")
    eye = [0.0, 0.0, 6360.5]
    camera = atmos.Camera(position=eye, look_at=[0.0, 1.0, 6360.75], up=[0, 0, 1], width=16, height=12, fov_deg=80)
    sun = [0.2, 0.6, 0.4]
    target = render64(truth, camera, sun, scattering="multiple", **FINE)
    start = truth.replace(K_R=float(truth.K_R) * 1.3, K_M=float(truth.K_M) * 0.7, g=0.7, H_R=7.0, H_M=1.5)
    result = fitting.fit(target, camera, sun, start, scattering="multiple", reflect_g=False, max_steps=60, **MODEL)
    assert result.success
    tolerance = {"K_R": 0.03, "g": 0.03, "H_R": 0.03, "K_M": 0.25, "H_M": 0.25}
    for key in fitting.DEFAULT_FREE:
        assert float(getattr(result.atmosphere, key)) == pytest.approx(float(getattr(truth, key)), rel=tolerance[key]), key
    biased = fitting.fit(target, camera, sun, start, reflect_g=False, max_steps=60, **MODEL)
    assert max_relative_error(biased.atmosphere, truth, ("K_R", "g", "H_R")) > 0.1
