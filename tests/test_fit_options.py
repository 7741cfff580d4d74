"""Fits with nuisances (exposure, white balance), bounds, priors, several images, masks and
robust losses (issue 13), on tiny FINE targets fitted with the MODEL quadrature
(tests/fit_cases.py)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tree_allclose
from fit_cases import MODEL, max_relative_error, render64, tiny_render, tiny_scene

import atmos
import fitting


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


def test_the_compiled_solution_equals_the_eager_one_and_the_full_jacobians_diagonal():
    """The statistics' physical view of a solution u (fitting._result._solution: atmosphere,
    exposures, gains, values, dx/du, fractions) is one compiled program; it equals the same
    code run eagerly to rounding, and its dx/du is the diagonal of jax.jacfwd of the values
    (what the eager statistics took; the Jacobian is diagonal), for a free set with a
    per-channel row and the nuisances."""
    from fitting._problem import build_problem
    from fitting._result import _solution, _solution_eager

    camera, sun = tiny_scene(8, 6)
    truth = atmos.preset("earth")
    target = tiny_render(truth, camera, sun)
    free = ("K_M", "H_M", "g", "sun_intensity", "exposure", "white_balance")
    with jax.enable_x64(True):
        problem = build_problem([fitting.FitImage(target, camera, sun)], truth.replace(H_M=2.0), free=free).problem
        u = jnp.asarray(np.linspace(-0.3, 0.4, problem.free.size)) + jnp.asarray(
            problem.free.to_unconstrained(truth.replace(H_M=2.0), np.ones(1), np.ones((1, 3))))
        compiled, eager = _solution(problem, u), _solution_eager(problem, u)
        full = np.asarray(jax.jacfwd(problem.free.values)(u))
    assert tree_allclose(compiled, eager, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(np.asarray(compiled[4]), full.diagonal(), rtol=1e-13)
    assert np.count_nonzero(full - np.diag(full.diagonal())) == 0


def test_statistics_from_the_solver_state_equal_a_fresh_jacobian():
    """A fit's loss, covariance and condition come from the (J, r) of the solver's final
    state: they equal finish_solve's with J computed afresh at the same u (to rounding). A
    non-finite u falls back to the start and computes J there, ignoring the solver's."""
    import optimistix as optx

    from fitting._problem import build_problem
    from fitting._result import finish_solve

    camera, sun = tiny_scene(8, 6)
    truth = atmos.preset("earth")
    target = tiny_render(truth, camera, sun)
    start = truth.replace(H_M=2.0)
    result = fitting.fit(target, camera, sun, start, free=("H_M",), max_steps=3, reflect_g=False, **MODEL)
    with jax.enable_x64(True):
        prepared = build_problem([fitting.FitImage(target, camera, sun)], start, free=("H_M",), **MODEL)
        problem, u0 = prepared.problem, prepared.u0
        u = problem.free.to_unconstrained(result.atmosphere, np.ones(1), np.ones((1, 3)))
        finish = partial(finish_solve, problem, u0, done=False, result=optx.RESULTS.successful,
                                   abandoned=False, history=result.history, seconds=0.0,
                                   constant_loss=prepared.constant_loss, fitted=prepared.fitted)
        fresh = finish(u)
        bogus = (np.ones((3 * problem.origins.shape[0] + u.size, u.size)), np.ones(3 * problem.origins.shape[0] + u.size))
        fallen, at_start = finish(np.full_like(u, np.nan), jacobian=bogus), finish(u0)
    assert fresh.loss == pytest.approx(result.loss, rel=1e-9)
    np.testing.assert_allclose(fresh.covariance, result.covariance, rtol=1e-8)
    assert fresh.condition == pytest.approx(result.condition, rel=1e-8)
    assert fallen.result == fitting.RESULTS.nonfinite_parameters
    assert fallen.loss == at_start.loss and np.array_equal(fallen.covariance, at_start.covariance)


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


