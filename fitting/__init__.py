"""Fitting atmosphere parameters to images: least squares through the JAX renderer.

``fitting.fit(target, camera, sun_direction, initial, free=...)`` runs optimistix's
Levenberg–Marquardt on the schema's bounded reparameterisation and returns a
:class:`FitResult` with the fitted atmosphere, convergence as data, 1σ uncertainties and the
correlation matrix of the free parameters; ``fitting.fit_many([FitImage(...), ...], initial)``
fits one atmosphere to several images, each with its own exposure and white balance.
"""

from ._loss import LOSSES, check_loss, default_loss_scale, rho, robust_residuals
from ._masks import MASK_REASONS, MaskReport, auto_mask
from ._parameters import AT_BOUND, DEFAULT_FREE, EXPOSURE, NUISANCE_BOUNDS, NUISANCES, WHITE_BALANCE, FreeParameters
from ._problem import FitImage, FitProblem
from ._result import RESULTS, FitResult, FitStep
from ._solve import RESTART_CONDITION_FACTOR, fit, fit_many, prefer_restart

__all__ = [
    "AT_BOUND",
    "DEFAULT_FREE",
    "EXPOSURE",
    "FitImage",
    "FitProblem",
    "FitResult",
    "FitStep",
    "FreeParameters",
    "NUISANCES",
    "NUISANCE_BOUNDS",
    "RESTART_CONDITION_FACTOR",
    "RESULTS",
    "WHITE_BALANCE",
    "fit",
    "fit_many",
    "prefer_restart",
]
__all__ += ["LOSSES", "check_loss", "default_loss_scale", "rho", "robust_residuals"]
__all__ += ["MASK_REASONS", "MaskReport", "auto_mask"]

from ._batched import fit_batch  # noqa: E402 (many same-size images in one compiled program)

__all__ += ["fit_batch"]
