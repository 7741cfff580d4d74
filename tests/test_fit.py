"""Fitting: recovery of the five parameters, robustness to the start, honest uncertainties.

No target here is rendered by the model that fits it (an inverse crime: such a fit comes
back exact whatever its model's error). Every target is rendered in float64 with
Gauss–Legendre quadrature at 128 view × 32 sun steps (:data:`FINE`), 8× and 4× the fit's
steps. On the data_synthetic scenes that is converged (Gauss at 16 × 8 steps already agrees
with it to 1.5e-9–5e-7 of the peak radiance) and within 3e-5 of the peak radiance of
``atmos.reference``'s brute-force single scattering (measured at 16×16 on sunset_ground;
the reference takes a minute per image, too slow to render every target here).

The default model, the midpoint rule at 16 × 8 steps, is 0.6–9% of the peak radiance off
these targets, which biases K_M and H_M by tens of percent or more (H_M comes back 16× too
large on terminator_dusk, seen from space, where K_M and H_M are nearly degenerate);
:func:`test_midpoint_bias_falls_with_steps` shows that bias shrinking with its steps. The
recovery tests fit with Gauss at 16 × 8 steps (:data:`MODEL`, the quadrature
``fitting.fit_many`` recommends for finely rendered images), whose own error bounds what a
fit can recover; each tolerance below is stated with it (earth_full's ozone and lit ground
make that error far larger: see the multiple-scattering test).

Targets are 16×16 re-renders of the data_synthetic/ scenes (their truth, camera and sun),
computed once per process (:func:`fit_cases.fine_target`); the multiple-scattering fit is in
tests/test_fit_multiple.py, nuisances, bounds, priors, joint fits, masks and robust losses
in tests/test_fit_options.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from fit_cases import (
    DATA,
    FAR_TOLERANCE,
    FIVE,
    MODEL,
    TARGETS,
    fine_target,
    fit_from_scene_start,
    load_target,
    max_relative_error,
    model_error,
    scaled_start,
    values_of,
)

import atmos
import fitting


def test_targets_exist():
    """data_synthetic holds the six documented targets."""
    assert TARGETS == sorted(["earth_limb_noon", "terminator_dusk", "sunset_ground", "hazy", "mars_thin", "oneil"])


@pytest.mark.parametrize("name", TARGETS)
def test_recovers_parameters_from_the_scene_start(name):
    """From the scene's start (earth-preset values) the fit lands where its model's error puts
    it: at truth × (1 + bias), ``bias`` the first-order bias of :func:`model_error`, to 1% of
    that bias plus 1e-8 (the solver's tolerance; measured: within 2e-4 of the bias, 3e-8).
    Gauss at 16 × 8 steps is at most 5e-7 of the peak radiance off the FINE targets, and the
    bias it implies is at most 2e-4 on every parameter (1.7e-4: terminator_dusk's K_M, seen
    from space, where K_M and H_M are nearly degenerate)."""
    _, _, truth = fine_target(name)
    result = fit_from_scene_start(name)
    assert result.success, result.message
    error, bias = model_error(name)
    assert error < 1e-6 and np.max(np.abs(bias)) < 2e-4, (error, bias)
    relative = values_of(result.atmosphere) / values_of(truth) - 1
    np.testing.assert_array_less(np.abs(relative - bias), 1e-2 * np.abs(bias) + 1e-8)


@pytest.mark.parametrize("name", ["earth_limb_noon", "sunset_ground", "terminator_dusk"])
@pytest.mark.parametrize(("factor", "dg"), [(0.5, -0.2), (2.0, 0.2), (0.5, 0.2), (2.0, -0.2)])
def test_recovers_parameters_from_far_starts(name, factor, dg):
    """Starts 0.5× and 2× off in K and H, with g ± 0.2 (inside the default fit bounds), converge
    to the scene-start fit's solution (the model's least-squares minimum, which the test above
    puts at the model's bias from the truth) within FAR_TOLERANCE, none at a bound."""
    target, scene, truth = fine_target(name)
    result = fitting.fit(target, scene.camera, scene.sun_direction, scaled_start(truth, factor, dg), **MODEL)
    assert result.success, result.message
    assert result.at_bounds == ()
    assert max_relative_error(result.atmosphere, fit_from_scene_start(name).atmosphere) <= FAR_TOLERANCE


@pytest.mark.slow
@pytest.mark.parametrize("name", ["earth_limb_noon", "sunset_ground"])
def test_random_starts_success_rate(name):
    """Over 30 random starts (log-uniform 0.5×–2×, g ± 0.2 within ±0.95) at least 95% reach the
    scene-start fit's solution within FAR_TOLERANCE (as the far starts above)."""
    target, scene, truth = fine_target(name)
    solution = fit_from_scene_start(name).atmosphere
    rng = np.random.default_rng(1)
    successes = 0
    for _ in range(30):
        start = truth.replace(
            **{k: float(getattr(truth, k)) * 2 ** rng.uniform(-1, 1) for k in ("K_R", "K_M", "H_R", "H_M")},
            # inside the default fit bounds |g| ≤ 0.98, like scaled_start
            g=float(np.clip(float(truth.g) + rng.uniform(-0.2, 0.2), -0.95, 0.95)),
        )
        result = fitting.fit(target, scene.camera, scene.sun_direction, start, **MODEL)
        successes += bool(result.success and max_relative_error(result.atmosphere, solution) <= FAR_TOLERANCE)
    print(f"{name}: {successes}/30 random starts reached the solution")
    assert successes >= 29  # ≥ 95 % of 30


@pytest.mark.slow
def test_noise_coverage_of_two_sigma_intervals():
    """With seeded Gaussian noise (1% of the mean radiance), truth ± 2σ covers the truth in
    about 95% of 50 fits × 5 parameters (started at the truth, so the mirrored-g restart is
    off). Coverage is about the noise, so the model's own bias must be far below σ: checked
    first (under 0.1 σ for every parameter)."""
    target, scene, truth = fine_target("sunset_ground")
    noise = 0.01 * float(np.mean(target))
    rng = np.random.default_rng(7)
    _, bias = model_error("sunset_ground")
    covered = total = 0
    for k in range(50):
        noisy = target + rng.normal(0.0, noise, target.shape)
        result = fitting.fit(noisy, scene.camera, scene.sun_direction, truth, reflect_g=False, **MODEL)
        assert result.success
        if k == 0:
            np.testing.assert_array_less(np.abs(bias * values_of(truth)), 0.1 * result.uncertainty)
        for label, value, sigma in zip(result.labels, result.values, result.uncertainty):
            covered += abs(value - float(getattr(truth, label))) <= 2 * sigma
            total += 1
    rate = covered / total
    print(f"2σ coverage: {covered}/{total} = {rate:.3f}")
    assert 0.88 <= rate <= 0.995


def test_degenerate_parameters_show_up_as_correlation():
    """From space, K_M and H_M enter mostly as their product: the fit reports |corr| > 0.9."""
    result = fit_from_scene_start("terminator_dusk")
    i, j = result.labels.index("K_M"), result.labels.index("H_M")
    assert abs(result.correlation[i, j]) > 0.9
    assert np.allclose(np.diag(result.correlation), 1.0)


def test_free_exposure_and_rgb_parameters():
    """A target scaled by 0.7 is explained by a free exposure (to 1e-6: the model is 5e-7 of
    the peak radiance off the target); RGB keys fit per channel (to 1e-5)."""
    target, scene, truth = fine_target("sunset_ground")
    result = fitting.fit(0.7 * target, scene.camera, scene.sun_direction, truth.replace(K_R=1.3 * float(truth.K_R)),
                         free=("K_R", "exposure"), **MODEL)
    assert result.success and abs(result.exposure / 0.7 - 1) < 1e-6
    start = truth.replace(sun_intensity=[15.0, 25.0, 18.0])
    result = fitting.fit(target, scene.camera, scene.sun_direction, start, free=("sun_intensity",), **MODEL)
    assert result.labels == ("sun_intensity[0]", "sun_intensity[1]", "sun_intensity[2]")
    np.testing.assert_allclose(result.atmosphere.sun_intensity, truth.sun_intensity, rtol=1e-5)


def test_midpoint_bias_falls_with_steps():
    """The default midpoint model, fitted to a FINE target from the truth, is biased by its own
    error: on sunset_ground by more than 10% at 16 × 8 steps (which is why the recovery tests
    fit with Gauss), and by at least 4× less at 64 × 32 (the midpoint rule's error falls as
    the square of its step: measured 24% and 2.1%). (Seen from space, earth_limb_noon's nearly
    degenerate K_M and H_M slide along their valley instead: K_M is 12% off at 16 × 8, 146%
    at 64 × 32, with a loss barely different.)"""
    target, scene, truth = fine_target("sunset_ground")
    bias = {}
    for steps in ((16, 8), (64, 32)):
        result = fitting.fit(target, scene.camera, scene.sun_direction, truth, view_steps=steps[0], sun_steps=steps[1],
                             reflect_g=False)
        assert result.success, result.message
        bias[steps] = max_relative_error(result.atmosphere, truth)
    print("largest relative bias:", bias)
    assert bias[(16, 8)] > 0.1
    assert bias[(64, 32)] < 0.25 * bias[(16, 8)]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"target": np.zeros((8, 8, 3))}, "target"),
        ({"target": "nan"}, "target"),
        ({"mask": "none"}, "mask"),
        ({"free": ("K_R", "bogus")}, "bogus"),
        ({"free": ()}, "free"),
        ({"free": ("K_R", "K_R")}, "free"),
        ({"weights": np.ones((2, 2))}, "weights"),
        ({"weights": np.ones((64, 64, 3))}, "weights"),
        ({"weights": -np.ones((64, 64))}, "weights"),
        ({"mask": np.ones((2, 2), bool)}, "mask"),
        ({"exposure": 0.0}, "exposure"),
        ({"exposure": float("nan")}, "exposure"),
    ],
)
def test_bad_input_is_a_clear_error(change, field):
    """Size mismatch, NaN, an all-masked target, unknown/empty/repeated free sets, weights or
    a mask of the wrong shape and a non-positive exposure raise InputError naming the field."""
    target, scene, truth = load_target("sunset_ground")
    kwargs = {"target": target, "free": FIVE, "mask": None}
    kwargs.update(change)
    if isinstance(kwargs["target"], str):
        kwargs["target"] = target.copy()
        kwargs["target"][3, 3, 1] = np.nan
    if isinstance(kwargs["mask"], str):
        kwargs["mask"] = np.zeros(target.shape[:2], bool)
    with pytest.raises(atmos.InputError) as info:
        fitting.fit(kwargs.pop("target"), scene.camera, scene.sun_direction, truth, **kwargs)
    assert field in str(info.value)


