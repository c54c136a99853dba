"""The joint fit (beyond the note): all 64 numbers at once, with the block as a nuisance.

Order of calls: `fit_joint(apparatus, measurements)` -> FitResult. Inside: a start from
the analytic solver, Levenberg-Marquardt (scipy, MINPACK) on the smooth parameters of
`solvers.projection` plus the block's transverse offset (and optionally its rotation) with
the analytic Jacobian, outlier rejection of whole spots, covariance
sigma^2 (J^T J)^-1 with sigma from the residuals, and an observability report.

The block's rotation is degenerate with psi (a roll of the camera and a turn of the block
about the view axis look alike); fit it only with a prior (`rotation_prior_mrad`), which
enters as one extra residual.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.camera import Camera
from virtual_bench.core.sensors import sensor_for_code

from . import linear
from .checks import check_data, check_result
from .analytic import start_camera
from .fitting import minimise, observability_report, reject_worst, spot_name
from .joint_apparatus import fit_joint_apparatus
from .projection import INTERNAL, constants_jacobian, from_internal, project, to_internal
from .result import FitResult

NUISANCE = ("block_dx_mm", "block_dy_mm", "block_rot_mrad")


class _Problem:
    """The fixed geometry of one calibration: per spot, its orientation's mount frame and
    its listed global source position. Spots are the C-order (2, 4, 4) cells."""

    def __init__(self, apparatus: Apparatus, spots_um: np.ndarray, sensor_code: int):
        self.front = sensor_code > 0
        self.centre = np.asarray(sensor_for_code(sensor_code).centre_um)
        self.obs = spots_um.reshape(-1, 2)  # (32, 2)
        g = apparatus.sources_global()  # (2, 4, 3), listed rotation applied
        self.c_xy = apparatus.sources_xy_mm.mean(axis=0)
        self.g = np.broadcast_to(g[:, None], (2, 4, 4, 3)).reshape(-1, 3)  # (32, 3)
        Rt = np.stack([apparatus.T_global_mount(k).R.T for k in range(4)])
        cone = np.stack([apparatus.T_global_mount(k).t for k in range(4)])
        self.Rt = np.broadcast_to(Rt[None, :, None], (2, 4, 4, 3, 3)).reshape(-1, 3, 3)
        self.cone = np.broadcast_to(cone[None, :, None], (2, 4, 4, 3)).reshape(-1, 3)

    def sources(self, nuis: np.ndarray):
        """Mount source positions (32, 3) and d s / d nuisance (32, 3, 3)."""
        th = nuis[2] * 1e-3
        c, s = np.cos(th), np.sin(th)
        rel = self.g[:, :2] - self.c_xy
        g = self.g.copy()
        g[:, 0] = self.c_xy[0] + c * rel[:, 0] - s * rel[:, 1] + nuis[0]
        g[:, 1] = self.c_xy[1] + s * rel[:, 0] + c * rel[:, 1] + nuis[1]
        dg = np.zeros((len(g), 3, 3))
        dg[:, 0, 0] = dg[:, 1, 1] = 1.0
        dg[:, 0, 2] = (-s * rel[:, 0] - c * rel[:, 1]) * 1e-3
        dg[:, 1, 2] = (c * rel[:, 0] - s * rel[:, 1]) * 1e-3
        s_m = np.einsum("nij,nj->ni", self.Rt, g - self.cone)
        return s_m, np.einsum("nij,njk->nik", self.Rt, dg)

    def residuals(self, x: np.ndarray, use: np.ndarray, want_jacobian: bool = True):
        """(model - measured) of the used spots, (2 n,) um, and its Jacobian (2 n, 12)."""
        s_m, ds = self.sources(x[9:12])
        pred, J, Js = project(x, s_m, front=self.front, centre_um=self.centre,
                              want_jacobian=want_jacobian)
        r = (pred - self.obs)[use].reshape(-1)
        if not want_jacobian:
            return r, None
        Jfull = np.concatenate([J, np.einsum("nij,njk->nik", Js, ds)], axis=2)
        return r, Jfull[use].reshape(-1, 12)


def fit_joint(apparatus: Apparatus, measurements: Measurements, *, sensor_code: int = 1,
              fit_rotation: bool = False, rotation_prior_mrad: tuple[float, float] | None = None,
              reject_sigma: float = 4.0, max_reject: int = 4, initial: Camera | None = None,
              device_id: str = "BCAM", apparatus_prior: ApparatusSpec | None = None,
              spot_sigma_um=None, fit_distortion: bool = True) -> FitResult:
    """Least-squares fit of the nine constants and the block offset to all 64 numbers (a
    spot left out, NaN, is not used).

    fit_distortion=False fixes D at 0: the seven-constant camera of the field's software,
    fitted to the same data (D's rows of the Jacobian are zero). fit_rotation: also fit
    the block's rotation (needs rotation_prior_mrad = (value,
    sigma), otherwise it is degenerate with psi). reject_sigma: a spot whose residual
    length exceeds reject_sigma times the robust residual scale is dropped and the fit
    repeated, at most max_reject spots. It does not model correlated spot errors.
    The result carries the covariance, the block offset, the rejected spots, the estimated
    spot sigma and `observability` (see `observability_report`); its diagnostics the
    offset's sigma (and the rotation with its sigma). With apparatus_prior (the apparatus's
    stated errors) and spot_sigma_um (the numbers' noise), the errors-in-variables fit of
    `solvers.joint_apparatus` instead.
    """
    check_data(apparatus, measurements, method="joint")
    if apparatus_prior is not None:
        if not fit_distortion:
            raise ValueError("fit_distortion=False is not available with apparatus_prior")
        if spot_sigma_um is None:
            raise ValueError("apparatus_prior needs spot_sigma_um: the fit weighs the numbers "
                             "against the priors")
        return fit_joint_apparatus(apparatus, measurements, spec=apparatus_prior,
                                   spot_sigma_um=spot_sigma_um, sensor_code=sensor_code,
                                   reject_sigma=reject_sigma, max_reject=max_reject,
                                   initial=initial, device_id=device_id)
    if fit_rotation and rotation_prior_mrad is None:
        raise ValueError("fit_rotation=True needs rotation_prior_mrad=(value, sigma): the "
                         "block's rotation is degenerate with psi")
    if initial is None:
        initial = start_camera(apparatus, measurements, sensor_code=sensor_code)
    prob = _Problem(apparatus, measurements.spots_um, sensor_code)
    free = [i for i in range(11) if fit_distortion or i not in (6, 7)] + \
        ([11] if fit_rotation else [])
    x = np.concatenate([to_internal(initial if fit_distortion else
                                    initial.with_(distortion=np.zeros(2))), np.zeros(3)])
    use = np.isfinite(prob.obs).all(axis=1)
    rejected: list[int] = []
    while True:
        x = _solve(prob, x, free, use, rotation_prior_mrad if fit_rotation else None)
        r, _ = prob.residuals(x, use, want_jacobian=False)
        if not reject_worst(r, use, rejected, reject_sigma=reject_sigma, max_reject=max_reject):
            break
    return check_result(_result(prob, x, free, use, rejected, sensor_code, device_id,
                                rotation_prior_mrad if fit_rotation else None), apparatus)


def _solve(prob, x0, free, use, prior):
    def fun(p):
        x = x0.copy()
        x[free] = p
        r, _ = prob.residuals(x, use, want_jacobian=False)
        return r if prior is None else np.append(r, (x[11] - prior[0]) / prior[1])

    def jac(p):
        x = x0.copy()
        x[free] = p
        _, J = prob.residuals(x, use)
        J = J[:, free]
        if prior is not None:
            row = np.zeros(len(free))
            row[-1] = 1.0 / prior[1]
            J = np.vstack([J, row])
        return J

    p = minimise(fun, jac, x0[free].copy())
    x = x0.copy()
    x[free] = p
    return x


def _result(prob, x, free, use, rejected, sensor_code, device_id, prior) -> FitResult:
    r, J = prob.residuals(x, use)
    J = J[:, free]  # (2 n, p) d(model - measured) / d parameters
    n, p = J.shape
    dof = max(n - p + (1 if prior is not None else 0), 1)
    JtJ = J.T @ J
    if prior is not None:
        JtJ[-1, -1] += 1.0 / prior[1] ** 2
    inv = np.linalg.pinv(JtJ)
    dx = np.zeros((12, n))
    dx[free] = inv @ J.T  # d parameters / d measured numbers (the prior held fixed)
    Jc = np.eye(12)
    Jc[:9, :9] = constants_jacobian(x)
    cols = np.flatnonzero(np.repeat(use, 2))  # the used coordinates among the 64
    jac_spots = np.zeros((11, 64))
    jac_spots[:, cols] = (Jc @ dx)[:11]
    R = np.zeros((64, 64))
    R[np.ix_(cols, cols)] = np.eye(n) - J @ dx[free]  # residual = measured - model
    camera = from_internal(x, sensor_code=sensor_code, id=device_id)
    residuals = np.full((32, 2), np.nan)
    full, _ = prob.residuals(x, np.ones(32, bool), want_jacobian=False)
    residuals[use] = -full.reshape(32, 2)[use]  # measured minus model
    s2 = float(r @ r) / dof
    C = np.zeros((12, 12))
    C[np.ix_(free, free)] = inv * s2
    sig_nuisance = np.sqrt(np.diag(Jc @ C @ Jc.T))[9:]  # from the residuals, prior included
    diag = {"block_offset_sigma_mm": sig_nuisance[:2].tolist(), "dof": dof}
    if prior is not None:
        diag["block_rotation_mrad"] = float(x[11])
        diag["block_rotation_sigma_mrad"] = float(sig_nuisance[2])
    fit = FitResult("joint", camera, np.zeros(9), residuals.reshape(2, 4, 4, 2),
                    block_offset_mm=x[9:11].copy(),
                    rejected_spots=[spot_name(i) for i in rejected],
                    observability=observability_report(J, [_param_names()[i] for i in free]),
                    diagnostics=diag, jacobian_spots=jac_spots, residual_jacobian=R)
    return linear.set_covariance(fit, None, dof=dof)


def _param_names():
    return list(INTERNAL) + list(NUISANCE)
