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
Each orientation's fit is solved at the alternation's fixed point by Newton steps on its
conditions (`fit_orientation`), which also give its derivative with respect to the spots:
the average's Jacobian (`jacobian_spots`, and each row's, `rows_jacobian`) carries the
spot noise, from the pooled residual variance of the four fits unless the caller gives a
covariance (`solvers.linear`). The note's own estimate (half of Vertical - Horizontal) is
the `Error` row. The rows are averaged as the note averages them, but in the fit's internal
parameters (G, g1, g2 = F h (cos 2 phi, sin 2 phi) for F and D, the rest linear): D and -D
are one distortion, and the convention Dx >= 0 flips Dy's sign where Dx crosses 0, so the
printed D's of a camera whose D lies near the y axis, or is near 0, average across the
flip (with D = (0, 1e-3) and 0.1 um spot noise the printed average's Dy was off by
6.8e-4 rms; g is continuous there). Where |D| is well measured the two averages agree to
second order in the rows' spread.

A spot left out (NaN) is left out of its orientation's two chi-squares and of its range's
centroid there (each orientation keeps at least 14 numbers for its 9 constants); its
residual is NaN and its column of the Jacobian zero.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus, Measurements, predict_spots
from virtual_bench.core.camera import Camera
from virtual_bench.core.sensors import sensor_for_code

from .analytic import start_camera
from . import linear
from .checks import check_data, check_result
from .projection import constants_jacobian, from_internal, project, to_internal
from .result import FitResult

SEVEN = [0, 1, 2, 3, 4, 5, 8]  # internal Px Py Pz ax ay G psi
SHAPE = [6, 7]  # internal g1 g2


def _shape_step(x, s_m, obs, front, centre):
    """Minimise the array-shape chi-square over (g1, g2), the rest fixed: linear LSQ."""
    pred, J, _ = project(x, s_m, front=front, centre_um=centre)
    r = (obs - pred).reshape(2, 4, 2)
    Jg = J[:, :, SHAPE].reshape(2, 4, 2, 2)
    r = r - r.mean(axis=1, keepdims=True)  # the shape: each range about its centroid
    Jg = Jg - Jg.mean(axis=1, keepdims=True)
    dg = np.linalg.lstsq(Jg.reshape(-1, 2), r.reshape(-1), rcond=None)[0]
    x = x.copy()
    x[SHAPE] += dg  # exact: the model is linear in g
    return x


