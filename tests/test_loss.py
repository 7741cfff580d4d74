"""Robust losses (fitting._loss): ρ-residuals against the closed forms of Huber and Cauchy,
their derivatives (finite at 0), validation, the default scale, and a toy line fit with
outliers solved by optimistix's Levenberg–Marquardt."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from conftest import fuzz_examples
from hypothesis import given, settings
from hypothesis import strategies as st

import atmos
import fitting
from fitting import LOSSES, check_loss, default_loss_scale, rho, robust_residuals


def rho_closed_form(r, loss, s):
    """ρ(r) in float64 numpy, written from the textbook formulas (independent of fitting._loss)."""
    r = np.asarray(r, dtype=np.float64)
    if loss == "linear":
        return 0.5 * r**2
    if loss == "huber":
        return np.where(np.abs(r) <= s, 0.5 * r**2, s * np.abs(r) - 0.5 * s**2)
    return 0.5 * s**2 * np.log1p((r / s) ** 2)


def influence_closed_form(r, loss, s):
    """ψ(r) = ρ'(r) from the textbook formulas."""
    r = np.asarray(r, dtype=np.float64)
    if loss == "linear":
        return r
    if loss == "huber":
        return np.where(np.abs(r) <= s, r, s * np.sign(r))
    return r / (1 + (r / s) ** 2)


# No subnormals: XLA on CPU flushes them to zero, which is not the loss's doing.
residual_arrays = st.lists(st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False), min_size=1, max_size=40)
scales = st.floats(1e-3, 1e2)


@settings(max_examples=fuzz_examples(60))
@given(r=residual_arrays, scale=scales, loss=st.sampled_from(LOSSES))
def test_half_sum_of_squared_rho_residuals_is_the_robust_cost(r, scale, loss):
    """½Σr̃² equals Σρ(r) from the closed forms, and r̃ keeps r's sign: otherwise LM on r̃
    would minimise a different cost (a wrong branch, a lost factor 2, a sign flip)."""
    with jax.enable_x64(True):
        tilde = np.asarray(robust_residuals(jnp.asarray(r, dtype=jnp.float64), loss, scale))
        expected = rho_closed_form(r, loss, scale)
        assert np.allclose(0.5 * tilde**2, expected, rtol=1e-12, atol=1e-300)
        assert math.isclose(0.5 * float(tilde @ tilde), float(expected.sum()), rel_tol=1e-12, abs_tol=1e-300)
        assert np.all(np.sign(tilde) == np.sign(r))
        assert np.allclose(np.asarray(rho(jnp.asarray(r), loss, scale)), expected, rtol=1e-12, atol=1e-300)


@settings(max_examples=fuzz_examples(60))
@given(r=st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False), scale=scales, loss=st.sampled_from(("huber", "cauchy")))
def test_derivative_is_the_influence_over_the_rho_residual(r, scale, loss):
    """dr̃/dr = ψ(r)/r̃ (chain rule on ½r̃² = ρ), with ψ from the closed forms, and 1 at r = 0;
    a double-where slip or a √ of 0 would give NaN or a wrong slope at the branch points."""
    with jax.enable_x64(True):
        slope = float(jax.grad(lambda x: robust_residuals(x, loss, scale))(jnp.float64(r)))
        tilde = float(robust_residuals(jnp.float64(r), loss, scale))
        expected = 1.0 if abs(r) < 1e-6 * scale else float(influence_closed_form(r, loss, scale)) / tilde
        assert math.isfinite(slope)
        assert math.isclose(slope, expected, rel_tol=1e-8, abs_tol=1e-14)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("loss", LOSSES)
def test_value_and_first_two_derivatives_are_finite_at_zero_and_at_the_scale(loss, dtype, x64):
    """At r = 0 and r = ±s (Huber's branch point) the value, the slope (1 at 0) and the
    curvature are finite in float32 and float64, and the dtype is kept: a 0/0 in log1p(t)/t
    or √(2s|r| − s²) would show up here first."""
    s = 0.7
    r = jnp.asarray([0.0, -0.0, s, -s, 1e-30, 1e-6], dtype=dtype)
    f = lambda x: robust_residuals(x, loss, s)  # noqa: E731
    assert f(r).dtype == dtype
    slopes = jax.vmap(jax.grad(f))(r)
    curvatures = jax.vmap(jax.grad(jax.grad(f)))(r)
    assert np.all(np.isfinite(np.asarray(slopes))) and np.all(np.isfinite(np.asarray(curvatures)))
    assert float(slopes[0]) == 1.0 and float(slopes[1]) == 1.0
    assert np.allclose(np.asarray(f(r)[4:]), np.asarray(r[4:]), rtol=1e-6)  # ½r² near 0: r̃ = r + O(r³)
    jac = jax.jacfwd(f)(r)
    assert np.all(np.isfinite(np.asarray(jac)))


