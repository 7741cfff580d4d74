"""Fitting: recovery of the five parameters, robustness to the start, honest uncertainties.

Targets come from data_synthetic/ (rendered in float64 at the fit's own 16×8 steps).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import atmos
import fitting

DATA = Path(__file__).resolve().parents[1] / "data_synthetic"
TARGETS = sorted(p.stem for p in DATA.glob("*.exr"))
FIVE = fitting.DEFAULT_FREE


def load_target(name):
    target, _ = atmos.read_image(DATA / f"{name}.exr")
    scene = atmos.load_scene(DATA / f"{name}.scene.json")
    truth = atmos.load_atmosphere(DATA / f"{name}.truth.json")
    return target, scene, truth


def small_target(name, size=32):
    """The target's scene re-rendered at size×size from its truth (float64, 16×8 steps):
    a quarter of the rays of the committed 64² file, for the many-fit statistical tests."""
    import jax

    _, scene, truth = load_target(name)
    scene = scene.replace(camera=scene.camera.resized(size, size))
    with jax.enable_x64(True):
        target = np.asarray(scene.replace(atmosphere=truth).render())
    return target, scene, truth


def max_relative_error(fitted, truth, keys=FIVE):
    return max(abs(float(getattr(fitted, k)) / float(getattr(truth, k)) - 1) for k in keys)


def scaled_start(truth, factor, dg):
    return truth.replace(**{k: factor * float(getattr(truth, k)) for k in ("K_R", "K_M", "H_R", "H_M")},
                         g=float(np.clip(float(truth.g) + dg, -0.95, 0.95)))


def test_targets_exist():
    """data_synthetic holds the six documented targets."""
    assert TARGETS == sorted(["earth_limb_noon", "terminator_dusk", "sunset_ground", "hazy", "mars_thin", "oneil"])


@pytest.mark.parametrize("name", TARGETS)
def test_recovers_parameters_from_the_scene_start(name):
    """From the scene's start (earth-preset values) all five parameters come back to ≤ 1e-4
    (oneil with |g| ≤ 0.995 bounds: its truth is beyond the default 0.98)."""
    target, scene, truth = load_target(name)
    # O'Neil's demo aerosol has g = 0.99, beyond the default fit bound |g| ≤ 0.98.
    bounds = {"g": (-0.995, 0.995)} if name == "oneil" else None
    result = fitting.fit(target, scene.camera, scene.sun_direction, scene.atmosphere, bounds=bounds)
    assert result.success, result.message
    assert max_relative_error(result.atmosphere, truth) <= 1e-4


@pytest.mark.parametrize("name", ["earth_limb_noon", "sunset_ground", "terminator_dusk"])
@pytest.mark.parametrize(("factor", "dg"), [(0.5, -0.2), (2.0, 0.2), (0.5, 0.2), (2.0, -0.2)])
def test_recovers_parameters_from_far_starts(name, factor, dg):
    """Starts 0.5× and 2× off in K and H, with g ± 0.2, converge to the truth within 1e-4 (within
    the default fit bounds, but for one start whose path leaves them, see below)."""
    target, scene, truth = load_target(name)
    bounds = None
    if (name, factor, dg) == ("sunset_ground", 2.0, -0.2):
        # Its Levenberg–Marquardt path crosses g = 0.9986 and H_M = 21 m on its way back to
        # the truth (measured, unbounded): outside |g| ≤ 0.98 and H_M ≥ 0.2 km, where it stops.
        bounds = {"g": (-0.9989, 0.9989), "H_M": (0.01, 60.0)}
    result = fitting.fit(target, scene.camera, scene.sun_direction, scaled_start(truth, factor, dg), bounds=bounds)
    assert result.success, result.message
    assert max_relative_error(result.atmosphere, truth) <= 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["earth_limb_noon", "sunset_ground"])
def test_random_starts_success_rate(name):
    """Over 30 random starts (log-uniform 0.5×–2×, g ± 0.2 within ±0.95) at least 95% recover the truth."""
    target, scene, truth = small_target(name)
    rng = np.random.default_rng(1)
    successes = 0
    for _ in range(30):
        start = truth.replace(
            **{k: float(getattr(truth, k)) * 2 ** rng.uniform(-1, 1) for k in ("K_R", "K_M", "H_R", "H_M")},
            # inside the default fit bounds |g| ≤ 0.98, like scaled_start
            g=float(np.clip(float(truth.g) + rng.uniform(-0.2, 0.2), -0.95, 0.95)),
        )
        result = fitting.fit(target, scene.camera, scene.sun_direction, start)
        successes += bool(result.success and max_relative_error(result.atmosphere, truth) <= 1e-4)
    print(f"{name}: {successes}/30 random starts recovered the truth")
    assert successes >= 29  # ≥ 95 % of 30


@pytest.mark.slow
def test_noise_coverage_of_two_sigma_intervals():
    """With Gaussian noise, truth ± 2σ covers the truth in about 95% of 50 fits × 5 parameters
    (started at the truth, so the mirrored-g restart is switched off)."""
    target, scene, truth = small_target("sunset_ground")
    noise = 0.01 * float(np.mean(target))
    rng = np.random.default_rng(7)
    covered = total = 0
    for _ in range(50):
        noisy = target + rng.normal(0.0, noise, target.shape)
        result = fitting.fit(noisy, scene.camera, scene.sun_direction, truth, reflect_g=False)
        assert result.success
        for label, value, sigma in zip(result.labels, result.values, result.uncertainty):
            covered += abs(value - float(getattr(truth, label))) <= 2 * sigma
            total += 1
    rate = covered / total
    print(f"2σ coverage: {covered}/{total} = {rate:.3f}")
    assert 0.88 <= rate <= 0.995


def test_degenerate_parameters_show_up_as_correlation():
    """From space, K_M and H_M enter mostly as their product: the fit reports |corr| > 0.9."""
    target, scene, truth = load_target("terminator_dusk")
    result = fitting.fit(target, scene.camera, scene.sun_direction, truth)
    i, j = result.labels.index("K_M"), result.labels.index("H_M")
    assert abs(result.correlation[i, j]) > 0.9
    assert np.allclose(np.diag(result.correlation), 1.0)


def test_free_exposure_and_rgb_parameters():
    """A target scaled by 0.7 is explained by a free exposure; RGB keys fit per channel."""
    target, scene, truth = load_target("sunset_ground")
    result = fitting.fit(0.7 * target, scene.camera, scene.sun_direction, truth.replace(K_R=1.3 * float(truth.K_R)),
                         free=("K_R", "exposure"))
    assert result.success and abs(result.exposure / 0.7 - 1) < 1e-6
    start = truth.replace(sun_intensity=[15.0, 25.0, 18.0])
    result = fitting.fit(target, scene.camera, scene.sun_direction, start, free=("sun_intensity",))
    assert result.labels == ("sun_intensity[0]", "sun_intensity[1]", "sun_intensity[2]")
    np.testing.assert_allclose(result.atmosphere.sun_intensity, truth.sun_intensity, rtol=1e-6)


def test_model_mismatch_bias_falls_with_steps():
    """A target rendered at 256×64 steps, fitted at 16×8 and 64×32: the bias shrinks with steps."""
    import jax

    _, scene, truth = load_target("earth_limb_noon")
    scene = scene.replace(camera=scene.camera.resized(32, 32))  # a quarter of the rays: this is about bias
    with jax.enable_x64(True):
        target = np.asarray(scene.replace(atmosphere=truth, view_steps=256, sun_steps=64).render())
    bias = {}
    for steps in ((16, 8), (64, 32)):
        result = fitting.fit(target, scene.camera, scene.sun_direction, truth, view_steps=steps[0], sun_steps=steps[1])
        bias[steps] = {k: float(getattr(result.atmosphere, k)) / float(getattr(truth, k)) - 1 for k in FIVE}
    print("relative bias:", bias)
    assert max(map(abs, bias[(64, 32)].values())) < max(map(abs, bias[(16, 8)].values()))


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
    """`atmos fit` on a target EXR writes a loadable FITTED.json and a report; `atmos render` reads it."""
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
    """A fit with scattering="multiple" of a multiple-scattering render of earth_full
    (absorption, ozone, a lit ground) recovers the five default parameters within 1% from a
    start 20–30% off, the tables' derivatives included; the same target fitted with the
    single-scattering model comes out biased by more than 1% (what the mode removes)."""
    truth = atmos.preset("earth_full")
    eye = [0.0, 0.0, 6360.5]
    camera = atmos.Camera(position=eye, look_at=[0.0, 1.0, 6360.75], up=[0, 0, 1], width=16, height=12, fov_deg=80)
    sun = [0.2, 0.6, 0.4]
    target = np.asarray(atmos.render(truth, camera, sun, scattering="multiple"))
    start = truth.replace(K_R=float(truth.K_R) * 1.3, K_M=float(truth.K_M) * 0.7, g=0.7, H_R=7.0, H_M=1.5)
    result = fitting.fit(target, camera, sun, start, scattering="multiple", reflect_g=False, max_steps=60)
    assert result.success
    for key in fitting.DEFAULT_FREE:
        assert float(getattr(result.atmosphere, key)) == pytest.approx(float(getattr(truth, key)), rel=1e-2), key
    biased = fitting.fit(target, camera, sun, start, reflect_g=False, max_steps=60)
    worst = max(abs(float(getattr(biased.atmosphere, k)) / float(getattr(truth, k)) - 1) for k in fitting.DEFAULT_FREE)
    assert worst > 0.01


# -- nuisances, bounds, priors, joint fits (issue 13) ------------------------------------------


def tiny_scene(width=16, height=12):
    """A ground view toward a low sun: sky over the horizon, few rays, one compile bucket."""
    camera = atmos.Camera(position=[0.0, 0.0, 6360.5], look_at=[0.0, 1.0, 6360.7], up=[0, 0, 1],
                          width=width, height=height, fov_deg=70)
    return camera, np.array([0.0, 1.0, 0.25])


def tiny_render(atmosphere, camera, sun):
    import jax

    with jax.enable_x64(True):
        return np.array(atmos.render(atmosphere, camera, sun), np.float64)  # a writable copy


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
    result = fitting.fit(target, camera, sun, start, free=("H_M", "exposure", "white_balance"), reflect_g=False)
    assert result.success, result.message
    assert result.labels == ("H_M", "exposure", "white_balance[0]", "white_balance[2]")
    np.testing.assert_allclose(result.white_balance, colour, rtol=1e-5)
    assert result.exposure == pytest.approx(3.7, rel=1e-5)
    assert float(result.atmosphere.H_M) == pytest.approx(1.2, rel=1e-4)
    assert result.prediction.shape == target.shape
    np.testing.assert_allclose(result.prediction, target, rtol=1e-4, atol=1e-9)
    grey = fitting.fit(target, camera, sun, start, free=("H_M", "exposure"), reflect_g=False)
    assert grey.loss > 1e3 * result.loss


def test_exposure_starts_at_the_closed_form_best_scale():
    """With exposure=None (auto) and only the exposure free, the fit starts at, and stays at,
    Σ L·T / Σ L² of the initial render L, computed here independently with atmos.render; at
    the true atmosphere that is the true scale (3.7) within 1e-6, where a start at 1 was 3.7× off."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    rendered = tiny_render(truth, camera, sun)
    target = 3.7 * rendered
    start = truth.replace(K_R=1.2 * float(truth.K_R))
    model = tiny_render(start, camera, sun)
    closed_form = float(np.sum(model * target) / np.sum(model * model))
    result = fitting.fit(target, camera, sun, start, free=("exposure",), max_steps=2)
    assert result.exposure == pytest.approx(closed_form, rel=1e-6)
    result = fitting.fit(target, camera, sun, truth, free=("K_R", "exposure"), max_steps=1, reflect_g=False)
    assert result.exposure == pytest.approx(3.7, rel=1e-6)
    fixed = fitting.fit(target, camera, sun, truth, free=("K_R",), exposure=3.7, max_steps=3, reflect_g=False)
    assert fixed.exposure == 3.7 and float(fixed.atmosphere.K_R) == pytest.approx(float(truth.K_R), rel=1e-6)


