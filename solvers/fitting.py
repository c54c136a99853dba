"""What the iterative fits share: the minimiser, outlier rejection, observability, names.

Order of calls: a fit calls `minimise(fun, jac, p0)` (Gauss-Newton from a close start,
MINPACK's Levenberg-Marquardt when it does not settle), then `reject_worst(r, use,
rejected, ...)` after each solution (drops the worst spot while it stands out, returns
whether it did), `normal_inverse(J^T J)` for its covariance and `observability_report(J,
names)` at the end. It models nothing.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares


def minimise(fun, jac, p0: np.ndarray) -> np.ndarray:
    """The least-squares minimum of fun (residuals) with Jacobian jac, from p0. ValueError
    when neither Gauss-Newton nor Levenberg-Marquardt gives finite parameters."""
    p, settled = gauss_newton(fun, jac, p0.copy())
    if not settled:  # Gauss-Newton did not settle: Levenberg-Marquardt (MINPACK) from
        try:  # the lowest point it reached
            p = least_squares(fun, p, jac=jac, method="lm", xtol=1e-15, ftol=1e-15,
                              gtol=1e-15, max_nfev=200).x
        except (ValueError, np.linalg.LinAlgError) as e:  # non-finite model: no camera
            raise ValueError(f"the fit did not converge: {e}") from None
        if not np.all(np.isfinite(p)):
            raise ValueError("the fit did not converge: non-finite parameters")
    return p


ROUNDING = 1e-9  # a cost that changes by less than this share of itself has not changed
HALVINGS = 3  # a step that raises the cost is halved up to this many times


def gauss_newton(fun, jac, p, *, iterations: int = 12, tol: float = 1e-12
                 ) -> tuple[np.ndarray, bool]:
    """Gauss-Newton steps from p while each lowers the cost (a step that does not is
    halved, at most HALVINGS times: near the minimum of a problem whose residuals are
    not small the full step can overshoot), until a step is below tol of the parameters
    (the analytic start is close: three or four steps), or until a step changes the cost
    by no more than its rounding (ROUNDING): p (the lower of the two) is then the minimum
    to the cost's precision, as the step was the linearised problem's own minimum.
    Returns (the lowest point reached, whether it settled there); it has not when a step
    raises the cost by more, or it does not settle in `iterations`."""
    r = fun(p)
    cost = float(r @ r)
    for _ in range(iterations):
        J = jac(p)
        if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
            return p, False
        # QR with column pivoting: the same least-squares step as an SVD (to ~1e-10),
        # at half its cost on these small matrices
        step = scipy.linalg.lstsq(J, r, lapack_driver="gelsy", check_finite=False)[0]
        for _ in range(1 + HALVINGS):  # the step, halved while it raises the cost
            trial = p - step
            r_new = fun(trial)
            c = float(r_new @ r_new)
            if c <= cost * (1 + ROUNDING) + 1e-300:
                break
            step = step / 2
        else:
            return p, False
        settled = c >= cost * (1 - ROUNDING)  # the cost changed by its rounding only
        if c <= cost:
            p, r, cost = trial, r_new, c
        if settled or np.all(np.abs(step) <= tol * (np.abs(p) + 1e-3)):
            return p, True
    return p, False


def reject_worst(r: np.ndarray, use: np.ndarray, rejected: list[int], *,
                 reject_sigma: float | None, max_reject: int) -> bool:
    """Drop the spot (2 residuals of r, over the used spots) whose residual length exceeds
    reject_sigma times the robust scale of them all (Rayleigh median), at most max_reject
    spots: use (32,) and rejected (spot indices) change in place. True when one was."""
    lengths = np.hypot(*r.reshape(-1, 2).T)
    scale = 1.4826 * np.median(lengths) / np.sqrt(np.log(4))  # Rayleigh median -> sigma
    worst = int(np.argmax(lengths))
    if (reject_sigma is None or len(rejected) >= max_reject or scale == 0
            or lengths[worst] <= reject_sigma * max(scale, 1e-12)):
        return False
    idx = int(np.flatnonzero(use)[worst])
    use[idx] = False
    rejected.append(idx)
    return True


def spot_name(i: int) -> str:
    r, k, s = np.unravel_index(i, (2, 4, 4))
    return f"{('near', 'far')[r]} {(0, 90, 180, 270)[k]} deg source index {s}"


def normal_inverse(JtJ: np.ndarray) -> np.ndarray:
    """(p, p) the inverse of a normal matrix J^T J (a fit's posterior covariance, whitened):
    by Cholesky, a fifth of the pseudo-inverse's cost, where it is positive definite (a
    fit with its data and priors); the pseudo-inverse where it is not (a parameter that
    nothing determines gets no variance from it)."""
    try:
        factor = scipy.linalg.cho_factor(JtJ, check_finite=False)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(JtJ)
    inv = scipy.linalg.cho_solve(factor, np.eye(len(JtJ)), check_finite=False)
    return (inv + inv.T) / 2


def observability_report(J: np.ndarray, names: list[str], *, n_weakest: int = 3) -> dict:
    """The weakest parameter combinations: eigenvectors of the column-normalised J^T J with
    the smallest eigenvalues, each as its three largest components. J: (n, p)."""
    norms = np.linalg.norm(J, axis=0)
    norms[norms == 0] = 1.0
    Jn = J / norms
    w, V = np.linalg.eigh(Jn.T @ Jn)
    weakest = []
    for i in range(min(n_weakest, len(w))):
        v = V[:, i]
        top = np.argsort(-np.abs(v))[:3]
        weakest.append({"eigenvalue": float(w[i]),
                        "combination": " ".join(f"{v[j]:+.2f}*{names[j]}" for j in top)})
    return {"condition_number": float(np.sqrt(w[-1] / max(w[0], 1e-300))),
            "weakest": weakest}

