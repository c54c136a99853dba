"""The stages of the note's analytic solution (sec. 4.3.1), on a batch of measurements.

Every stage takes the spots of B calibrations at once, (B, 2, 4, 4, 2) um, and returns
its values with a leading batch axis: the solver (`solvers.analytic`) runs the 64 numbers
and their 64 perturbations as one batch, which gives the solution's Jacobian with respect
to its inputs for the cost of a few solutions. Order of the stages:
  1. `distortion_from_rolls`: D from the 24 delta vectors of the near-range 90-degree
     orientation pairs, by Gauss-Newton on the scale-free anisotropy (no source positions);
  2. `rotation_from_pairs`: psi from every source pair against the block's orientation;
  3. `longitudinal_from_ranges`: F and Pz from the magnifications at the two ranges (eq. 1),
     and Pz again from the ratio of image sizes (the note's Pz ratio formula);
  4. `transverse_from_flips`: Px, Py, tx, ty from the 0/180 and 90/270 flips, with the
     block's transverse offset as an unknown of the same linear system.
`solve_stages` runs them twice, the second time with the pivot of the first (perspective
terms). Nothing here estimates an uncertainty beyond each stage's internal scatter.
"""
from __future__ import annotations

from itertools import combinations

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.camera import ccd_rotation_matrix
from virtual_bench.core.sensors import sensor_for_code

PAIRS = tuple(combinations(range(4), 2))  # the six source pairs
_I, _J = np.array([i for i, _ in PAIRS]), np.array([j for _, j in PAIRS])
GN_ITERATIONS, GN_TOL, GN_STEP = 30, 1e-10, 1e-7  # e: rounding floor ~1e-11 relative


def pair_vectors(p: np.ndarray) -> np.ndarray:
    """(..., 6, 2) vectors p[j] - p[i] over the six pairs of p: (..., 4, 2)."""
    return np.take(p, _J, axis=-2) - np.take(p, _I, axis=-2)  # take: 2-5x indexing's speed


def undistort_batch(V: np.ndarray, D: np.ndarray) -> np.ndarray:
    """`core.camera.undistort` with one D per batch element: V (B, ..., 2), D (B, 2)."""
    n = np.hypot(D[:, 0], D[:, 1])  # (B,)
    d_hat = np.where(n[:, None] > 0, D / np.where(n > 0, n, 1.0)[:, None], 0.0)  # (B, 2)
    w = d_hat * (n / (1 + n))[:, None]  # (B, 2)
    shape = (len(D),) + (1,) * (V.ndim - 2)
    proj = V[..., 0] * d_hat[:, 0].reshape(shape) + V[..., 1] * d_hat[:, 1].reshape(shape)
    return V - proj[..., None] * w.reshape(shape + (2,))  # written out: 2x np.sum's speed


def rotations(psi_mrad: np.ndarray, front: bool) -> np.ndarray:
    """(B, 2, 2) CCD rotation matrices M of psi_mrad (B,) (`core.camera.ccd_rotation_matrix`)."""
    psi = np.atleast_1d(psi_mrad) * 1e-3
    c, s = np.cos(psi), np.sin(psi)
    rows = ([c, s], [-s, c]) if front else ([-c, s], [s, c])
    return np.stack([np.stack(r, -1) for r in rows], -2)


class Geometry:
    """What the stages need of the apparatus and the sensor, computed once per solution:
    the sources in each mount frame s_mount (2, 4, 4, 3) mm, the mounts' rotations' x-y
    blocks Rt (4, 2, 2) (R_k^T), the roll maps B (4, 2, 2), the sensor centre (2,) um."""

    def __init__(self, apparatus: Apparatus, sensor_code: int):
        self.front = sensor_code > 0
        self.centre_um = np.asarray(sensor_for_code(sensor_code).centre_um, float)
        self.s_mount = apparatus.sources_mount()
        self.Rt = np.stack([apparatus.T_global_mount(k).R.T[:2, :2] for k in range(4)])
        self.roll = roll_maps(apparatus, self.front)
        self.S = pair_vectors(self.s_mount[..., :2])  # (2, 4, 6, 2)
        self.z = self.s_mount[..., 2].mean(axis=-1)  # (2, 4) mount z of each range


