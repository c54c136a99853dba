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
from virtual_bench.core.frames import mount_frames_batch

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


def mount_prior_covariance(balls: np.ndarray, spec: ApparatusSpec) -> np.ndarray:
    """(6, 6) covariance of one mount's frame correction: each ball coordinate measured
    with the CMM's repeatability (9 coordinates through the frame's construction), plus the
    camera's seating (rotation and translation, independent). `mount_prior_covariances`
    for several mounts at once."""
    return mount_prior_covariances(np.asarray(balls, float)[None], spec)[0]


def mount_prior_covariances(balls: np.ndarray, spec: ApparatusSpec) -> np.ndarray:
    """(m, 6, 6) `mount_prior_covariance` of each mount's balls (m, 3, 3), those not kept
    computed as one batch. Kept for the last _KEEP_MOUNTS balls and specs (the budget's
    draws move the block, not the balls, and rebuild the nuisance each time); copies are
    returned."""
    balls = np.asarray(balls, float)
    keys = [(b.tobytes(), float(spec.cmm_repeatability_mm), float(spec.seating_mm),
             float(spec.seating_mrad)) for b in balls]
    new = [i for i, key in enumerate(keys) if key not in _MOUNT_COV]
    if new:
        for i, cov in zip(new, _mount_prior_covariances(balls[new], spec)):
            if len(_MOUNT_COV) >= _KEEP_MOUNTS:
                _MOUNT_COV.pop(next(iter(_MOUNT_COV)))
            _MOUNT_COV[keys[i]] = cov
    return np.stack([_MOUNT_COV[key] for key in keys])


def _mount_prior_covariances(balls: np.ndarray, spec: ApparatusSpec) -> np.ndarray:
    """`mount_prior_covariances`, computed: the frames of the m ball sets and of each with
    one of its 9 coordinates moved by STEP, as one batch (m + 9 m frames)."""
    m = len(balls)
    moved = (balls.reshape(m, 1, 9) + STEP * np.eye(9)).reshape(m * 9, 3, 3)
    sets = np.concatenate([balls, moved])  # (10 m, 3, 3)
    R, t = mount_frames_batch(sets[:, 0], sets[:, 1], sets[:, 2])
    R_true, t_true = R[:m, None], t[:m, None]  # (m, 1, 3, 3), (m, 1, 3)
    Rt_meas = np.swapaxes(R[m:].reshape(m, 9, 3, 3), -1, -2)  # (m, 9, 3, 3)
    # each moved frame's correction C = T_meas^-1 T_true, the true frame seen from the
    # measured one, as (rotation vector mrad, translation mm)
    C = Rt_meas @ R_true  # (m, 9, 3, 3)
    rot = np.stack([C[..., 2, 1] - C[..., 1, 2], C[..., 0, 2] - C[..., 2, 0],
                    C[..., 1, 0] - C[..., 0, 1]], axis=-1) / 2 * 1e3  # (m, 9, 3) mrad
    shift = (Rt_meas @ (t_true - t[m:].reshape(m, 9, 3))[..., None])[..., 0]  # (m, 9, 3)
    J = np.concatenate([rot, shift], axis=-1) / STEP  # (m, 9 coordinates, 6)
    cov = np.swapaxes(J, -1, -2) @ J * spec.cmm_repeatability_mm ** 2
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
        mount_cov = mount_prior_covariances(apparatus.balls_global[:4], spec)  # (4, 6, 6)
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
        """(k, count): the parameters `name` of each row of nu (k, n) (0 where not kept)."""
        sl = self.slices.get(name)
        return np.zeros((len(nu), count)) if sl is None else nu[:, sl]

    def sources_mount(self, nu: np.ndarray) -> np.ndarray:
        """(32, 3) mm: the sources in the true mount frames, spots in (range, orientation,
        source) C order, for nuisance values nu (n,)."""
        return self.sources_mount_batch(np.asarray(nu, float)[None])[0]

    def sources_mount_batch(self, nu: np.ndarray) -> np.ndarray:
        """(k, 32, 3) mm: `sources_mount` of each row of nu (k, n), all at once."""
        k = len(nu)
        offset = self._get(nu, "block_offset_mm", 2)  # (k, 2)
        turn_mrad = self.app.source_rotation_mrad + self._get(nu, "block_rotation_mrad", 1)
        rho = turn_mrad[:, 0] * 1e-3  # (k,)
        scale = 1.0 + self._get(nu, "block_scale", 1)  # (k, 1)
        xy = self.app.sources_xy_mm + self._get(nu, "block_source_mm", 8).reshape(k, 4, 2)
        c, s = np.cos(rho), np.sin(rho)
        turn = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (k, 2, 2)
        rel = (xy - self.c_xy) * scale[:, :, None]
        g = np.empty((k, 2, 4, 3))
        g[..., :2] = (self.c_xy + rel @ turn + offset[:, None])[:, None]  # (k, 1, 4, 2)
        g[..., 2] = self.app.ranges_z_mm[:, None]
        cmm = self._get(nu, "cmm_offset_mm", 3)
        # in each mount frame m: R_m^T (g - cone_m), the true cone ball at the measured one
        # moved by the CMM's offset (as core.apparatus_errors.perturbed moves it)
        origin = (self.Rt @ (self.cone + cmm[:, None])[..., None])[..., 0]  # (k, 4, 3)
        s_meas = (g.reshape(k, 1, 8, 3) @ self.Rt_T).reshape(k, 4, 2, 4, 3) \
            .transpose(0, 2, 1, 3, 4) - origin[:, None, :, None]  # (k, 2, 4, 4, 3): (R_m^T g)^T
        w = self._get(nu, "mount_frame", 24).reshape(k, 4, 6)
        R = _small_rotations(w[..., :3].reshape(-1, 3) * 1e-3).reshape(k, 4, 3, 3)
        out = (s_meas - w[:, None, :, None, 3:]) @ R[:, None]  # rows (R^T (s - t))^T
        return out.reshape(k, -1, 3)

    def _jacobian(self) -> np.ndarray:
        """(32, 3, n) d sources_mount / d nu at nu = 0 (the parameters stay small)."""
        s = self.sources_mount_batch(np.vstack([np.zeros(self.n), STEP * np.eye(self.n)]))
        return np.moveaxis((s[1:] - s[0]) / STEP, 0, -1)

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
