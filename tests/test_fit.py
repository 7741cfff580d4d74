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
    """From the scene's start (earth-preset values) all five parameters come back to ≤ 1e-4."""
    target, scene, truth = load_target(name)
    result = fitting.fit(target, scene.camera, scene.sun_direction, scene.atmosphere)
    assert result.success, result.message
    assert max_relative_error(result.atmosphere, truth) <= 1e-4


@pytest.mark.parametrize("name", ["earth_limb_noon", "sunset_ground", "terminator_dusk"])
@pytest.mark.parametrize(("factor", "dg"), [(0.5, -0.2), (2.0, 0.2), (0.5, 0.2), (2.0, -0.2)])
def test_recovers_parameters_from_far_starts(name, factor, dg):
    """Starts 0.5× and 2× off in K and H, with g ± 0.2, converge to the truth within 1e-4."""
    target, scene, truth = load_target(name)
    result = fitting.fit(target, scene.camera, scene.sun_direction, scaled_start(truth, factor, dg))
    assert result.success, result.message
    assert max_relative_error(result.atmosphere, truth) <= 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["earth_limb_noon", "sunset_ground"])
def test_random_starts_success_rate(name):
    """Over 30 random starts (log-uniform 0.5×–2×, g ± 0.2) at least 95% recover the truth."""
    target, scene, truth = small_target(name)
    rng = np.random.default_rng(1)
    successes = 0
    for _ in range(30):
        start = truth.replace(
            **{k: float(getattr(truth, k)) * 2 ** rng.uniform(-1, 1) for k in ("K_R", "K_M", "H_R", "H_M")},
            g=float(truth.g) + rng.uniform(-0.2, 0.2),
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
    from atmos._cli import main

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
    from fitting._demo import fit_demo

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