def test_cli_fit_end_to_end(tmp_path):
    """`atmos fit` on a target EXR writes a loadable FITTED.json and a report; `atmos render` reads it.

    The committed target is rendered by the fit's own model (midpoint, 16 × 8 steps, float64),
    so the 1e-4 here checks the pipeline end to end, not the model (the tests above do that)."""
    from atmos._app._cli import main

    fitted = tmp_path / "fitted.json"
    code = main(["fit", str(DATA / "sunset_ground.exr"), "--scene", str(DATA / "sunset_ground.scene.json"),
                 "-o", str(fitted), "--report", str(tmp_path / "report"), "--quiet"])
    assert code == 0
    truth = atmos.load_atmosphere(DATA / "sunset_ground.truth.json")
    assert max_relative_error(atmos.load_atmosphere(fitted), truth) <= 1e-4
    assert (tmp_path / "report" / "report.png").stat().st_size > 10_000
    assert main(["render", str(DATA / "sunset_ground.scene.json"), "--atmosphere", str(fitted),
                 "-o", str(tmp_path / "again.exr")]) == 0


def test_demo_fit_pipeline(tmp_path, capsys):
    """The fitting half of `atmos demo` converges on its synthetic limb and writes its files."""
    from atmos._app._fit_demo import fit_demo

    assert fit_demo(tmp_path, size=24) == 0
    assert "converged" in capsys.readouterr().out
    for name in ("fit_target.exr", "fitted.json", "fit_report/report.png", "fit_report/report.json"):
        assert (tmp_path / name).exists(), name


def test_a_fit_that_needs_more_memory_than_is_available_is_refused_up_front(monkeypatch):
    """With less memory available than the fit's estimate (FIT_BYTES_PER_RAY per modelled ray),
    fitting.fit raises InputError naming the target before any work; with the memory there,
    or where the system does not report it, the same call proceeds."""
    import atmos._resources

    target, scene, truth = load_target("sunset_ground")
    monkeypatch.setattr(atmos._resources, "available_memory", lambda: 1 << 20)
    with pytest.raises(atmos.InputError, match=r"^target: a fit of 4096 pixels .* needs about 0\.0117 GiB"):
        fitting.fit(target, scene.camera, scene.sun_direction, truth, max_steps=1)
    monkeypatch.setattr(atmos._resources, "available_memory", lambda: None)
    assert np.isfinite(fitting.fit(target, scene.camera, scene.sun_direction, truth, max_steps=1, reflect_g=False).loss)
