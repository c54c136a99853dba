"""The joint fit with the apparatus's errors as nuisances: the errors-in-variables fit.

Order of calls: `fit_joint_apparatus(apparatus, measurements, spec=..., spot_sigma_um=...)`
-> FitResult "joint" (`solvers.joint.fit_joint` calls it when given `apparatus_prior`).
Inside: the nine constants (in `solvers.projection`'s smooth parameters) and every error
parameter of the apparatus that the spec gives a sigma (`solvers.nuisance`: the block's
offset, free; its rotation, scale and source positions, the CMM's offset, each mount's
frame correction), fitted to the 64 numbers weighted by their spot noise and to the
priors; outlier rejection of whole spots; the covariance is (J^T J)^-1 of that whitened
problem, so it holds the spot noise and the apparatus's errors at once, with no Monte
Carlo and no scaling by the residuals. Why: the plain joint fit absorbs the mounts'
measurement errors into its weak Pz-F direction at second order (benchmarks/
sigma_honesty.py, with `joint` against this fit); with them as nuisances its residuals
are noise and its response linear. It does not model errors the spec does not name.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.camera import Camera
from virtual_bench.core.sensors import sensor_for_code

from .analytic import start_camera
from .checks import check_data, check_result
from .fitting import minimise, normal_inverse, observability_report, reject_worst, spot_name
from .nuisance import apparatus_nuisance
from .projection import INTERNAL, constants_jacobian, from_internal, project, to_internal
from .result import FitResult


class _Problem:
    """The whitened problem: data residuals (model - measured) / sigma of the used spots,
    then the priors' residuals L nu. Parameters: internal (9), then the nuisances (n)."""

    def __init__(self, apparatus, spots_um, sigma_um, sensor_code, spec):
        self.front = sensor_code > 0
        self.centre = np.asarray(sensor_for_code(sensor_code).centre_um)
        self.obs = spots_um.reshape(-1, 2)  # (32, 2)
        self.sigma = np.broadcast_to(np.asarray(sigma_um, float), (2, 4, 4, 2)).reshape(-1, 2)
        self.nz = apparatus_nuisance(apparatus, spec)

    def model(self, x):
        """pred (32, 2) um and its Jacobian (32, 2, 9 + n)."""
        s_m = self.nz.sources_mount(x[9:])
        pred, J, Js = project(x, s_m, front=self.front, centre_um=self.centre)
        return pred, np.concatenate([J, np.einsum("nij,njk->nik", Js, self.nz.jacobian)], 2)

    def residuals(self, x, use):
        pred, _, _ = project(x, self.nz.sources_mount(x[9:]), front=self.front,
                             centre_um=self.centre, want_jacobian=False)
        r = ((pred - self.obs) / self.sigma)[use].reshape(-1)
        return np.concatenate([r, self.nz.prior_rows(x[9:])])

    def jacobian(self, x, use):
        _, J = self.model(x)
        Jd = (J / self.sigma[..., None])[use].reshape(-1, J.shape[-1])
        Jp = np.concatenate([np.zeros((len(self.nz.L), 9)), self.nz.L], axis=1)
        return np.concatenate([Jd, Jp])


