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
computed once per module (:func:`fine_target`).
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import numpy as np
import pytest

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


# -- nuisances, bounds, priors, joint fits (issue 13) ------------------------------------------


def tiny_scene(width=16, height=12):
    """A ground view toward a low sun: sky over the horizon, few rays, one compile bucket."""
    camera = atmos.Camera(position=[0.0, 0.0, 6360.5], look_at=[0.0, 1.0, 6360.7], up=[0, 0, 1],
                          width=width, height=height, fov_deg=70)
    return camera, np.array([0.0, 1.0, 0.25])


def tiny_render(atmosphere, camera, sun):
    """A target: the :data:`FINE` float64 render (the fits below model it with :data:`MODEL`)."""
    return render64(atmosphere, camera, sun, **FINE)


def test_white_balance_recovers_a_channel_ratio_and_the_prediction_matches():
    """A target with a sun colour 0.825 : 1 : 1.026 (the Hosek–Wilkie sun of issue 13) and a
    scale 3.7 is explained by a free exposure and white balance: gains and exposure come back
    to 1e-5 and the prediction equals the target; one exposure alone cannot (its fit keeps a
    residual), which is why the white balance exists."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    colour = np.array([0.825, 1.0, 1.026])
    target = 3.7 * colour * tiny_render(truth, camera, sun)
    start = truth.replace(H_M=1.6)
    result = fitting.fit(target, camera, sun, start, free=("H_M", "exposure", "white_balance"), reflect_g=False, **MODEL)
    assert result.success, result.message
    assert result.labels == ("H_M", "exposure", "white_balance[0]", "white_balance[2]")
    np.testing.assert_allclose(result.white_balance, colour, rtol=1e-5)
    assert result.exposure == pytest.approx(3.7, rel=1e-5)
    assert float(result.atmosphere.H_M) == pytest.approx(1.2, rel=1e-4)
    assert result.prediction.shape == target.shape
    np.testing.assert_allclose(result.prediction, target, rtol=1e-4, atol=1e-9)
    grey = fitting.fit(target, camera, sun, start, free=("H_M", "exposure"), reflect_g=False, **MODEL)
    assert grey.loss > 1e3 * result.loss


def test_exposure_starts_at_the_closed_form_best_scale():
    """With exposure=None (auto) and only the exposure free, the fit starts at, and stays at,
    Σ L·T / Σ L² of the initial render L (the fit's MODEL), computed here independently with
    atmos.render; at the true atmosphere that is the true scale (3.7) within 1e-6 (the model
    is 5e-7 of the peak radiance off the FINE target), where a start at 1 was 3.7× off."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    rendered = tiny_render(truth, camera, sun)
    target = 3.7 * rendered
    start = truth.replace(K_R=1.2 * float(truth.K_R))
    model = render64(start, camera, sun, **MODEL)  # the fit's initial render
    closed_form = float(np.sum(model * target) / np.sum(model * model))
    result = fitting.fit(target, camera, sun, start, free=("exposure",), max_steps=2, **MODEL)
    assert result.exposure == pytest.approx(closed_form, rel=1e-6)
    result = fitting.fit(target, camera, sun, truth, free=("K_R", "exposure"), max_steps=1, reflect_g=False, **MODEL)
    assert result.exposure == pytest.approx(3.7, rel=1e-6)
    fixed = fitting.fit(target, camera, sun, truth, free=("K_R",), exposure=3.7, max_steps=3, reflect_g=False, **MODEL)
    assert fixed.exposure == 3.7 and float(fixed.atmosphere.K_R) == pytest.approx(float(truth.K_R), rel=1e-6)


def test_bounds_hold_on_a_fit_that_would_run_away():
    """A target whose haze is 100 km high (H_M beyond the 60 km shell) drives H_M to the top of
    its default bounds, never beyond: the fit stops at 60 km, lists H_M in at_bounds and says
    so in its message; a per-fit bound (0.5, 20) is held the same way."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    target = tiny_render(truth.replace(H_M=100.0), camera, sun)
    result = fitting.fit(target, camera, sun, truth, free=("H_M",), max_steps=60, **MODEL)
    assert float(result.atmosphere.H_M) <= 60.0
    assert float(result.atmosphere.H_M) == pytest.approx(60.0, rel=1e-2)
    assert result.at_bounds == ("H_M",)
    # message is RESULTS[result] with the bound notes (compared as data, not text, elsewhere)
    assert result.message == "; ".join([fitting.RESULTS[result.result] or "converged", *result.bound_notes()])
    assert result.bound_notes() == ("H_M at its upper bound 60 km",)
    assert result.bounds["H_M"] == pytest.approx((0.2, 60.0))
    held = fitting.fit(target, camera, sun, truth, free=("H_M",), bounds={"H_M": (0.5, 20)}, max_steps=60, **MODEL)
    assert 19.0 < float(held.atmosphere.H_M) <= 20.0 and held.at_bounds == ("H_M",)


def test_default_bounds_come_from_the_schema():
    """The schema's fit_bounds give H_M ∈ [shell/300, shell], H_R ∈ [shell/600, shell] of the base
    atmosphere, |g| ≤ 0.98 and K within 1e±3 of the start: checked on Earth (shell 60 km) and
    on O'Neil's planet in its own units (shell 0.25)."""
    with jax.enable_x64(True):
        _check_default_bounds()


def test_a_solution_on_its_bound_maps_back_to_a_finite_start():
    """A fit that ended on a bound (its value rounds onto the end of the interval in the log
    coordinate) gives a finite ``u`` again: the mirrored-g restart starts from there, and a
    NaN start once ended a reference-image fit with "H_M: must be finite"."""
    with jax.enable_x64(True):
        base = atmos.preset("earth")
        free = fitting.FreeParameters(("H_M", "g")).bind(base, [1.0], [[1.0, 1.0, 1.0]])
        far = np.array([1e3, -1e3])  # deep in the saturated ends of both maps
        ended = np.asarray(free.values(far))
        assert ended[0] == pytest.approx(60.0, rel=1e-9) and ended[1] == pytest.approx(-0.98, rel=1e-9)
        u = free.to_unconstrained(base.replace(H_M=float(np.nextafter(60.0, 0)), g=0.98 - 1e-15))
        assert np.all(np.isfinite(u))
        np.testing.assert_allclose(free.values(np.asarray(u)), [60.0, 0.98], rtol=1e-9)


def _check_default_bounds():
    for base, shell in ((atmos.preset("earth"), 60.0), (atmos.preset("oneil").replace(g=0.9), 0.25)):
        free = fitting.FreeParameters(("H_M", "H_R", "g", "K_R")).bind(base, [1.0], [[1.0, 1.0, 1.0]])
        lower, upper = np.asarray(free.lower), np.asarray(free.upper)
        k_r = float(base.K_R)
        np.testing.assert_allclose(lower, [shell / 300, shell / 600, -0.98, 1e-3 * k_r], rtol=1e-12)
        np.testing.assert_allclose(upper, [shell, shell, 0.98, 1e3 * k_r], rtol=1e-12)
        u = free.to_unconstrained(base)
        np.testing.assert_allclose(free.values(np.asarray(u)), [float(base.H_M), float(base.H_R), float(base.g), k_r],
                                   rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"initial_g": 0.99}, "g"),
        ({"bounds": {"H_M": (2.0, 1.0)}}, "bounds"),
        ({"bounds": {"H_M": (0.5, float("nan"))}}, "bounds"),
        ({"bounds": {"g": (-0.5, 1.5)}}, "bounds"),
        ({"bounds": {"K_R": (1e-6, 1e-3)}}, "bounds"),
        ({"bounds": {"H_M": (1.5, 3.0)}}, "H_M"),
        ({"bounds": {"H_M": 3.0}}, "bounds"),
        ({"priors": {"H_M": (1.2, 0.0)}}, "priors"),
        ({"priors": {"H_M": (1.2, -1.0)}}, "priors"),
        ({"priors": {"K_R": (1e-4, 1e-5)}}, "priors"),
        ({"priors": {"H_M": 1.2}}, "priors"),
        ({"exposure": [1.0, 2.0]}, "exposure"),
    ],
)
def test_bad_bounds_and_priors_are_clear_errors(kwargs, field):
    """A start outside its bounds (g = 0.99 against |g| ≤ 0.98, H_M = 1.2 against (1.5, 3)), bounds
    reversed, non-finite, invalid for the parameter or on a parameter that is not free,
    priors with sigma ≤ 0, not a pair or not free, and one exposure per image for the wrong
    image count raise InputError naming the field before any solve."""
    camera, sun = tiny_scene(8, 6)
    initial = atmos.preset("earth").replace(g=kwargs.pop("initial_g", 0.76))
    target = np.full((6, 8, 3), 0.1)
    with pytest.raises(atmos.InputError) as info:
        fitting.fit(target, camera, sun, initial, free=("H_M", "g"), max_steps=1, **kwargs)
    assert info.value.field == field


def test_a_prior_combines_with_the_image_like_two_measurements():
    """With weights the pixels' inverse noise variances (so that residuals are in noise units,
    as the prior's are), a Gaussian prior (μ, σ) with σ equal to the image's own 1σ moves the
    estimate of a nearly linear problem halfway to μ and shrinks the 1σ by √2 — the closed
    form of two independent Gaussian measurements — to 5%; a very tight prior pins the value."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    clean = tiny_render(truth, camera, sun)
    noise = 0.02 * clean.mean()
    noisy = clean + np.random.default_rng(3).normal(0.0, noise, clean.shape)
    weights = np.full(clean.shape[:2], noise**-2)
    plain = fitting.fit(noisy, camera, sun, truth, free=("H_M",), weights=weights, **MODEL)
    x_d, s_d = float(plain.atmosphere.H_M), plain.uncertainty_of("H_M")
    mu = x_d + 2 * s_d
    pulled = fitting.fit(noisy, camera, sun, truth, free=("H_M",), weights=weights, priors={"H_M": (mu, s_d)}, **MODEL)
    assert float(pulled.atmosphere.H_M) == pytest.approx(0.5 * (x_d + mu), abs=0.05 * 2 * s_d)
    assert pulled.uncertainty_of("H_M") == pytest.approx(s_d / np.sqrt(2), rel=0.05)
    assert pulled.loss > plain.loss  # the prior's own term counts
    pinned = fitting.fit(noisy, camera, sun, truth, free=("H_M",), weights=weights, priors={"H_M": (1.5, 1e-6)}, **MODEL)
    assert float(pinned.atmosphere.H_M) == pytest.approx(1.5, abs=1e-5)


def test_fit_many_shares_the_atmosphere_and_recovers_per_image_exposures():
    """Two views of one atmosphere at different sun angles, scaled by 0.5 and 2: a joint fit
    recovers K_M and H_M (shared, one label each) within 1e-4 and each image's exposure within
    1e-5 (labels exposure@0, exposure@1); each prediction matches its own target."""
    camera, _ = tiny_scene()
    truth = atmos.preset("earth")
    suns = [np.array([0.0, 1.0, 0.25]), np.array([0.3, 0.8, 0.6])]
    scales = [0.5, 2.0]
    images = [fitting.FitImage(s * tiny_render(truth, camera, sun), camera, sun) for s, sun in zip(scales, suns)]
    start = truth.replace(K_M=1.3 * float(truth.K_M), H_M=1.5)
    result = fitting.fit_many(images, start, free=("K_M", "H_M", "exposure"), reflect_g=False, **MODEL)
    assert result.success, result.message
    assert result.labels == ("K_M", "H_M", "exposure@0", "exposure@1")
    assert max_relative_error(result.atmosphere, truth, ("K_M", "H_M")) <= 1e-4
    np.testing.assert_allclose(result.exposure, scales, rtol=1e-5)
    assert len(result.prediction) == 2 and len(result.white_balance) == 2
    for prediction, image in zip(result.prediction, images):
        np.testing.assert_allclose(prediction, image.target, rtol=1e-4, atol=1e-9)


def test_fit_many_bad_input():
    """fit_many refuses an empty list and items that are not FitImages, and names the image of
    a bad target (target[1])."""
    camera, sun = tiny_scene(8, 6)
    earth = atmos.preset("earth")
    good = fitting.FitImage(np.full((6, 8, 3), 0.1), camera, sun)
    for images, field in (([], "images"), ([good, "x"], "images"), ([good, fitting.FitImage(np.zeros((2, 2, 3)), camera, sun)], "target[1]")):
        with pytest.raises(atmos.InputError) as info:
            fitting.fit_many(images, earth, max_steps=1)
        assert info.value.field == field


def _result_with(**changes):
    base = dict(atmosphere=atmos.preset("earth"), exposure=1.0, success=True, result=fitting.RESULTS.successful, message="",
                steps=5, loss=1.0, free=fitting.FreeParameters(("g",)), values=np.array([0.76]),
                uncertainty=np.array([0.01]), correlation=np.eye(1), covariance=np.eye(1), residual_dof=10, history=(),
                seconds=0.1, at_bounds=(), condition=10.0)
    base.update(changes)
    return fitting.FitResult(**base)


@pytest.mark.parametrize(
    ("second", "kept"),
    [
        ({"loss": 0.5}, True),
        ({"loss": 1.5}, False),
        ({"loss": float("nan")}, False),
        ({"loss": 0.5, "condition": 10.0 * fitting.RESTART_CONDITION_FACTOR}, True),
        ({"loss": 0.5, "condition": 10.0 * fitting.RESTART_CONDITION_FACTOR * 1.01}, False),
        ({"loss": 0.5, "condition": float("inf")}, False),
        ({"loss": 0.5, "at_bounds": ("g",)}, False),
        ({"loss": 0.5, "result": fitting.RESULTS.restart_abandoned}, False),
    ],
)
def test_the_mirrored_g_restart_rule(second, kept):
    """The restart replaces the first solve only with a finite lower loss, not abandoned, a
    condition number within RESTART_CONDITION_FACTOR of the first's and no new component at a
    bound (g pinned at −0.98 with a lower loss is rejected: issue 13's backward aerosol)."""
    assert fitting.prefer_restart(_result_with(), _result_with(**second)) is kept


def test_a_first_solve_at_a_bound_may_be_replaced_by_one_at_the_same_bound():
    """A restart that shares the first solve's bound component and lowers the loss is kept;
    an infinite first condition number accepts any finite one."""
    first = _result_with(at_bounds=("g",), condition=float("inf"))
    assert fitting.prefer_restart(first, _result_with(loss=0.5, at_bounds=("g",)))


def test_message_is_the_results_text():
    """A budget-limited fit's message is RESULTS[result] (STYLE.md §4); success leaves it empty."""
    camera, sun = tiny_scene(8, 6)
    truth = atmos.preset("earth")
    target = tiny_render(truth, camera, sun)
    result = fitting.fit(target, camera, sun, truth.replace(H_M=2.0), free=("H_M",), max_steps=1, reflect_g=False, **MODEL)
    assert not result.success and result.result == fitting.RESULTS.nonlinear_max_steps_reached
    assert result.message == fitting.RESULTS[result.result]


def test_pixels_outside_a_fisheye_circle_are_never_fitted():
    """An all-sky fisheye target with garbage (1e6) in the corners outside its image circle
    fits as if the corners were not there: the truth comes back within 1e-4."""
    truth = atmos.preset("earth")
    camera = atmos.Camera(position=[0.0, 0.0, 6360.5], look_at=[0.0, 0.0, 6361.5], up=[0, 1, 0], width=12, height=12,
                          fov_deg=180, projection="fisheye")
    sun = np.array([0.0, 0.8, 0.4])
    target = tiny_render(truth, camera, sun)
    target[~atmos.pixel_mask(camera)] = 1e6
    result = fitting.fit(target, camera, sun, truth.replace(H_M=1.6), free=("H_M",), reflect_g=False, **MODEL)
    assert result.success and float(result.atmosphere.H_M) == pytest.approx(1.2, rel=1e-4)


def test_a_robust_loss_ignores_a_cloud_that_biases_least_squares():
    """A "cloud" (a block of sky 3× too bright, 1/8 of the pixels) biases a least-squares fit of
    H_M by more than 1%; Cauchy's loss (scale from the start's residuals' MAD) comes back
    within 1e-3 of the truth."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    target = tiny_render(truth, camera, sun)
    target[:3, 4:12] *= 3.0
    start = truth.replace(H_M=1.5)
    plain = fitting.fit(target, camera, sun, start, free=("H_M",), reflect_g=False, **MODEL)
    robust = fitting.fit(target, camera, sun, start, free=("H_M",), loss="cauchy", reflect_g=False, **MODEL)
    assert abs(float(plain.atmosphere.H_M) / 1.2 - 1) > 0.01
    assert float(robust.atmosphere.H_M) == pytest.approx(1.2, rel=1e-3)


def test_auto_mask_leaves_out_the_ground():
    """With auto_mask=True, garbage in the below-horizon pixels (the ground of a photo) does
    not move the fit: H_M comes back within 1e-4, and the mask report says what was dropped."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    target = tiny_render(truth, camera, sun)
    report = fitting.auto_mask(target, camera, sun, truth)
    assert report.below_horizon.any()
    target[report.below_horizon] = 50.0
    result = fitting.fit(target, camera, sun, truth.replace(H_M=1.5), free=("H_M",), auto_mask=True, reflect_g=False, **MODEL)
    assert result.mask_report is not None and result.mask_report.below_horizon.sum() == report.below_horizon.sum()
    assert float(result.atmosphere.H_M) == pytest.approx(1.2, rel=1e-4)


def test_cli_joint_fit_of_two_targets_with_their_own_scenes(tmp_path):
    """`atmos fit A.exr B.exr --quadrature gauss` (scenes from the EXR headers, suns differ,
    exposures 0.5 and 2) fits one atmosphere: exit 0, H_M within 1e-4, one exposure per image in FITTED.json, and
    --bound/--prior reach the fit (listed in its parameters' bounds)."""
    import json

    from atmos._app._cli import main

    camera, _ = tiny_scene()
    truth = atmos.preset("earth")
    paths = []
    for k, (scale, sun) in enumerate(((0.5, [0.0, 1.0, 0.25]), (2.0, [0.3, 0.8, 0.6]))):
        scene = atmos.Scene(atmosphere=truth.replace(H_M=1.5), camera=camera, sun_direction=np.asarray(sun))
        path = tmp_path / f"t{k}.exr"
        atmos.write_image(path, scale * tiny_render(truth, camera, np.asarray(sun)), scene=scene)
        paths.append(str(path))
    fitted = tmp_path / "fitted.json"
    code = main(["fit", *paths, "--free", "H_M,exposure", "--quadrature", "gauss", "--bound", "H_M=0.5,5", "--prior", "H_M=1.2,10",
                 "-o", str(fitted), "--quiet"])
    assert code == 0
    data = json.loads(fitted.read_text())
    assert data["atmosphere"]["H_M"] == pytest.approx(1.2, rel=1e-4)
    assert data["fit"]["exposure"] == pytest.approx([0.5, 2.0], rel=1e-4)
    assert data["fit"]["parameters"]["H_M"]["bounds"] == [0.5, 5.0]
