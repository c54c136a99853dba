"""First-order uncertainty of a fit: a covariance of the 64 numbers carried to the nine
constants, and the residual rms it explains.

Order of calls: a solver sets `fit.jacobian_spots` (11, 64) (and the joint fit its
`residual_jacobian` (64, 64)); `set_covariance(fit, cov_um2)` gives the fit its covariance
and sigma from a covariance (64, 64) um^2 of the numbers (None: sigma^2 = r.r / dof from its
own residuals, which holds any systematic error as if it were noise, and says so);
`expected_residual_rms(residual_jacobian, cov_um2)` is the rms (per coordinate) that such
a covariance leaves in the residuals. First order throughout; nothing here refits.
"""
from __future__ import annotations

import numpy as np

from .result import FitResult

N = 64  # the numbers of one calibration: (2, 4, 4, 2) spot coordinates


def diagonal(sigma_um) -> np.ndarray:
    """(64, 64) covariance of independent spot coordinates of sigma_um: a number, or
    (2, 4, 4, 2) / (64,) per coordinate (NaN or inf: a coordinate left out, variance 0)."""
    s = np.broadcast_to(np.asarray(sigma_um, dtype=float), (2, 4, 4, 2)).reshape(N)
    return np.diag(np.where(np.isfinite(s), s, 0.0) ** 2)


def used(fit: FitResult) -> np.ndarray:
    """(64,) True for the coordinates the fit used (its residual is finite)."""
    return np.isfinite(fit.residuals_um).reshape(N)


def residual_cov(fit: FitResult, dof: int) -> np.ndarray:
    """(64, 64) sigma^2 I over the used coordinates, sigma^2 = r.r / dof of the fit's own
    residuals."""
    r = fit.residuals_um.reshape(N)[used(fit)]
    return np.diag(np.where(used(fit), float(r @ r) / max(dof, 1), 0.0))


def set_covariance(fit: FitResult, cov_um2: np.ndarray | None, *, dof: int | None = None,
                   kind: str | None = None) -> FitResult:
    """Give fit its covariance (9, 9), sigma (9,) and spot sigma (the rms per coordinate of
    cov_um2's diagonal: a caller that knows the spot noise apart sets it) from cov_um2
    (64, 64), or, when None, from its residuals with dof degrees of freedom (default: the
    used coordinates less 11). Returns fit (changed in place)."""
    if fit.jacobian_spots is None:
        raise ValueError(f"{fit.method}: the fit has no Jacobian with respect to its inputs")
    if cov_um2 is None:
        dof = int(used(fit).sum()) - 11 if dof is None else dof
        cov_um2 = residual_cov(fit, dof)
        kind = kind or "spot noise from the fit's residuals (systematic errors count as noise)"
    J = fit.jacobian_spots[:9]
    fit.covariance = J @ cov_um2 @ J.T
    fit.sigma = np.sqrt(np.clip(np.diag(fit.covariance), 0.0, None))
    var = np.diag(cov_um2)[used(fit)]
    fit.spot_sigma_um = float(np.sqrt(var.mean())) if var.size else None
    fit.diagnostics["sigma_kind"] = kind or "the given covariance of the 64 numbers"
    return fit


def expected_residual_rms(residual_jacobian: np.ndarray, cov_um2: np.ndarray,
                          mask: np.ndarray) -> float:
    """The rms per used coordinate (mask (64,)) of the residuals r = R s that the numbers'
    covariance cov_um2 (64, 64) gives, R = residual_jacobian (64, 64): sqrt(tr(R C R^T) / n)."""
    R = residual_jacobian[mask]
    return float(np.sqrt(np.trace(R @ cov_um2 @ R.T) / max(int(mask.sum()), 1)))
