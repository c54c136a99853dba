"""D's fold: the bias it gives F, which the lab states and does not correct.

The fits are linear in the smooth parameters (G, g1, g2) of `solvers.projection`, and
their errors there are close to Gaussian: g_fit ~ N(g_true, C_g). The constants are
F = G - |g| and |D| = 2 |g| / F (with Dx >= 0), so where |g_true| is not large against
g's sigma, |g_fit| is biased up: E|g_fit| > |g_true|, and F is biased down by as much.
The bias is largest where the true D is 0 (about sigma_g sqrt(pi / 2) for an isotropic
C_g) and falls to 0 as |g_true| grows (as sigma_g^2 / (2 |g_true|)).

Order of calls: `g_covariance(camera, covariance)` gives C_g (2, 2) from a fit's (9, 9)
covariance of the constants; `norm_bias(g_mm, C_g)` is E|g + e| - |g| for e ~ N(0, C_g);
`fold_bias(camera, covariance)` gives both figures a fit states (the bias of F were the
true D 0, and were it the fitted D); `f_bias_at(true_distortion, camera, covariance)`
evaluates the same model at a known truth (a benchmark's test of the stated bias).

It does not correct F (the correction depends on the unknown true D), and it does not
model D's direction (undefined at 0), only the norm that F inherits.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.camera import Camera

from .projection import constants_jacobian, to_internal

#: Gauss-Hermite nodes per axis of `norm_bias`: against the Rice distribution's closed
#: form its relative error is 5e-4 at a mean of 0 (the kink of |x|), 4e-5 at 2 sigma.
QUADRATURE_NODES = 64
_NODES, _WEIGHTS = np.polynomial.hermite_e.hermegauss(QUADRATURE_NODES)
_WEIGHTS = _WEIGHTS / _WEIGHTS.sum()


def g_covariance(camera: Camera, covariance: np.ndarray) -> np.ndarray:
    """(2, 2) the covariance of (g1, g2) (mm^2) that the constants' covariance (9, 9)
    implies, through the inverse of `constants_jacobian`. At D exactly 0 (the analytic
    fit's D grid), where D's direction and so Dy's row are undefined, g is taken as
    isotropic with the variance Dx's gives: (G / 2)^2 var(Dx) on each axis."""
    cov = np.asarray(covariance, dtype=float)  # (9, 9)
    theta = to_internal(camera)  # (9,)
    if float(np.hypot(*camera.distortion)) == 0.0:
        return np.eye(2) * (theta[5] / 2) ** 2 * cov[7, 7]
    J_inv = np.linalg.inv(constants_jacobian(theta))  # (9, 9) d internal / d constants
    C_int = J_inv @ cov @ J_inv.T  # (9, 9)
    return C_int[6:8, 6:8]


def norm_bias(g_mm, C_g: np.ndarray) -> float:
    """E|g + e| - |g| (mm) for e ~ N(0, C_g): the bias of a fitted norm whose truth is g
    (2,). Gauss-Hermite quadrature over C_g's principal axes (`QUADRATURE_NODES`)."""
    g = np.asarray(g_mm, dtype=float)  # (2,)
    lam, V = np.linalg.eigh(np.asarray(C_g, dtype=float))  # (2,), (2, 2)
    s = np.sqrt(np.clip(lam, 0.0, None))  # (2,) sigma along each principal axis
    a, b = np.meshgrid(_NODES * s[0], _NODES * s[1], indexing="ij")  # (n, n) each
    e = V[:, 0, None, None] * a + V[:, 1, None, None] * b  # (2, n, n)
    w = np.outer(_WEIGHTS, _WEIGHTS)  # (n, n)
    return float((w * np.hypot(g[0] + e[0], g[1] + e[1])).sum() - np.hypot(*g))


def fold_bias(camera: Camera, covariance: np.ndarray) -> dict | None:
    """The bias of F (mm) that D's fold gives a fit of `camera` with `covariance` (9, 9):
    "F_mm_at_zero_D" were the true D 0 (the largest the fold gives), "F_mm_at_fitted_D"
    were it the fitted D, and "sigma_g_mm" (2,) g's principal sigmas. None where D has no
    variance (a fit with D fixed)."""
    C_g = g_covariance(camera, covariance)  # (2, 2)
    if not np.all(np.isfinite(C_g)) or np.trace(C_g) <= 0:
        return None
    g_fit = to_internal(camera)[6:8]  # (2,)
    return {"F_mm_at_zero_D": -norm_bias(np.zeros(2), C_g),
            "F_mm_at_fitted_D": -norm_bias(g_fit, C_g),
            "sigma_g_mm": np.sqrt(np.clip(np.linalg.eigvalsh(C_g), 0.0, None)).tolist()}


def f_bias_at(true_distortion, camera: Camera, covariance: np.ndarray) -> float:
    """The same model's bias of F (mm) at a known true D (2,): -norm_bias(g_true, C_g),
    with g_true from the true D at the fitted F (the bias depends on F only through g)."""
    D = np.asarray(true_distortion, dtype=float)  # (2,)
    n, phi = float(np.hypot(*D)), float(np.arctan2(D[1], D[0]))
    g_true = camera.ccd_to_pivot_mm * n / 2 * np.array([np.cos(2 * phi), np.sin(2 * phi)])
    return -norm_bias(g_true, g_covariance(camera, covariance))