def test_a_spectral_fit_of_an_rgb_image_projects_through_the_observer_and_recovers_the_aerosol():
    """A 9-wavelength atmosphere fitted to the sRGB colour of its own finer render (gauss 48×24 against the fit's
    16×8) through response="sRGB" recovers K_M and H_M within 2% and the exposure, its prediction RGB: fails if the
    projection is left out of the residuals, the start's best scale or the prediction."""
    wavelengths = [0.40, 0.44, 0.48, 0.52, 0.56, 0.60, 0.64, 0.68, 0.72]
    truth = atmos.preset("earth", wavelengths=wavelengths, K_M=3e-4, H_M=1.2,
                         sun_intensity=atmos.solar_irradiance(wavelengths))
    camera = atmos.Camera(position=(0, 0, 6360.3), look_at=(1, 0, 6360.5), fov_deg=100, width=12, height=8)
    sun = (0.4, 0.3, 0.4)
    spectrum = np.asarray(atmos.render(truth, camera, sun, quadrature="gauss", view_steps=48, sun_steps=24))
    target = 2.0 * np.asarray(atmos.spectrum_to_rgb(spectrum, wavelengths))
    result = fitting.fit(target, camera, sun, truth.replace(K_M=1e-4, H_M=2.0), free=("K_M", "H_M", "exposure"),
                         quadrature="gauss", response="sRGB")
    assert result.success, result.message
    assert float(result.atmosphere.K_M) == pytest.approx(3e-4, rel=0.02)
    assert float(result.atmosphere.H_M) == pytest.approx(1.2, rel=0.02)
    assert result.exposure == pytest.approx(2.0, rel=0.01) and result.prediction.shape == (8, 12, 3)
    with pytest.raises(atmos.InputError, match="response"):
        fitting.fit(target, camera, sun, truth, free="K_M", response=np.ones((3, 3)))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"exposure": "1"}, "exposure"),
        ({"exposure": True}, "exposure"),
        ({"max_steps": "5"}, "max_steps"),
        ({"max_steps": 5.0}, "max_steps"),
        ({"max_steps": True}, "max_steps"),
        ({"max_steps": -1}, "max_steps"),
        ({"rtol": "1e-6"}, "rtol"),
        ({"atol": float("nan")}, "atol"),
        ({"atol": -1e-6}, "atol"),
        ({"float64": "yes"}, "float64"),
        ({"float64": 1}, "float64"),
        ({"reflect_g": None}, "reflect_g"),
        ({"auto_mask": "true"}, "auto_mask"),
        ({"progress": 3}, "progress"),
        ({"free": 3}, "free"),
        ({"free": None}, "free"),
        ({"bounds": [1.0, 2.0]}, "bounds"),
        ({"priors": "H_M"}, "priors"),
        ({"weights": "x"}, "weights"),
        ({"target": "x"}, "target"),
        ({"target": np.full((6, 8, 3), "0.1")}, "target"),
        ({"initial": {"K_M": 1e-3}}, "initial"),
    ],
)
def test_a_solver_option_of_the_wrong_type_is_refused_naming_it(kwargs, field):
    """Python would convert "1", True or 5.0 silently (float("1") is 1.0, True is 1), and a
    number where names, a list where a dict or a dict where an Atmosphere is expected would
    fail deep inside with a TypeError: each argument is checked for its type and range
    first, one InputError naming it, in
    fit (and fit_many through it) and in fit_batch alike (progress is not a fit_batch option)."""
    camera, sun = tiny_scene(8, 6)
    options = {"max_steps": 1, "free": ("H_M",), **kwargs}
    initial, target = options.pop("initial", atmos.preset("earth")), options.pop("target", np.full((6, 8, 3), 0.1))
    with pytest.raises(atmos.InputError) as info:
        fitting.fit(target, camera, sun, initial, **options)
    assert info.value.field == field
    with pytest.raises(atmos.InputError) as info:
        fitting.fit_batch([target, target], camera, sun, initial, **options)
    assert info.value.field in (field, f"{field}[0]")  # fit_batch names the target of a per-target value


def test_the_solvers_prediction_equals_a_render_of_its_solution():
    """A fit's prediction at its modelled pixels is the solver's last accepted radiance (the
    residuals' aux), and at masked pixels a render: both equal predict_images' render of the
    fitted atmosphere at every pixel (to rounding), with a free exposure whose start, too,
    comes from the solver's step. Fails if the aux rows are put on the wrong pixels, left
    unscaled by the exposure, or the masked pixels are left out."""
    from fitting._problem import build_problem, predict_images

    camera, sun = tiny_scene(8, 6)
    truth = atmos.preset("earth")
    target = 0.7 * tiny_render(truth, camera, sun)
    mask = np.ones(target.shape[:2], bool)
    mask[2:4, 1:5] = False
    for image_mask in (None, mask):
        result = fitting.fit(target, camera, sun, truth.replace(H_M=1.6), free="H_M,exposure", mask=image_mask,
                             reflect_g=False, **MODEL)
        with jax.enable_x64(True):
            prepared = build_problem([fitting.FitImage(target, camera, sun, image_mask)], truth, free="H_M,exposure",
                                     **MODEL)
            rendered = predict_images(prepared.problem, result.atmosphere, [result.exposure], [result.white_balance],
                                      prepared.images)[0]
        assert result.success and result.exposure == pytest.approx(0.7, rel=1e-6)
        np.testing.assert_allclose(result.prediction, rendered, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(result.prediction, target, rtol=1e-5, atol=1e-9)


def test_residuals_structs_are_the_traced_shapes():
    """The solver is initialised from residuals_structs instead of tracing the model for the
    shapes of its residuals and radiance: they equal jax.eval_shape's, without and with priors
    (one more residual per free component)."""
    from fitting._problem import build_problem, residuals_and_aux, residuals_structs

    camera, sun = tiny_scene(8, 6)
    truth = atmos.preset("earth")
    target = tiny_render(truth, camera, sun)
    with jax.enable_x64(True):
        for options in ({}, {"priors": {"H_M": (1.2, 0.1)}, "free": "H_M,K_M,exposure"}):
            prepared = build_problem([fitting.FitImage(target, camera, sun)], truth, **{"free": "H_M", **options},
                                     **MODEL)
            traced = jax.eval_shape(residuals_and_aux, jnp.asarray(prepared.u0), prepared.problem)
            assert residuals_structs(prepared.problem) == traced
