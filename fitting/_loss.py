r"""Robust losses for least squares: Huber and Cauchy as square-rooted residuals.

A fit minimises ``Σ ρ(r_i)`` over raw residuals ``r_i`` (model − target, weighted). Instead of
iteratively reweighted least squares (IRLS: an outer loop of weighted solves), each residual is
mapped to its ρ-residual

.. math:: \tilde r = \operatorname{sign}(r)\,\sqrt{2\rho(r)},
   \qquad \tfrac12 \sum_i \tilde r_i^2 = \sum_i \rho(r_i)\ \text{exactly},

so optimistix's Levenberg–Marquardt minimises the robust cost directly, in one solve whose
loss history, convergence test and compiled program are the linear fit's own. Its Jacobian is
``diag(ρ'(r)/r̃) J``, so its Gauss–Newton matrix is ``Jᵀ diag(ρ'²/2ρ) J``: positive
semi-definite always (where the true ρ'' is 0 for Huber beyond s, or negative for Cauchy
beyond s, it keeps a positive weight), so every LM step is a descent direction of Σρ.

Why not IRLS: on y = A·exp(−x/H) with σ = 0.01, 20% one-sided outliers of 0.3–1.5, s = 0.03,
400 points, five seeds, float64, both started from (1, 1) and run to rtol = atol = 1e-10, the
two reach the same minimum (errors agree to 3 digits) but the square-rooted residuals take
12–25 LM steps (Huber) and 18–27 (Cauchy), IRLS (weights ψ(r)/r, each weighted problem solved
by LM, until the iterate moves < 1e-9) 58–79 and 100–583 steps in 8–12 reweightings. Every LM
step costs one Jacobian of the renderer, so the single solve is the cheaper one.

======  ==========================================  ==========================
loss    ρ(r) for a scale s > 0                      influence ρ'(r)
======  ==========================================  ==========================
linear  ½ r²                                        r
huber   ½ r² for |r| ≤ s, s|r| − ½ s² beyond        r, then s·sign(r)
cauchy  ½ s² log(1 + r²/s²)                         r / (1 + r²/s²)
======  ==========================================  ==========================

Huber keeps the least-squares estimate for inliers and bounds an outlier's pull at ``s``;
Cauchy lets an outlier's pull fall to zero as ``|r| → ∞`` (clouds, buildings, lens flare that
the model cannot explain stop moving the fit), at the price of a non-convex cost. Both equal
½r² near 0, so ``r̃ = r + O(r³)`` and ``dr̃/dr = 1`` at ``r = 0``; ``s`` is in the residual's
units (radiance × √weight).

References
----------
Huber, P. J. (1964). Robust estimation of a location parameter. Ann. Math. Statist. 35, 73–101.
Triggs, B., McLauchlan, P., Hartley, R., Fitzgibbon, A. (2000). Bundle adjustment — a modern
synthesis, §4.3 (robust cost functions by residual square-rooting).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from atmos import InputError

__all__ = ["LOSSES", "MAD_TO_SIGMA", "check_loss", "default_loss_scale", "rho", "robust_residuals"]

#: The robust losses a fit accepts (``fit(loss=...)``); ``"linear"`` is plain least squares.
LOSSES = ("linear", "huber", "cauchy")

#: 1 / Φ⁻¹(3/4): the median absolute deviation times this is σ for Gaussian noise.
MAD_TO_SIGMA = 1.4826

# Below this t = r²/s², log1p(t)/t is evaluated by its series 1 − t/2 + t²/3 (truncation
# error t³/4 < 3e-13, under float32 and float64 rounding alike); above, directly (the
# relative rounding error of log1p(t)/t there is a few ulp, not the 1/t of a cancellation).
_CAUCHY_SERIES_BELOW = 1e-4


def check_loss(loss, scale=None) -> tuple[str, float | None]:
    """Validate a loss name and its scale.

    Parameters
    ----------
    loss
        One of :data:`LOSSES`.
    scale
        The residual size [radiance × √weight] where the loss turns from quadratic to robust,
        > 0 and finite; ``None`` lets the caller choose it (:func:`default_loss_scale`).
        Ignored by ``"linear"``, but still checked when given.

    Returns
    -------
    loss, scale
        The name and the scale as a float (or ``None``).

    Raises
    ------
    InputError
        ``loss`` for an unknown name, ``loss_scale`` for a scale that is not a positive number.

    Examples
    --------
    >>> from fitting import check_loss
    >>> check_loss("huber", 2)
    ('huber', 2.0)
    >>> check_loss("huber", 0.0)
    Traceback (most recent call last):
    ...
    atmos._errors.InputError: loss_scale: must be > 0 and finite (a residual size), got 0
    """
    if not isinstance(loss, str) or loss not in LOSSES:
        raise InputError("loss", f"must be one of {', '.join(LOSSES)}, got {loss!r}")
    if scale is None:
        return loss, None
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.integer, np.floating)):
        raise InputError("loss_scale", f"must be a number > 0 (a residual size), got {scale!r}")
    if not (math.isfinite(float(scale)) and float(scale) > 0):
        raise InputError("loss_scale", f"must be > 0 and finite (a residual size), got {float(scale):g}")
    return loss, float(scale)


def default_loss_scale(residuals) -> float:
    """A loss scale from residuals: ``1.4826 · MAD``, a σ estimate that outliers do not inflate.

    Parameters
    ----------
    residuals
        Raw residuals (any shape; typically those of the initial guess, over the kept pixels).

    Returns
    -------
    float
        ``1.4826 · median(|r − median(r)|)`` (> 0). When more than half the residuals are
        equal (MAD = 0) it falls back to the RMS residual, and to 1 when every residual is
        0 (then any scale gives the same fit).

    Notes
    -----
    From the *initial* residuals this measures the starting model error, not the noise: far
    from the optimum the scale is large and the loss starts almost linear, becoming robust
    only relative to that error. Pass an explicit ``loss_scale`` (e.g. the expected noise or
    cloud contrast) when that matters.

    Examples
    --------
    One outlier among small residuals leaves the scale at their spread (their RMS is ~41):

    >>> from fitting import default_loss_scale
    >>> round(default_loss_scale([0.1, -0.1, 0.2, -0.2, 0.0, 100.0]), 4)
    0.2224
    >>> default_loss_scale([0.0, 0.0, 0.0])  # every residual 0: any scale will do
    1.0
    """
    r = np.asarray(residuals, dtype=np.float64).reshape(-1)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return 1.0
    mad = float(np.median(np.abs(r - np.median(r))))
    for candidate in (MAD_TO_SIGMA * mad, float(np.sqrt(np.mean(r * r)))):
        if candidate > 0 and math.isfinite(candidate):
            return candidate
    return 1.0


def _log1p_ratio(t):
    """log(1 + t) / t for t ≥ 0, smooth through t = 0 (double where: no 0/0 in value or derivative)."""
    small = t < _CAUCHY_SERIES_BELOW
    t_big = jnp.where(small, 1.0, t)
    return jnp.where(small, 1.0 - t / 2.0 + t * t / 3.0, jnp.log1p(t_big) / t_big)


def rho(r, loss: str, scale):
    """The loss per residual, ρ(r) (see the module's table); ``Σ ρ`` is the robust cost.

    Parameters
    ----------
    r
        Raw residuals, any shape.
    loss
        One of :data:`LOSSES` (static under ``jit``).
    scale
        s > 0, same units as ``r`` (unused by ``"linear"``).

    Returns
    -------
    Array
        ρ(r) ≥ 0, the shape of ``r``, in units of ``r``²: ``r²/2`` for ``|r| ≤ s`` under every
        loss, growing like ``s·|r|`` (Huber) or ``s² log|r/s|`` (Cauchy) beyond.

    Examples
    --------
    >>> import numpy as np
    >>> from fitting import rho
    >>> r = np.array([0.5, 3.0])
    >>> [float(x) for x in rho(r, "linear", None)]
    [0.125, 4.5]
    >>> [float(x) for x in rho(r, "huber", 1.0)]  # quadratic below s = 1, linear above
    [0.125, 2.5]
    """
    r = jnp.asarray(r)
    if loss == "linear":
        return 0.5 * r * r
    s = jnp.asarray(scale, dtype=r.dtype)
    if loss == "huber":
        a = jnp.abs(r)
        return jnp.where(a <= s, 0.5 * r * r, s * a - 0.5 * s * s)
    if loss == "cauchy":
        return 0.5 * s * s * jnp.log1p((r / s) ** 2)
    raise InputError("loss", f"must be one of {', '.join(LOSSES)}, got {loss!r}")


def robust_residuals(r, loss: str, scale):
    """ρ-residuals ``r̃ = sign(r)·√(2ρ(r))``, so that ``½ Σ r̃² = Σ ρ(r)``.

    Parameters
    ----------
    r
        Raw residuals [radiance × √weight], any shape; float32 or float64 (kept).
    loss
        One of :data:`LOSSES` (static under ``jit``).
    scale
        s > 0 in the units of ``r`` (may be traced; unused by ``"linear"``).

    Returns
    -------
    Array
        Same shape and dtype as ``r``. ``"linear"`` returns ``r`` itself. The map is odd,
        monotone, equal to r for ``|r| ≤ s`` (Huber) or to ``r + O(r³/s²)`` (Cauchy), and
        its derivative ``ρ'(r)/r̃`` is finite everywhere (1 at r = 0): Huber's is
        ``s/√(2s|r| − s²) ∈ (0, 1]`` beyond s, Cauchy's ``1/((1 + t)√(log(1+t)/t))`` with
        ``t = r²/s²``, falling like ``1/(|r|/s · √log(r²/s²))``.

    Examples
    --------
    >>> import jax.numpy as jnp
    >>> r = jnp.array([0.0, 0.5, 3.0])
    >>> robust_residuals(r, "huber", 1.0)  # 3 → √(2·3 − 1) = √5
    Array([ 0.      ,  0.5     ,  2.236068], dtype=float32)
    >>> bool(jnp.allclose(0.5 * jnp.sum(robust_residuals(r, "cauchy", 1.0) ** 2), jnp.sum(rho(r, "cauchy", 1.0))))
    True
    """
    r = jnp.asarray(r)
    if loss == "linear":
        return r
    s = jnp.asarray(scale, dtype=r.dtype)
    if loss == "huber":
        a = jnp.abs(r)
        inside = a <= s
        # Double where: the outer branch's √ sees |r| ≥ s only, so 2s|r| − s² ≥ s² > 0 and
        # neither value nor derivative is NaN where the inner branch is taken.
        a_out = jnp.where(inside, s, a)
        return jnp.where(inside, r, jnp.sign(r) * jnp.sqrt(2.0 * s * a_out - s * s))
    if loss == "cauchy":
        # r̃ = r·√(log(1+t)/t) with t = r²/s²: r carries the sign, and the √ argument is in
        # (0, 1], smooth through r = 0, so the derivative there is exactly 1.
        return r * jnp.sqrt(_log1p_ratio((r / s) ** 2))
    raise InputError("loss", f"must be one of {', '.join(LOSSES)}, got {loss!r}")
