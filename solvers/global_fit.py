"""The global minimisation of the note (sec. 4.3.2), per orientation, then averaged.

Order of calls: `fit_global(apparatus, measurements)` -> FitResult whose diagnostics hold
the rows of the note's Table 3 (`rows`: 0, 90, 180, 270, Vertical, Horizontal, Average,
Error). For each orientation, two chi-square functions are minimised in turn until the
constants stop moving: the shape of the source array (pattern minus its centroid at each
range) over the distortion, and all spot positions over the other seven constants, with
the sources at their listed positions (no block offset: the vertical 0/180 and
horizontal 90/270 averages cancel it).

The alternation holds the mean magnification G = F (1 + |D|/2) fixed while D moves (see
`solvers.projection`): the minimum is the same, and F and |D| no longer zig-zag.
Sigma is the statistical error of the average from the per-orientation covariances with a
pooled residual variance; the note's own estimate (half of Vertical - Horizontal) is the
`Error` row. A spot left out (NaN) is left out of its orientation's two chi-squares (each
orientation keeps at least 16 - 2 numbers for 9 constants); its residual is NaN.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from virtual_bench.core.apparatus import Apparatus, Measurements, predict_spots
from virtual_bench.core.camera import Camera
from virtual_bench.core.sensors import sensor_for_code

from .analytic import start_camera
from .projection import constants_jacobian, from_internal, project, to_internal
from .result import FitResult

SEVEN = [0, 1, 2, 3, 4, 5, 8]  # internal Px Py Pz ax ay G psi
SHAPE = [6, 7]  # internal g1 g2


def _shape_step(x, s_m, obs, front, centre):
    """Minimise the array-shape chi-square over (g1, g2), the rest fixed: linear LSQ.
    A spot left out (NaN in obs) is left out of its range's centroid too."""
    pred, J, _ = project(x, s_m, front=front, centre_um=centre)
    use = np.isfinite(obs).all(axis=1).reshape(2, 4)  # (2, 4)
    r = np.where(use[..., None], (obs - pred).reshape(2, 4, 2), 0.0)
    Jg = np.where(use[..., None, None], J[:, :, SHAPE].reshape(2, 4, 2, 2), 0.0)
    n = use.sum(axis=1)[:, None, None]  # (2, 1, 1)
    r = r - r.sum(axis=1, keepdims=True) / n  # the shape: each range about its centroid
    Jg = Jg - Jg.sum(axis=1, keepdims=True) / n[..., None]
    r, Jg = r[use], Jg[use]
    dg = np.linalg.lstsq(Jg.reshape(-1, 2), r.reshape(-1), rcond=None)[0]
    x = x.copy()
    x[SHAPE] += dg  # exact: the model is linear in g
    return x


