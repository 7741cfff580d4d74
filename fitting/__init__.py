"""Fitting atmosphere parameters to images: least squares through the JAX renderer.

``fitting.fit(target, camera, sun_direction, initial, free=...)`` runs optimistix's
Levenberg–Marquardt on the schema's unconstrained reparameterisation and returns a
:class:`FitResult` with the fitted atmosphere, convergence as data, 1σ uncertainties and the
correlation matrix of the free parameters.
"""

from ._fit import FitProblem, FitResult, FitStep, fit
from ._loss import LOSSES, check_loss, default_loss_scale, rho, robust_residuals
from ._masks import MASK_REASONS, MaskReport, auto_mask
from ._parameters import DEFAULT_FREE, EXPOSURE, FreeParameters

__all__ = ["DEFAULT_FREE", "EXPOSURE", "FitProblem", "FitResult", "FitStep", "FreeParameters", "fit"]
__all__ += ["LOSSES", "check_loss", "default_loss_scale", "rho", "robust_residuals"]
__all__ += ["MASK_REASONS", "MaskReport", "auto_mask"]