def test_bounds_hold_on_a_fit_that_would_run_away():
    """A target whose haze is 100 km high (H_M beyond the 60 km shell) drives H_M to the top of
    its default bounds, never beyond: the fit stops at 60 km, lists H_M in at_bounds and says
    so in its message; a per-fit bound (0.5, 20) is held the same way."""
    camera, sun = tiny_scene()
    truth = atmos.preset("earth")
    target = tiny_render(truth.replace(H_M=100.0), camera, sun)
    result = fitting.fit(target, camera, sun, truth, free=("H_M",), max_steps=60)
    assert float(result.atmosphere.H_M) <= 60.0
    assert float(result.atmosphere.H_M) == pytest.approx(60.0, rel=1e-2)
    assert result.at_bounds == ("H_M",)
    assert "H_M at its upper bound 60 km" in result.message
    assert result.bound_notes() == ("H_M at its upper bound 60 km",)
    assert result.bounds["H_M"] == pytest.approx((0.2, 60.0))
    held = fitting.fit(target, camera, sun, truth, free=("H_M",), bounds={"H_M": (0.5, 20)}, max_steps=60)
    assert 19.0 < float(held.atmosphere.H_M) <= 20.0 and held.at_bounds == ("H_M",)


def test_default_bounds_come_from_the_schema():
    """The schema's fit_bounds give H_M ∈ [shell/300, shell], H_R ∈ [shell/600, shell] of the base
    atmosphere, |g| ≤ 0.98 and K within 1e±3 of the start: checked on Earth (shell 60 km) and
    on O'Neil's planet in its own units (shell 0.25)."""
    import jax

    with jax.enable_x64(True):
        _check_default_bounds()