_GEOMETRIES: list = []  # (apparatus, sensor code, Geometry) of the last few solutions
_KEEP = 4


def geometry(apparatus: Apparatus, sensor_code: int) -> Geometry:
    """`Geometry(apparatus, sensor_code)`, built once for the same apparatus object (a
    fit's solution and its Jacobian's batch share it; the last _KEEP are kept). It does
    not notice an apparatus's arrays changed in place after its first use."""
    for app, code, geo in _GEOMETRIES:
        if app is apparatus and code == sensor_code:
            return geo
    geo = Geometry(apparatus, sensor_code)
    _GEOMETRIES.insert(0, (apparatus, sensor_code, geo))
    del _GEOMETRIES[_KEEP:]
    return geo


def e_to_D(e: np.ndarray) -> np.ndarray:
    """D (B, 2) from the scale-free anisotropy e (B, 2) = E / (1 + h) of K = (1 + h) I + E
    (the expanding solution, Dx >= 0)."""
    r = np.hypot(e[:, 0], e[:, 1])
    h = r / (1 - r)
    phi = 0.5 * np.arctan2(e[:, 1], e[:, 0])
    return 2 * h[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def _K(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., B, 1, 2, 2) K = I + [[e1, e2], [e2, -e1]] and its inverse, for e (..., B, 2)."""
    a, b = e[..., 0, None], e[..., 1, None]  # (..., B, 1)
    K = np.empty(e.shape[:-1] + (1, 2, 2))  # written out entry by entry
    K[..., 0, 0], K[..., 0, 1], K[..., 1, 0], K[..., 1, 1] = 1 + a, b, b, 1 - a
    Kinv = np.empty_like(K)
    Kinv[..., 0, 0], Kinv[..., 0, 1], Kinv[..., 1, 0], Kinv[..., 1, 1] = 1 - a, -b, -b, 1 + a
    return K, Kinv / (1 - a * a - b * b)[..., None, None]


def roll_maps(apparatus: Apparatus, front: bool) -> np.ndarray:
    """(4, 2, 2) B_k: image vectors of orientation k+1 ~ B_k @ those of orientation k."""
    M0 = ccd_rotation_matrix(0.0, front)
    out = np.empty((4, 2, 2))
    for k in range(4):
        R1, R2 = apparatus.T_global_mount(k).R, apparatus.T_global_mount((k + 1) % 4).R
        # a vector in the table's x-y plane (one range), seen in mount k, then mount k+1
        A = R2.T[:2, :2] @ np.linalg.inv(R1.T[:2, :2])
        out[k] = M0 @ A @ M0.T
    return out


def perspective_roll_maps(geo: Geometry, pivot_mm: np.ndarray, psi_mrad: np.ndarray):
    """Per batch element (pivot_mm (B, 3), psi_mrad (B,)): B_k (B, 4, 2, 2), M dt_k
    (B, 4, 6, 2) and M N_k (B, 4, 6, 2): the near-range tangent differences dt of
    orientation k, mapped to k+1 by the best linear A_k, and what A_k leaves over
    (N_k = dt_{k+1} - A_k dt_k), all turned onto the CCD by M."""
    M = rotations(psi_mrad, geo.front)  # (B, 2, 2)
    u = geo.s_mount[0][None] - pivot_mm[:, None, None, :]  # (B, 4, 4, 3)
    dt = pair_vectors(u[..., :2] / np.abs(u[..., 2:3]))  # (B, 4, 6, 2)
    d1, d2 = dt, np.roll(dt, -1, axis=1)
    q, r = np.linalg.qr(d1)  # least squares d2 ~ d1 @ At, batched
    At = np.linalg.solve(r, np.swapaxes(q, -1, -2) @ d2)  # (B, 4, 2, 2)
    Mb = M[:, None]
    B = Mb @ np.swapaxes(At, -1, -2) @ np.swapaxes(Mb, -1, -2)
    MdT = d1 @ np.swapaxes(Mb, -1, -2)
    MN = (d2 - d1 @ At) @ np.swapaxes(Mb, -1, -2)
    return B, MdT, MN


class RollResiduals:
    """The 24 delta vectors of the near-range 90-degree pairs under an anisotropy e, each
    pair with its best scale: `r(e)` (B, 48) um for e (B, 2). V (B, 4, 6, 2) mm image pair
    vectors per orientation; B (4, 2, 2) or (B, 4, 2, 2) the roll maps; extra: the
    perspective terms (M dt, M N) of `perspective_roll_maps`."""

    def __init__(self, V: np.ndarray, B: np.ndarray, extra=None):
        self.V, self.obs = V, np.roll(V, -1, axis=1)  # obs[k] = V[k + 1]
        self.Bt = np.swapaxes(B, -1, -2)
        self.extra = extra
        if extra is not None:
            self.MdT, self.MN = extra
            self.MdT2 = np.sum(self.MdT * self.MdT, axis=(-1, -2))

    def __call__(self, e: np.ndarray) -> np.ndarray:
        """r (..., B, 48) um for e (..., B, 2): leading axes evaluate several e at once."""
        K, Kinv = _K(e)  # both symmetric: each is its own transpose
        T1 = self.V @ Kinv  # undistorted, up to scale
        pred = T1 @ self.Bt @ K  # (..., B, 4, 6, 2): K B_k T1
        if self.extra is not None:
            kappa = np.sum(T1 * self.MdT, axis=(-1, -2)) / self.MdT2
            pred = pred + kappa[..., None, None] * (self.MN @ K)
        obs = self.obs
        s = np.sum(pred * obs, axis=(-1, -2)) / np.sum(pred * pred, axis=(-1, -2))
        return ((s[..., None, None] * pred - obs) * 1000.0).reshape(e.shape[:-1] + (-1,))


def _jacobian_e(fun, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, n, 2) forward differences of fun (B, 2) -> (B, n) over e (~1e-7 relative error),
    and fun(e) (B, n): the three evaluations as one call."""
    r = fun(np.stack([e, e + [GN_STEP, 0.0], e + [0.0, GN_STEP]]))  # (3, B, n)
    return np.stack([(r[1] - r[0]) / GN_STEP, (r[2] - r[0]) / GN_STEP], axis=-1), r[0]


def _gn_step(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(B, 2) the Gauss-Newton step -(J^T J)^-1 J^T r for J (B or 1, n, 2), r (B, n)."""
    Jt = np.swapaxes(J, -1, -2)
    return -np.linalg.solve(Jt @ J, Jt @ r[..., None])[..., 0]


def gauss_newton_e(fun, n_batch: int, *, start=None) -> tuple[np.ndarray, ...]:
    """The least-squares anisotropy e (B, 2) of fun, and fun's Jacobian (B, n, 2) and
    residuals (B, n) within ~1e-9 of e (where the last step began).

    The problem is nearly linear in e: Gauss-Newton steps with one Jacobian, the start's
    (a chord method), converge in three to five to their fixed point, where that
    Jacobian's J^T r = 0. Where the residuals are not 0, that point is off fun's least
    squares by the Jacobian's change (~1e-7 relative in e, enough to move D's derivative
    with respect to a spot by 1e-3): one last step with fun's own Jacobian there takes e
    to the least squares. Without start the chord starts at e = 0 with the Jacobian
    there; start = (e0 (1 or B, 2), J0 (1 or B, n, 2)): a solution and its Jacobian for a
    problem close to this one (the same calibration in the previous pass)."""
    if start is None:
        e = np.zeros((n_batch, 2))
        J = _jacobian_e(fun, e)[0]
    else:
        e, J = np.broadcast_to(start[0], (n_batch, 2)), start[1]
    for _ in range(GN_ITERATIONS):
        step = _gn_step(J, fun(e))
        e = e + step
        if np.max(np.abs(step)) <= GN_TOL * max(float(np.max(np.abs(e))), 1e-3):
            break
    J, r = _jacobian_e(fun, e)
    return e + _gn_step(J, r), J, r


def distortion_from_rolls(geo: Geometry, spots_um: np.ndarray, *, pivot_mm=None,
                          psi_mrad=None, start=None) -> tuple[np.ndarray, dict]:
    """Stage 1: D (B, 2) from the near-range 90-degree pairs of spots_um (B, 2, 4, 4, 2).

    Each pair k -> k+1 of orientations gives six vectors V1, V2; the model is
    V2 = s_k K B_k K^-1 V1 with a free scale s_k per pair (the pivot's range changes a
    little between orientations) and B_k the roll seen on the CCD, from the ball frames.
    The overall scale of K cancels, so only its anisotropy is fitted, and the expanding
    solution with Dx > 0 is returned. With pivot_mm (B, 3) and psi_mrad (B,) (the second
    pass), B_k is taken from the perspective tangents of the sources, and their small
    departure from a linear map is added back, which removes the tilt-squared floor.
    start: see `gauss_newton_e`. info: the anisotropy e, the Jacobian and residuals
    there (for the stage's scatter) and the residual function."""
    V = pair_vectors(spots_um[:, 0]) / 1000.0  # (B, 4, 6, 2) mm
    B, extra = geo.roll, None
    if pivot_mm is not None:
        B, MdT, MN = perspective_roll_maps(geo, pivot_mm, psi_mrad)
        extra = (MdT, MN)
    fun = RollResiduals(V, B, extra)
    e, J, r = gauss_newton_e(fun, len(V), start=start)
    return e_to_D(e), {"e": e, "jacobian": J, "residuals": r, "fun": fun}


def source_tangents(geo: Geometry, pivot_mm=None) -> np.ndarray:
    """Source x, y in each mount frame, (2, 4, 4, 2); with a pivot (B, 3), the tangents
    (s - P)_xy / |u_z|, (B, 2, 4, 4, 2), so that pair differences are in perspective."""
    s = geo.s_mount
    if pivot_mm is None:
        return s[..., :2]
    u = s[None] - pivot_mm[:, None, None, None, :]
    return u[..., :2] / np.abs(u[..., 2:3])


def corrected_pairs(spots_um: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(B, 2, 4, 6, 2) mm: the image pair vectors of spots_um (B, 2, 4, 4, 2), each batch
    element's distortion D (B, 2) removed (stages 2 and 3 both use them)."""
    return undistort_batch(pair_vectors(spots_um) / 1000.0, D)


def rotation_from_pairs(geo: Geometry, spots_um: np.ndarray, D: np.ndarray, *,
                        pivot_mm=None, U=None) -> tuple[np.ndarray, np.ndarray]:
    """Stage 2: psi (B,) mrad and its standard error (B,) from all 48 source-pair angles:
    each distortion-corrected image vector against the block's known vector, in the mount
    frame of its orientation (in perspective from pivot_mm (B, 3) when given). U: the
    `corrected_pairs` of spots_um and D, if the caller has them."""
    U = corrected_pairs(spots_um, D) if U is None else U  # (B, 2, 4, 6, 2)
    U0 = -pair_vectors(source_tangents(geo, pivot_mm)) @ ccd_rotation_matrix(0.0, geo.front).T
    U0 = np.broadcast_to(U0, U.shape)
    zU, zU0 = U[..., 0] + 1j * U[..., 1], U0[..., 0] + 1j * U0[..., 1]
    psi = np.angle(np.sum(zU0 * np.conj(zU), axis=(1, 2, 3)))  # (B,)
    ang = np.angle(zU0) - np.angle(zU)
    dev = (ang - psi[:, None, None, None] + np.pi) % (2 * np.pi) - np.pi
    n = dev[0].size
    return psi * 1e3, np.std(dev.reshape(len(U), -1), axis=1, ddof=1) / np.sqrt(n) * 1e3


EQ1_BRACKET_MM = 0.5  # eq. 1's secant starts from the first pass's Pz -+ this


def _perspective_eq1(U, s, M, pivot_xy, Pz0):
    """Per batch element and orientation, Pz where the perspective scales of the two
    ranges agree, and that scale F a_z: (B, 4), (B, 4). U (B, 2, 4, 6, 2) mm, s (2, 4, 4, 3)
    mount mm, M (B, 2, 2), pivot_xy (B or 1, 2), Pz0 (B, 4) the start: secant iterations
    from Pz0 -+ EQ1_BRACKET_MM."""
    UM = -U @ M[:, None, None]  # (B, 2, 4, 6, 2): U . (-M dt) = dt . (-U M), per pair
    s_xy = s[..., :2] - pivot_xy[:, None, None, None, :]  # (B, 2, 4, 4, 2)

    def scales(Pz):  # (B, 2, 4): F a_z seen at each range for pivot z = Pz
        dt = pair_vectors(s_xy / (s[..., 2] - Pz[:, None, :, None])[..., None])
        dt = dt.reshape(dt.shape[:3] + (12,))  # the six pairs' two coordinates, together
        return (np.einsum("brkn,brkn->brk", UM.reshape(dt.shape), dt)
                / np.einsum("brkn,brkn->brk", dt, dt))

    a, b = Pz0 - EQ1_BRACKET_MM, Pz0 + EQ1_BRACKET_MM
    fa, fb = scales(a), scales(b)
    ga, gb = fa[:, 0] - fa[:, 1], fb[:, 0] - fb[:, 1]
    for _ in range(30):
        c = b - gb * (b - a) / np.where(gb != ga, gb - ga, 1.0)
        a, ga = b, gb
        b = c
        f = scales(b)
        gb = f[:, 0] - f[:, 1]
        if np.all(np.abs(b - a) < 1e-10):
            break
    return b, f.mean(axis=1)  # f: the scales at the last b


def longitudinal_from_ranges(geo: Geometry, spots_um: np.ndarray, D: np.ndarray,
                             psi_mrad: np.ndarray, *, axis_z: np.ndarray,
                             pivot_xy_mm=None, U=None) -> dict:
    """Stage 3: F, Pz (B,) mm by eq. 1 per orientation averaged (and their standard errors),
    and Pz from the ratio of image sizes (independent of the block calibration).

    With pivot_xy_mm (B, 2) (the second pass), eq. 1 is solved in perspective: the scale
    F a_z = U . (-M dt) / |dt|^2 with t = u_xy / u_z per source must agree at both ranges,
    which fixes Pz (secant iterations from the first-pass value). U: as in
    `rotation_from_pairs`."""
    M = rotations(psi_mrad, geo.front)  # (B, 2, 2)
    U = corrected_pairs(spots_um, D) if U is None else U  # (B, 2, 4, 6, 2)
    s, S, z = geo.s_mount, geo.S, geo.z
    Sp = -S[None] @ np.swapaxes(M, -1, -2)[:, None, None]  # expected direction, unit scale
    m = np.sum(U * Sp, axis=(-1, -2)) / np.sum(S * S, axis=(-1, -2))  # (B, 2, 4)
    Fa = m[:, 0] * m[:, 1] * (z[1] - z[0]) / (m[:, 0] - m[:, 1])  # (B, 4) F a_z
    Pz = z[0] - Fa / m[:, 0]
    if pivot_xy_mm is not None:
        Pz, Fa = _perspective_eq1(U, s, M, pivot_xy_mm, Pz)
    F = Fa / axis_z[:, None]
    h = np.sqrt(np.sum(U * U, axis=(-1, -2)))  # (B, 2, 4) image sizes per range
    rho = h[:, 0] / h[:, 1]
    Pz_ratio = (z[1] - z[0] * rho) / (1 - rho)
    se = lambda v: np.std(v, axis=1, ddof=1) / np.sqrt(v.shape[1])  # noqa: E731
    return {"F": F.mean(axis=1), "F_se": se(F), "Pz": Pz.mean(axis=1), "Pz_se": se(Pz),
            "Pz_ratio": Pz_ratio.mean(axis=1), "magnification": m, "Pz_orientations": Pz}


def _flip_normal(c: np.ndarray, Rt: np.ndarray) -> np.ndarray:
    """(B, 6, 6) the normal matrix of one flip pair per batch element, for the unknowns
    (a_x, a_y, P_x, P_y, delta_x, delta_y): per spot the rows [I, c I, -c Rt_k] (2, 6),
    with c (B, 2 ranges, 2 orientations, 4 sources) and Rt (B, 2, 2, 2) the element's two
    orientations' R_k^T x-y blocks. Summed in closed form: it holds only the sums of c and
    c^2 per orientation."""
    n = c.shape[1] * c.shape[3]  # spots per orientation
    S1, S2 = c.sum(axis=(1, 3)), (c * c).sum(axis=(1, 3))  # (B, 2) per orientation
    eye = np.eye(2)
    N = np.empty((len(c), 6, 6))
    N[:, :2, :2] = 2 * n * eye
    N[:, :2, 2:4] = N[:, 2:4, :2] = S1.sum(axis=1)[:, None, None] * eye
    N[:, 2:4, 2:4] = S2.sum(axis=1)[:, None, None] * eye
    X, Y = -np.einsum("bk,bkij->bij", S1, Rt), -np.einsum("bk,bkij->bij", S2, Rt)
    N[:, :2, 4:], N[:, 4:, :2] = X, np.swapaxes(X, 1, 2)
    N[:, 2:4, 4:], N[:, 4:, 2:4] = Y, np.swapaxes(Y, 1, 2)
    N[:, 4:, 4:] = np.einsum("bk,bkji,bkjl->bil", S2, Rt, Rt)
    return N


class _FlipSystem:
    """The least squares of `_flip_normal` against rhs = rhs0 + c s_xy (B, 2, 2, 4, 2), for
    c scaled by r (B,) per batch element (`solve(r)`, a_z's correction): the normal matrix
    is then diag(1, 1, r, r, r, r) N(1) diag(1, 1, r, r, r, r), so one inverse (of N(1),
    its columns scaled to the same size) serves every r, and the right-hand side's sums
    are taken once."""

    def __init__(self, c: np.ndarray, rhs0: np.ndarray, s_xy: np.ndarray, Rt: np.ndarray):
        N = _flip_normal(c, Rt)
        self.scale = np.sqrt(np.diagonal(N, axis1=1, axis2=2))  # (B, 6)
        self.inverse = np.linalg.inv(N / self.scale[:, :, None] / self.scale[:, None, :])
        cs = c[..., None] * s_xy
        self.Rt = Rt
        self.b_rhs, self.b_cs = rhs0.sum(axis=(1, 2, 3)), cs.sum(axis=(1, 2, 3))  # (B, 2)
        # per orientation (B, 2, 2): sums of c rhs0 and of c^2 s_xy
        self.cb_rhs, self.cb_cs = ((c[..., None] * rhs0).sum(axis=(1, 3)),
                                   (c[..., None] * cs).sum(axis=(1, 3)))

    def solve(self, r: np.ndarray) -> np.ndarray:
        """(B, 6) the solution for c scaled by r (B,)."""
        b0 = self.b_rhs + r[:, None] * self.b_cs  # (B, 2)
        cb = r[:, None, None] * (self.cb_rhs + r[:, None, None] * self.cb_cs)  # (B, 2, 2)
        rhs_n = np.concatenate([b0, cb.sum(axis=1),
                                -np.einsum("bkji,bkj->bi", self.Rt, cb)], axis=1)
        g = self.scale * np.concatenate([np.ones((len(r), 2)), np.repeat(r[:, None], 4, 1)], 1)
        return (self.inverse @ (rhs_n / g)[..., None])[..., 0] / g


FLIP_ORDER = [0, 2, 1, 3]  # the flip pairs' orientations, side by side: (0, 180), (90, 270)


def transverse_from_flips(geo: Geometry, spots_um: np.ndarray, D: np.ndarray,
                          psi_mrad: np.ndarray, F: np.ndarray, Pz: np.ndarray) -> dict:
    """Stage 4: Px, Py (mm), tx, ty (mrad) and the block offset (mm), each (B, 2), from the
    flip pairs.

    Per spot, d / F = a_xy - a_z (s_xy + (R_k^T delta)_xy - P_xy) / u_z is linear in
    (a_xy, P_xy, delta) once F, Pz, psi and D are known; the 0/180 ("vertical") and
    90/270 ("horizontal") pairs are solved separately (`_FlipSystem`, the two as one
    batch of 2 B) and averaged."""
    M = rotations(psi_mrad, geo.front)  # (B, 2, 2)
    nb = len(spots_um)
    q = undistort_batch((spots_um - geo.centre_um) / 1000.0, D)
    d = q @ M[:, None, None]  # M^T q, (B, 2, 4, 4, 2)
    sgn = 1.0 if geo.front else -1.0
    s = geo.s_mount[:, FLIP_ORDER].reshape(2, 2, 2, 4, 3).transpose(1, 0, 2, 3, 4)
    # s: (pair, range, orientation, source, 3); below, pair-major batches of 2 B
    d = d[:, :, FLIP_ORDER].reshape(nb, 2, 2, 2, 4, 2).transpose(2, 0, 1, 3, 4, 5)
    c = sgn / (s[..., 2][:, None] - Pz[None, :, None, None, None])  # (pair, B, 2, 2, 4)
    c = c.reshape((2 * nb,) + c.shape[2:])
    rhs0 = (d / F[None, :, None, None, None, None]).reshape((2 * nb,) + d.shape[2:])
    s_xy = np.repeat(s[..., :2], nb, axis=0)  # (2 B, 2, 2, 4, 2)
    Rt = np.repeat(geo.Rt[FLIP_ORDER].reshape(2, 2, 2, 2), nb, axis=0)  # (2 B, 2, 2, 2)
    system, az = _FlipSystem(c, rhs0, s_xy, Rt), np.full(2 * nb, sgn)
    for _ in range(2):  # a_z depends weakly on a_xy: its second value is final
        x = system.solve(az / sgn)  # c scaled by a_z / a_z's start
        az = sgn * np.sqrt(np.clip(1 - x[:, 0] ** 2 - x[:, 1] ** 2, 0.0, None))
    v, hz = x[:nb], x[nb:]
    mean = (v + hz) / 2
    return {"axis_mrad": mean[:, :2] * 1e3, "pivot_xy_mm": mean[:, 2:4],
            "offset_xy_mm": mean[:, 4:6], "axis_se_mrad": np.abs(v[:, :2] - hz[:, :2]) / 2 * 1e3,
            "pivot_xy_se_mm": np.abs(v[:, 2:4] - hz[:, 2:4]) / 2, "axis_z": az[nb:]}


def solve_stages(apparatus: Apparatus, spots_um: np.ndarray, sensor_code: int, *,
                 distortion=None, passes: int = 2, first_pass=None) -> dict:
    """All four stages, twice (passes), on spots_um (B, 2, 4, 4, 2): constants (B, 9),
    block offset (B, 2) and each stage's values (one pass: without the perspective terms,
    a start for the other solvers). distortion(geometry, spots, pivot, psi) may
    replace stage 1 (the note's successive approximation): (D (B, 2), info). first_pass:
    the result of this function with passes=1 for one calibration close to all of the batch
    (its 64 numbers, which the batch holds moved by small steps): its pivot, psi, a_z and
    stage-1 solution stand for each element's own first pass, whose values enter only the
    second pass's perspective terms and starts; the second pass runs to convergence for
    every element. "state": the last pass's pivot, psi, a_z and stage-1 info."""
    geo = geometry(apparatus, sensor_code)

    def stage1(state):
        if distortion is not None:
            return distortion(geo, spots_um, state["pivot"], state["psi"])
        start = state["d_info"]  # the second pass starts from the first
        return distortion_from_rolls(
            geo, spots_um, pivot_mm=state["pivot"], psi_mrad=state["psi"],
            start=None if start is None else (start["e"], start["jacobian"]))

    state = {"pivot": None, "psi": None, "d_info": None,
             "axis_z": np.full(len(spots_um), 1.0 if geo.front else -1.0)}
    if first_pass is not None:
        state, passes = first_pass["state"], passes - 1
    for _ in range(passes):  # the second pass: D again, in perspective
        D, d_info = stage1(state)
        pivot = state["pivot"]
        U = corrected_pairs(spots_um, D)
        psi, psi_se = rotation_from_pairs(geo, spots_um, D, pivot_mm=pivot, U=U)
        lon = longitudinal_from_ranges(geo, spots_um, D, psi, axis_z=state["axis_z"],
                                       pivot_xy_mm=None if pivot is None else pivot[:, :2], U=U)
        tr = transverse_from_flips(geo, spots_um, D, psi, lon["F"], lon["Pz"])
        state = {"pivot": np.concatenate([tr["pivot_xy_mm"], lon["Pz"][:, None]], axis=1),
                 "psi": psi, "axis_z": tr["axis_z"], "d_info": d_info}
    constants = np.concatenate([state["pivot"], tr["axis_mrad"], lon["F"][:, None],
                                psi[:, None], D], axis=1)
    return {"constants": constants, "offset_xy_mm": tr["offset_xy_mm"], "d_info": d_info,
            "psi_se": psi_se, "longitudinal": lon, "transverse": tr, "state": state}