def _seven_step(x, s_m, obs, front, centre):
    """Minimise the chi-square of all (used) spots over the seven other constants."""
    use = np.isfinite(obs).all(axis=1)  # (8,)

    def fun(p):
        y = x.copy()
        y[SEVEN] = p
        return (project(y, s_m, front=front, centre_um=centre, want_jacobian=False)[0]
                - obs)[use].ravel()

    def jac(p):
        y = x.copy()
        y[SEVEN] = p
        return project(y, s_m, front=front, centre_um=centre)[1][use][:, :, SEVEN].reshape(-1, 7)

    sol = least_squares(fun, x[SEVEN], jac=jac, method="lm", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    y = x.copy()
    y[SEVEN] = sol.x
    return y


def fit_orientation(apparatus: Apparatus, spots_um: np.ndarray, k: int, x0: np.ndarray, *,
                    sensor_code: int, max_iterations: int = 100, tol: float = 1e-13):
    """Both chi-squares alternated for orientation k until the step is below tol (relative).

    Returns (internal x (9,), covariance of the constants (9, 9) per unit residual
    variance, residuals (2, 4, 2) um, iterations)."""
    front = sensor_code > 0
    centre = np.asarray(sensor_for_code(sensor_code).centre_um)
    s_m = apparatus.sources_mount()[:, k].reshape(-1, 3)  # (8, 3)
    obs = spots_um[:, k].reshape(-1, 2)
    x = x0.copy()
    it = 0
    for it in range(1, max_iterations + 1):
        x_new = _seven_step(_shape_step(x, s_m, obs, front, centre), s_m, obs, front, centre)
        step = np.max(np.abs(x_new - x) / np.maximum(np.abs(x), 1e-3))
        x = x_new
        if step < tol:
            break
    pred, J, _ = project(x, s_m, front=front, centre_um=centre)
    J = J[np.isfinite(obs).all(axis=1)].reshape(-1, 9)
    Jc = constants_jacobian(x)
    cov_unit = Jc @ np.linalg.pinv(J.T @ J) @ Jc.T
    return x, cov_unit, (obs - pred).reshape(2, 4, 2), it


def fit_global(apparatus: Apparatus, measurements: Measurements, *, sensor_code: int = 1,
               initial: Camera | None = None, device_id: str = "BCAM") -> FitResult:
    """The note's global fit: four orientation fits, vertical/horizontal averages.

    Starts from the analytic solver unless `initial` is given (the minimum does not
    depend on the start). The returned camera is the `Average` row; residuals are those
    of each orientation's own fit.
    """
    spots = measurements.spots_um
    if initial is None:
        initial = start_camera(apparatus, measurements, sensor_code=sensor_code)
    x0 = to_internal(initial)
    rows, covs, res, iters = [], [], np.empty((2, 4, 4, 2)), []
    for k in range(4):
        x, cov_unit, r, it = fit_orientation(apparatus, spots, k, x0, sensor_code=sensor_code)
        rows.append(from_internal(x, sensor_code=sensor_code).constants())
        covs.append(cov_unit)
        res[:, k] = r
        iters.append(it)
    rows = np.array(rows)  # (4, 9)
    vertical, horizontal = (rows[0] + rows[2]) / 2, (rows[1] + rows[3]) / 2
    average = (vertical + horizontal) / 2
    error = np.abs(vertical - horizontal) / 2
    dof = int(np.isfinite(res).sum()) - 4 * 9  # 16 numbers less those left out, 9 each
    s2 = float(np.nansum(res**2)) / dof
    sigma = np.sqrt(np.diag(sum(covs)) * s2) / 4
    camera = Camera(pivot_mm=average[0:3], axis_mrad=average[3:5], ccd_to_pivot_mm=average[5],
                    ccd_rotation_mrad=average[6], distortion=average[7:9],
                    sensor_code=sensor_code, id=device_id)
    table = {"0": rows[0], "90": rows[1], "180": rows[2], "270": rows[3],
             "Vertical": vertical, "Horizontal": horizontal, "Average": average,
             "Error": error}
    # the pivot rows absorb the block offset; the model with the average camera and the
    # offset it implies is what the residuals of the whole set are measured against
    offset = _implied_offset(rows, apparatus)
    whole = spots - predict_spots(camera, apparatus, offset_xy_mm=offset)
    diag = {"rows": {k: v.tolist() for k, v in table.items()}, "iterations": iters,
            "orientation_residuals_um": res.tolist(),
            "sigma_kind": "per-orientation covariance, pooled residual variance"}
    return FitResult("global", camera, sigma, whole, spot_sigma_um=float(np.sqrt(s2)),
                     block_offset_mm=offset, diagnostics=diag)


def _implied_offset(rows: np.ndarray, apparatus: Apparatus) -> np.ndarray:
    """The block offset (2,) global mm implied by the spread of the per-orientation
    pivots: orientation k's pivot is displaced by -R_k^T delta (transverse part)."""
    A, b = [], []
    mean_p = rows[:, 0:2].mean(axis=0)
    for k in range(4):
        Rt = apparatus.T_global_mount(k).R.T[:2, :2]
        A.append(-Rt)
        b.append(rows[k, 0:2] - mean_p)
    return np.linalg.lstsq(np.vstack(A), np.concatenate(b), rcond=None)[0]