def _seven_step(x, s_m, obs, front, centre):
    """Minimise the chi-square of all spots over the seven other constants."""
    def fun(p):
        y = x.copy()
        y[SEVEN] = p
        return (project(y, s_m, front=front, centre_um=centre, want_jacobian=False)[0]
                - obs).ravel()

    def jac(p):
        y = x.copy()
        y[SEVEN] = p
        return project(y, s_m, front=front, centre_um=centre)[1][:, :, SEVEN].reshape(-1, 7)

    sol = least_squares(fun, x[SEVEN], jac=jac, method="lm", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    y = x.copy()
    y[SEVEN] = sol.x
    return y


def _centering(use: np.ndarray | None = None) -> np.ndarray:
    """(n, n) C: the coordinates of one orientation's used spots (range, source, xy; n of
    16) less their mean over the used sources of each range (the array's shape). use: (8,)
    the spots used (default all)."""
    use = np.ones(8, bool) if use is None else np.asarray(use, bool)
    C = np.eye(16)
    for r in range(2):
        for xy in range(2):
            idx = [(r * 4 + s) * 2 + xy for s in range(4) if use[r * 4 + s]]
            C[np.ix_(idx, idx)] -= 1.0 / len(idx)
    keep = np.repeat(use, 2)
    return C[np.ix_(keep, keep)]


CENTER = _centering()


def _fixed_point_operator(J: np.ndarray, C: np.ndarray = CENTER) -> np.ndarray:
    """(9, n) A: the conditions of the alternation's fixed point are A r = 0, the seven
    constants' rows J7^T r (all used spots) and the shape rows (C Jg)^T r (the array's
    shape); J: (n, 9) of the used coordinates, C their centering."""
    A = np.empty((9, J.shape[0]))
    A[SEVEN] = J[:, SEVEN].T
    A[SHAPE] = (C @ J[:, SHAPE]).T
    return A


def fit_orientation(apparatus: Apparatus, spots_um: np.ndarray, k: int, x0: np.ndarray, *,
                    sensor_code: int, max_iterations: int = 50, tol: float = 1e-11):
    """The two chi-squares of orientation k at their common fixed point.

    The note alternates them (`_shape_step`, `_seven_step`) until the constants stop
    moving; this solves the fixed point's nine conditions A r = 0 directly by Newton steps
    (the same point, reached in a few steps instead of tens of alternations). Returns
    (internal x (9,), d x / d spots (9, 16) at the fixed point (zero columns for a spot
    left out), residuals (2, 4, 2) um (NaN for it), iterations)."""
    front = sensor_code > 0
    centre = np.asarray(sensor_for_code(sensor_code).centre_um)
    s_m = apparatus.sources_mount()[:, k].reshape(-1, 3)  # (8, 3)
    obs = spots_um[:, k].reshape(-1, 2)
    use = np.isfinite(obs).all(axis=1)  # (8,)
    use16, C = np.repeat(use, 2), _centering(use)
    x = x0.copy()
    it = 0
    for it in range(1, max_iterations + 1):
        pred, J, _ = project(x, s_m, front=front, centre_um=centre)
        J = J.reshape(-1, 9)[use16]
        A = _fixed_point_operator(J, C)
        step = np.linalg.solve(A @ J, A @ (pred - obs).ravel()[use16])
        x = x - step
        if np.max(np.abs(step) / np.maximum(np.abs(x), 1e-3)) < tol:
            break
    pred, J, _ = project(x, s_m, front=front, centre_um=centre)
    J = J.reshape(-1, 9)[use16]
    A = _fixed_point_operator(J, C)
    dx_ds = np.zeros((9, 16))
    dx_ds[:, use16] = np.linalg.solve(A @ J, A)  # r = pred - s: A J dx = A ds
    return x, dx_ds, (obs - pred).reshape(2, 4, 2), it


def _columns(k: int) -> np.ndarray:
    """The indices (16,) of orientation k's coordinates among the 64 numbers."""
    return np.array([((r * 4 + k) * 4 + s) * 2 + xy for r in range(2) for s in range(4)
                     for xy in range(2)])


def fit_global(apparatus: Apparatus, measurements: Measurements, *, sensor_code: int = 1,
               initial: Camera | None = None, device_id: str = "BCAM") -> FitResult:
    """The note's global fit: four orientation fits, vertical/horizontal averages.

    Starts from the analytic solver unless `initial` is given (the fixed point does not
    depend on the start). The returned camera is the `Average` row; its residuals are
    those of the whole set against it and the block offset its rows imply. A spot left out
    (NaN) is left out of its orientation's fit (module docstring)."""
    check_data(apparatus, measurements, method="global")
    spots = measurements.spots_um
    if initial is None:
        initial = start_camera(apparatus, measurements, sensor_code=sensor_code)
    x0 = to_internal(initial)
    theta, res, iters = np.empty((4, 9)), np.empty((2, 4, 4, 2)), []
    jac_theta = np.zeros((4, 9, 64))  # d row k's internal parameters / d the 64 numbers
    for k in range(4):
        theta[k], dx_ds, res[:, k], it = fit_orientation(apparatus, spots, k, x0,
                                                         sensor_code=sensor_code)
        jac_theta[k][:, _columns(k)] = dx_ds
        iters.append(it)

    def constants(t):  # (9,) the constants of internal parameters t (9,)
        return from_internal(t, sensor_code=sensor_code).constants()

    rows = np.array([constants(t) for t in theta])  # (4, 9)
    jac_rows = np.stack([constants_jacobian(t) @ j for t, j in zip(theta, jac_theta)])
    mean = theta.mean(axis=0)
    vertical = constants((theta[0] + theta[2]) / 2)
    horizontal = constants((theta[1] + theta[3]) / 2)
    average = constants(mean)
    error = np.abs(nine.difference(vertical, horizontal)) / 2
    camera = Camera.from_constants(average, sensor_code=sensor_code, id=device_id)
    table = {"0": rows[0], "90": rows[1], "180": rows[2], "270": rows[3],
             "Vertical": vertical, "Horizontal": horizontal, "Average": average,
             "Error": error}
    # the pivot rows absorb the block offset; the model with the average camera and the
    # offset it implies is what the residuals of the whole set are measured against
    L = _offset_operator(apparatus)  # (2, 8): offset from the four rows' pivot x, y
    offset = L @ (rows[:, 0:2] - rows[:, 0:2].mean(axis=0)).reshape(-1)
    d_pivots = jac_rows[:, 0:2] - jac_rows[:, 0:2].mean(axis=0)  # (4, 2, 64)
    jac_spots = np.concatenate([constants_jacobian(mean) @ jac_theta.mean(axis=0),
                                L @ d_pivots.reshape(8, 64)])
    whole = spots - predict_spots(camera, apparatus, offset_xy_mm=offset)
    dof = int(np.isfinite(res).sum()) - 4 * 9  # pooled over the four orientation fits
    s2 = float(np.nansum(res**2)) / dof
    diag = {"rows": {k: v.tolist() for k, v in table.items()}, "iterations": iters,
            "orientation_residuals_um": res.tolist()}
    fit = FitResult("global", camera, np.zeros(9), whole, block_offset_mm=offset,
                    diagnostics=diag, jacobian_spots=jac_spots, rows_jacobian=jac_rows)
    linear.set_covariance(fit, np.eye(64) * s2, kind="spot noise from the pooled residual "
                          "variance of the four orientation fits (systematic errors count "
                          "as noise)")
    return check_result(fit, apparatus)


def _offset_operator(apparatus: Apparatus) -> np.ndarray:
    """(2, 8) L: the block offset (global mm) implied by the spread of the four
    orientations' pivots about their mean, (4, 2) flattened: orientation k's pivot is
    displaced by -R_k^T delta (transverse part), solved by least squares."""
    A = np.vstack([-apparatus.T_global_mount(k).R.T[:2, :2] for k in range(4)])  # (8, 2)
    return np.linalg.pinv(A)