def test_a_solution_on_its_bound_maps_back_to_a_finite_start():
    """A fit that ended on a bound (its value rounds onto the end of the interval in the log
    coordinate) gives a finite ``u`` again: the mirrored-g restart starts from there, and a
    NaN start once ended a reference-image fit with "H_M: must be finite"."""
    import jax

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
    plain = fitting.fit(noisy, camera, sun, truth, free=("H_M",), weights=weights)
    x_d, s_d = float(plain.atmosphere.H_M), plain.uncertainty_of("H_M")
    mu = x_d + 2 * s_d
    pulled = fitting.fit(noisy, camera, sun, truth, free=("H_M",), weights=weights, priors={"H_M": (mu, s_d)})
    assert float(pulled.atmosphere.H_M) == pytest.approx(0.5 * (x_d + mu), abs=0.05 * 2 * s_d)
    assert pulled.uncertainty_of("H_M") == pytest.approx(s_d / np.sqrt(2), rel=0.05)
    assert pulled.loss > plain.loss  # the prior's own term counts
    pinned = fitting.fit(noisy, camera, sun, truth, free=("H_M",), weights=weights, priors={"H_M": (1.5, 1e-6)})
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
    result = fitting.fit_many(images, start, free=("K_M", "H_M", "exposure"), reflect_g=False)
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
    result = fitting.fit(target, camera, sun, truth.replace(H_M=2.0), free=("H_M",), max_steps=1, reflect_g=False)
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
    result = fitting.fit(target, camera, sun, truth.replace(H_M=1.6), free=("H_M",), reflect_g=False)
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
    plain = fitting.fit(target, camera, sun, start, free=("H_M",), reflect_g=False)
    robust = fitting.fit(target, camera, sun, start, free=("H_M",), loss="cauchy", reflect_g=False)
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
    result = fitting.fit(target, camera, sun, truth.replace(H_M=1.5), free=("H_M",), auto_mask=True, reflect_g=False)
    assert result.mask_report is not None and result.mask_report.below_horizon.sum() == report.below_horizon.sum()
    assert float(result.atmosphere.H_M) == pytest.approx(1.2, rel=1e-4)


def test_cli_joint_fit_of_two_targets_with_their_own_scenes(tmp_path):
    """`atmos fit A.exr B.exr` (scenes from the EXR headers, suns differ, exposures 0.5 and 2)
    fits one atmosphere: exit 0, H_M within 1e-4, one exposure per image in FITTED.json, and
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
    code = main(["fit", *paths, "--free", "H_M,exposure", "--bound", "H_M=0.5,5", "--prior", "H_M=1.2,10",
                 "-o", str(fitted), "--quiet"])
    assert code == 0
    data = json.loads(fitted.read_text())
    assert data["atmosphere"]["H_M"] == pytest.approx(1.2, rel=1e-4)
    assert data["fit"]["exposure"] == pytest.approx([0.5, 2.0], rel=1e-4)
    assert data["fit"]["parameters"]["H_M"]["bounds"] == [0.5, 5.0]
