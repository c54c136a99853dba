"""The apparatus's errors as nuisance parameters of the joint fit, with their priors.

Order of calls: `ApparatusNuisance(apparatus, spec)` lists the parameters the spec gives a
sigma (`core.apparatus_errors.ApparatusSpec`: the block's offset, always free; its rotation,
scale and source positions; the CMM's common offset; each mount's frame correction from
the ball measurement's repeatability and the camera's seating), then
`nuisance.sources_mount(nu)` (32, 3) mm is where the sources truly are in the four mount
frames for nuisance values nu, `nuisance.jacobian` (32, 3, n) its derivative (computed
once: the parameters are small), and `nuisance.prior_rows(nu)` the whitened prior
residuals (L nu, with L^T L the prior precision). The fit that uses them is
`solvers.joint`, through `apparatus_nuisance(apparatus, spec)`, which builds them once per
apparatus and spec (a lab fits every camera of its day with one apparatus). This module
fits nothing.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.frames import Transform, mount_frame, mount_frames_batch

STEP = 1e-6  # mm or mrad: finite-difference step of the geometry
_BUILT: dict = {}  # apparatus_nuisance's: key -> ApparatusNuisance
_KEEP = 8  # apparatus and spec pairs kept
_MOUNT_COV: dict = {}  # mount_prior_covariance's: key -> (6, 6)
_KEEP_MOUNTS = 64  # mounts' covariances kept (a budget's draws share their balls)


def _small_rotations(angles_rad: np.ndarray) -> np.ndarray:
    """(k, 3, 3) `core.frames.small_rotation` of each row (rx, ry, rz) of angles_rad
    (k, 3), all at once (its closed form: the same rotation to rounding)."""
    (cx, cy, cz), (sx, sy, sz) = np.cos(angles_rad).T, np.sin(angles_rad).T
    R = np.empty((len(angles_rad), 3, 3))  # written out entry by entry
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sy, cy * sx, cy * cx
    return R


def _rotvec_mrad(R: np.ndarray) -> np.ndarray:
    """(3,) mrad: the small rotation R (3, 3) as a rotation vector."""
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2 * 1e3


def frame_correction(T_meas: Transform, T_true: Transform) -> np.ndarray:
    """(6,) the correction C = T_meas^-1 T_true as (rotation mrad, translation mm): the
    true mount frame seen from the measured one."""
    C = T_meas.inverse().compose(T_true)
    return np.concatenate([_rotvec_mrad(C.R), C.t])


def mount_prior_covariance(balls: np.ndarray, spec: ApparatusSpec) -> np.ndarray:
    """(6, 6) covariance of one mount's frame correction: each ball coordinate measured
    with the CMM's repeatability (9 coordinates through the frame's construction), plus the
    camera's seating (rotation and translation, independent). Kept for the last
    _KEEP_MOUNTS balls and specs (the budget's draws move the block, not the balls, and
    rebuild the nuisance each time); a copy is returned."""
    key = (np.asarray(balls, float).tobytes(), float(spec.cmm_repeatability_mm),
           float(spec.seating_mm), float(spec.seating_mrad))
    if key not in _MOUNT_COV:
        if len(_MOUNT_COV) >= _KEEP_MOUNTS:
            _MOUNT_COV.pop(next(iter(_MOUNT_COV)))
        _MOUNT_COV[key] = _mount_prior_covariance(np.asarray(balls, float), spec)
    return _MOUNT_COV[key].copy()


def _mount_prior_covariance(balls: np.ndarray, spec: ApparatusSpec) -> np.ndarray:
    """`mount_prior_covariance`, computed."""
    T = mount_frame(*balls)
    moved = (balls.reshape(-1) + STEP * np.eye(9)).reshape(9, 3, 3)  # each coordinate moved
    R, t = mount_frames_batch(moved[:, 0], moved[:, 1], moved[:, 2])  # their frames at once
    J = np.empty((6, 9))
    for i in range(9):
        J[:, i] = frame_correction(Transform(R[i], t[i]), T) / STEP
    cov = J @ J.T * spec.cmm_repeatability_mm ** 2
    return cov + np.diag([spec.seating_mrad ** 2] * 3 + [spec.seating_mm ** 2] * 3)


class ApparatusNuisance:
    """The apparatus's nuisance parameters (module docstring). names: the kept parameters,
    in order; prior_sigma: their sigma (inf for the block's free offset)."""

    def __init__(self, apparatus: Apparatus, spec: ApparatusSpec):
        self.app = apparatus
        self.c_xy = apparatus.sources_xy_mm.mean(axis=0)
        self.Rt = np.stack([apparatus.T_global_mount(k).R.T for k in range(4)])  # (4, 3, 3)
        self.Rt_T = np.ascontiguousarray(np.swapaxes(self.Rt, -1, -2))  # R_k, (4, 3, 3)
        self.cone = np.stack([apparatus.T_global_mount(k).t for k in range(4)])  # (4, 3)
        blocks = [("block_offset_mm", 2, np.inf), ("block_rotation_mrad", 1, spec.rotation_mrad),
                  ("block_scale", 1, spec.block_scale),
                  ("block_source_mm", 8, spec.block_position_mm),
                  ("cmm_offset_mm", 3, spec.cmm_accuracy_mm)]
        mount_cov = [mount_prior_covariance(apparatus.balls_global[k], spec) for k in range(4)]
        has_mounts = any(np.any(c) for c in mount_cov)
        self.slices, names, sig, n = {}, [], [], 0
        for name, count, s in blocks + ([("mount_frame", 24, 1.0)] if has_mounts else []):
            if s == 0:
                continue
            self.slices[name] = slice(n, n + count)
            names += [f"{name}[{i}]" for i in range(count)]
            sig += [s] * count
            n += count
        self.names, self.prior_sigma, self.n = names, np.array(sig), n
        L = np.zeros((n, n))  # the prior residuals: L nu, L^T L the prior precision
        for i, s in enumerate(self.prior_sigma):
            if np.isfinite(s) and "mount_frame" not in names[i]:
                L[i, i] = 1.0 / s
        if has_mounts:
            sl = self.slices["mount_frame"]
            for k, c in enumerate(mount_cov):
                w = np.linalg.cholesky(np.linalg.inv(c + 1e-30 * np.eye(6))).T
                L[sl.start + 6 * k:sl.start + 6 * k + 6, sl.start + 6 * k:sl.start + 6 * k + 6] = w
        rows = np.any(L != 0, axis=1)
        self.L = L[rows]
        self.jacobian = self._jacobian()

    def _get(self, nu: np.ndarray, name: str, count: int) -> np.ndarray:
        sl = self.slices.get(name)
        return np.zeros(count) if sl is None else nu[sl]

    def sources_mount(self, nu: np.ndarray) -> np.ndarray:
        """(32, 3) mm: the sources in the true mount frames, spots in (range, orientation,
        source) C order, for nuisance values nu (n,)."""
        offset = self._get(nu, "block_offset_mm", 2)
        rho = (self.app.source_rotation_mrad + self._get(nu, "block_rotation_mrad", 1)[0]) * 1e-3
        scale = 1.0 + self._get(nu, "block_scale", 1)[0]
        xy = self.app.sources_xy_mm + self._get(nu, "block_source_mm", 8).reshape(4, 2)
        c, s = np.cos(rho), np.sin(rho)
        rel = (xy - self.c_xy) * scale
        g_xy = self.c_xy + rel @ np.array([[c, s], [-s, c]]) + offset  # (4, 2)
        g = np.empty((2, 4, 3))
        g[:, :, :2] = g_xy
        g[:, :, 2] = self.app.ranges_z_mm[:, None]
        cmm = self._get(nu, "cmm_offset_mm", 3)
        # in each mount frame k: R_k^T (g - cone_k), the true cone ball at the measured one
        # moved by the CMM's offset (as core.apparatus_errors.perturbed moves it)
        origin = (self.Rt @ (self.cone + cmm)[:, :, None])[..., 0]  # (4, 3)
        s_meas = (g.reshape(1, 8, 3) @ self.Rt_T).reshape(4, 2, 4, 3).transpose(1, 0, 2, 3) \
            - origin[None, :, None]  # (2, 4, 4, 3): rows (R_k^T g)^T
        w = self._get(nu, "mount_frame", 24).reshape(4, 6)
        R = _small_rotations(w[:, :3] * 1e-3)  # (4, 3, 3)
        out = (s_meas - w[None, :, None, 3:]) @ R[None]  # rows (R^T (s - t))^T
        return out.reshape(-1, 3)

    def _jacobian(self) -> np.ndarray:
        """(32, 3, n) d sources_mount / d nu at nu = 0 (the parameters stay small)."""
        base = self.sources_mount(np.zeros(self.n))
        J = np.empty(base.shape + (self.n,))
        for i in range(self.n):
            nu = np.zeros(self.n)
            nu[i] = STEP
            J[..., i] = (self.sources_mount(nu) - base) / STEP
        return J

    def prior_rows(self, nu: np.ndarray) -> np.ndarray:
        """The whitened prior residuals L nu (one per parameter with a prior)."""
        return self.L @ nu


def apparatus_nuisance(apparatus: Apparatus, spec: ApparatusSpec) -> ApparatusNuisance:
    """`ApparatusNuisance(apparatus, spec)`, built once per apparatus and spec (it depends
    on nothing else; the fits only read it); the last _KEEP are kept. It does not notice
    an apparatus's arrays changed in place after its first use."""
    key = (apparatus.balls_global.tobytes(), apparatus.ranges_z_mm.tobytes(),
           apparatus.sources_xy_mm.tobytes(), float(apparatus.axis_direction),
           float(apparatus.source_rotation_mrad),
           tuple(sorted((k, float(v)) for k, v in vars(spec).items())))
    if key not in _BUILT:
        if len(_BUILT) >= _KEEP:
            _BUILT.pop(next(iter(_BUILT)))
        _BUILT[key] = ApparatusNuisance(apparatus, spec)
    return _BUILT[key]