def fit_joint_apparatus(apparatus: Apparatus, measurements: Measurements, *,
                        spec: ApparatusSpec, spot_sigma_um, sensor_code: int = 1,
                        reject_sigma: float | None = 4.0, max_reject: int = 4,
                        initial: Camera | None = None, device_id: str = "BCAM") -> FitResult:
    """The errors-in-variables joint fit (module docstring). spot_sigma_um: the numbers'
    noise, a number or (2, 4, 4, 2) um per coordinate; spec: the apparatus's stated errors.
    reject_sigma: a spot whose whitened residual length exceeds reject_sigma times their
    robust scale is left out and the fit repeated, at most max_reject spots."""
    check_data(apparatus, measurements, method="joint")
    sig = np.asarray(spot_sigma_um, float)
    if not (np.all(np.isfinite(sig)) and np.all(sig > 0)):
        raise ValueError("joint: spot_sigma_um must be finite and positive")
    if initial is None:
        initial = start_camera(apparatus, measurements, sensor_code=sensor_code)
    prob = _Problem(apparatus, measurements.spots_um, spot_sigma_um, sensor_code, spec)
    x = np.concatenate([to_internal(initial), np.zeros(prob.nz.n)])
    use = np.isfinite(prob.obs).all(axis=1)
    rejected: list[int] = []
    while True:
        x = minimise(lambda p: prob.residuals(p, use), lambda p: prob.jacobian(p, use), x)
        r = prob.residuals(x, use)[:2 * int(use.sum())]
        if not reject_worst(r, use, rejected, reject_sigma=reject_sigma, max_reject=max_reject):
            break
    return check_result(_result(prob, x, use, rejected, sensor_code, device_id), apparatus)


def _result(prob: _Problem, x, use, rejected, sensor_code, device_id) -> FitResult:
    J = prob.jacobian(x, use)  # whitened, (2 n + priors, 9 + nn)
    n_data = 2 * int(use.sum())
    cov = normal_inverse(J.T @ J)  # the posterior covariance of every parameter
    cols = np.flatnonzero(np.repeat(use, 2))
    w = 1.0 / prob.sigma.reshape(-1)[cols]
    dx_ds = cov @ J[:n_data].T * w  # d parameters / d the used numbers (um)
    p = len(x)
    Jc = np.eye(p)
    Jc[:9, :9] = constants_jacobian(x)
    off = prob.nz.slices["block_offset_mm"]
    keep = list(range(9)) + list(range(9 + off.start, 9 + off.stop))
    jac_spots = np.zeros((11, 64))
    jac_spots[:, cols] = (Jc @ dx_ds)[keep]
    R = np.zeros((64, 64))
    J_data = J[:n_data] / w[:, None]  # unwhitened d model / d parameters
    R[np.ix_(cols, cols)] = np.eye(n_data) - J_data @ dx_ds
    cov_c = Jc @ cov @ Jc.T
    camera = from_internal(x, sensor_code=sensor_code, id=device_id)
    pred, _, _ = project(x, prob.nz.sources_mount(x[9:]), front=prob.front,
                         centre_um=prob.centre, want_jacobian=False)
    residuals = np.where(use[:, None], prob.obs - pred, np.nan).reshape(2, 4, 4, 2)
    sig = np.sqrt(np.clip(np.diag(cov_c), 0, None))
    spot = np.diag(jac_spots[:9] @ np.diag(np.where(np.isin(np.arange(64), cols),
                                                     prob.sigma.reshape(-1) ** 2, 0))
                   @ jac_spots[:9].T)
    diag = {"sigma_kind": "the spot noise and the apparatus's stated errors as nuisances "
                          "with priors (errors-in-variables), first order",
            "sigma_spot_noise": np.sqrt(np.clip(spot, 0, None)).tolist(),
            "sigma_apparatus": np.sqrt(np.clip(sig[:9] ** 2 - spot, 0, None)).tolist(),
            "nuisance": {n: [float(x[9 + i]), float(sig[9 + i])]
                         for i, n in enumerate(prob.nz.names)},
            "whitened_chi2": float(np.sum(prob.residuals(x, use) ** 2)),
            "dof": int(len(J) - p)}
    names = list(INTERNAL) + prob.nz.names
    return FitResult("joint", camera, sig[:9], residuals, covariance=cov_c[:9, :9],
                     spot_sigma_um=float(np.sqrt(np.mean(prob.sigma[use] ** 2))),
                     block_offset_mm=x[9 + off.start:9 + off.stop].copy(),
                     rejected_spots=[spot_name(i) for i in rejected],
                     observability=observability_report(J, names), diagnostics=diag,
                     jacobian_spots=jac_spots, residual_jacobian=R)