def test_linear_is_the_identity_and_huber_is_identity_inside_the_scale():
    """"linear" returns r unchanged (plain least squares); Huber leaves |r| ≤ s exactly as it
    is and maps 3 at s = 1 to √5; Cauchy at r = s gives s·√log 2."""
    r = jnp.asarray([-2.0, -0.5, 0.0, 0.25, 1.0, 3.0])
    assert robust_residuals(r, "linear", None) is r
    huber = np.asarray(robust_residuals(r, "huber", 1.0))
    assert np.array_equal(huber[1:5], np.asarray(r[1:5]))
    assert math.isclose(huber[5], math.sqrt(5.0), rel_tol=1e-6)
    assert math.isclose(huber[0], -math.sqrt(3.0), rel_tol=1e-6)
    assert math.isclose(float(robust_residuals(2.0, "cauchy", 2.0)), 2.0 * math.sqrt(math.log(2.0)), rel_tol=1e-6)


@pytest.mark.parametrize(
    "loss, scale, field, rule",
    [
        ("l2", None, "loss", "must be one of linear, huber, cauchy, got 'l2'"),
        (None, None, "loss", "must be one of"),
        ("huber", 0.0, "loss_scale", "must be > 0"),
        ("cauchy", -1.0, "loss_scale", "must be > 0"),
        ("huber", math.nan, "loss_scale", "must be > 0"),
        ("huber", math.inf, "loss_scale", "must be > 0"),
        ("huber", "1", "loss_scale", "must be a number"),
        ("huber", True, "loss_scale", "must be a number"),
    ],
)
def test_bad_loss_or_scale_raises_input_error_naming_the_field(loss, scale, field, rule):
    """Unknown names and non-positive, non-finite or non-numeric scales are InputErrors with
    the field the CLI prints (exit 2), not a NaN fit later."""
    with pytest.raises(atmos.InputError) as info:
        check_loss(loss, scale)
    assert info.value.field == field and info.value.rule.startswith(rule)


def test_check_loss_returns_the_name_and_a_float_scale():
    """Valid input comes back normalised: the name, a float scale or None."""
    assert check_loss("huber", 2) == ("huber", 2.0)
    assert check_loss("cauchy", np.float32(0.5)) == ("cauchy", 0.5)
    assert check_loss("linear") == ("linear", None)


def test_default_scale_estimates_sigma_despite_outliers():
    """1.4826·MAD is σ for Gaussian residuals (within 5% on 20 000 samples) and stays within
    1.5σ with 20% gross outliers, where the RMS is 40× off: the scale must not follow the
    outliers it is meant to reject. Degenerate inputs fall back to the RMS, then 1."""
    rng = np.random.default_rng(3)
    sigma = 2.0
    clean = rng.normal(0.0, sigma, 20_000)
    assert abs(default_loss_scale(clean) / sigma - 1) < 0.05
    dirty = clean.copy()
    dirty[:4000] += 400.0
    assert default_loss_scale(dirty) < 1.5 * sigma
    assert np.sqrt(np.mean(dirty**2)) > 40 * sigma
    assert default_loss_scale(np.zeros(7)) == 1.0
    assert math.isclose(default_loss_scale([0.0, 0.0, 0.0, 2.0]), 1.0)  # MAD 0 → RMS √(4/4)
    assert default_loss_scale([np.nan, np.inf]) == 1.0


def _line_with_outliers(seed=0, n=200, fraction=0.2):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 1.0, n)
    y = 2.0 * x + 0.5 + rng.normal(0.0, 0.01, n)
    bad = rng.permutation(n)[: int(fraction * n)]
    y[bad] += rng.uniform(0.5, 2.0, bad.size)  # one-sided, like clouds brighter than the sky
    return x, y


@pytest.mark.parametrize("loss, tolerance", [("huber", 0.02), ("cauchy", 3e-3)])
def test_levenberg_marquardt_on_rho_residuals_recovers_the_inlier_line(loss, tolerance, x64):
    """y = 2x + 0.5 with σ = 0.01 and 20% of points pushed up by 0.5–2: LM on Huber or
    Cauchy ρ-residuals (s = 3σ, from the linear fit's start) recovers slope and intercept
    within the tolerance, while plain least squares is off by more than 0.1. Huber's bias is
    ~n_out·s/n_in ≈ 0.008 (bounded pull), Cauchy's far smaller (the pull decays like s²/r)."""
    x, y = _line_with_outliers()
    x, y = jnp.asarray(x), jnp.asarray(y)

    def residuals(p, loss):
        return robust_residuals(p[0] * x + p[1] - y, loss, 0.03)

    solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10)
    linear = optx.least_squares(residuals, solver, jnp.zeros(2), args="linear", max_steps=100).value
    assert np.abs(np.asarray(linear) - [2.0, 0.5]).max() > 0.1
    robust = optx.least_squares(residuals, solver, linear, args=loss, max_steps=200)
    assert robust.result == optx.RESULTS.successful
    assert np.abs(np.asarray(robust.value) - [2.0, 0.5]).max() < tolerance
    # The robust solution is a minimum of Σρ itself: the linear start's cost is higher.
    cost = lambda p: float(np.sum(rho_closed_form(np.asarray(p[0] * x + p[1] - y), loss, 0.03)))  # noqa: E731
    assert cost(robust.value) < cost(linear)


def test_the_names_are_exported():
    """fitting re-exports the loss API (helper code and the CLI use the public names)."""
    assert fitting.LOSSES == ("linear", "huber", "cauchy")
    assert fitting.robust_residuals is robust_residuals
