"""The staged analytic solver of the note (sec. 4.3.1, with Appendix II).

Order of the stages (each a function here, each usable alone):
  1. `distortion_from_rolls`: D from the 24 delta vectors of the near-range 90-degree
     orientation pairs, a proper least-squares solution (or the note's successive
     approximation with its 0.02 % step, `d_method="successive"`); no source positions used.
     `distortion_appendix2`: a second D from one orientation and the relative sources.
  2. `rotation_from_pairs`: psi from every source pair against the block's known orientation.
  3. `longitudinal_from_ranges`: F and Pz from the magnifications at the two ranges (eq. 1),
     and Pz again from the ratio of image sizes alone (the note's Pz ratio formula).
  4. `transverse_from_flips`: Px, Py, tx, ty from the 0/180 and 90/270 flips, with the
     block's transverse offset as an unknown of the same linear system.
Stages 2-4 run twice, the second time with the pivot of the first (perspective terms).
Floor on exact data (benchmarks/solver_accuracy.py, 50 cameras like Table 5 in cages
tilted by 3 mrad): below 1e-5 mm or mrad for every constant (the transverse stage
neglects the block offset's small z component in each mount frame), below 1e-10 for D;
documented as 2e-5 and 1e-9. With d_method="successive" D's floor is the note's step.
Uncertainties are the internal scatter of each stage (as the note's error lines are), not a
propagation of the spot noise: see `solvers.joint` for that. A spot left out (NaN) makes
the staged solution impossible: `fit_analytic` refuses with `MissingSpotsError` naming it.
"""
from __future__ import annotations

from itertools import combinations

import numpy as np
from scipy.optimize import least_squares

from virtual_bench.core.apparatus import Apparatus, Measurements, predict_spots
from virtual_bench.core.camera import Camera, ccd_rotation_matrix, undistort
from virtual_bench.core.sensors import sensor_for_code

from .result import FitResult, MissingSpotsError

PAIRS = tuple(combinations(range(4), 2))  # the six source pairs
SUCCESSIVE_STEP = 2e-4  # the note's 0.02 % step on each component of D


def _pair_vectors(p: np.ndarray) -> np.ndarray:
    """(..., 6, 2) vectors p[j] - p[i] over the six pairs of p: (..., 4, 2)."""
    return np.stack([p[..., j, :] - p[..., i, :] for i, j in PAIRS], axis=-2)


def _E_to_D(e: np.ndarray) -> np.ndarray:
    """D from the scale-free anisotropy e = E/(1 + h) of K = (1 + h) I + E."""
    r = float(np.hypot(*e))
    if r == 0:
        return np.zeros(2)
    h = r / (1 - r)
    phi = 0.5 * np.arctan2(e[1], e[0])
    return 2 * h * np.array([np.cos(phi), np.sin(phi)])


def _conjugate(e: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(I + E) B (I + E)^-1 with E = [[e1, e2], [e2, -e1]]."""
    K = np.array([[1 + e[0], e[1]], [e[1], 1 - e[0]]])
    return K @ B @ np.linalg.inv(K)


def _roll_maps(apparatus: Apparatus, front: bool) -> np.ndarray:
    """(4, 2, 2) B_k: image vectors of orientation k+1 ~ B_k @ those of orientation k."""
    M0 = ccd_rotation_matrix(0.0, front)
    out = np.empty((4, 2, 2))
    for k in range(4):
        R1, R2 = apparatus.T_global_mount(k).R, apparatus.T_global_mount((k + 1) % 4).R
        # a vector in the table's x-y plane (one range), seen in mount k, then mount k+1
        A = R2.T[:2, :2] @ np.linalg.inv(R1.T[:2, :2])
        out[k] = M0 @ A @ M0.T
    return out


def distortion_from_rolls(apparatus: Apparatus, spots_um: np.ndarray, *, front: bool,
                          d_method: str = "lsq", pivot_mm=None, psi_mrad: float = 0.0
                          ) -> tuple[np.ndarray, dict]:
    """Stage 1: D (2,) from the near-range 90-degree pairs; returns (D, info).

    Each pair k -> k+1 of orientations gives six vectors V1, V2; the model is
    V2 = s_k K B_k K^-1 V1 with a free scale s_k per pair (the pivot's range changes a
    little between orientations) and B_k the roll seen on the CCD, from the ball frames.
    The overall scale of K cancels, so only its anisotropy is fitted, and the expanding
    solution with Dx > 0 is returned. With pivot_mm and psi_mrad (a second pass), B_k is
    taken from the perspective tangents (s - P)_xy / u_z of the sources, and their small
    departure from a linear map is added back, which removes the tilt-squared floor.
    """
    if d_method not in ("lsq", "successive"):
        raise ValueError(f"d_method must be one of 'lsq', 'successive', got {d_method!r}")
    V = _pair_vectors(spots_um[0]) / 1000.0  # (4, 6, 2) mm
    B, extra = _roll_maps(apparatus, front), None
    if pivot_mm is not None:
        B, extra = _perspective_roll_maps(apparatus, front, pivot_mm, psi_mrad)

    def residual_for(e):
        K = np.array([[1 + e[0], e[1]], [e[1], 1 - e[0]]])
        Kinv = np.linalg.inv(K)
        res = []
        for k in range(4):
            T1 = V[k] @ Kinv.T  # undistorted, up to scale
            pred = T1 @ (K @ B[k]).T  # (6, 2)
            if extra is not None:
                MdT, Nk = extra[k]
                kappa = np.sum(T1 * MdT) / np.sum(MdT * MdT)
                pred = pred + kappa * Nk @ K.T
            obs = V[(k + 1) % 4]
            s = np.sum(pred * obs) / np.sum(pred * pred)  # best scale, closed form
            res.append((s * pred - obs).ravel())
        return np.concatenate(res) * 1000.0  # um

    if d_method == "lsq":
        sol = least_squares(residual_for, np.zeros(2), method="lm", x_scale=1e-3)
        e, r = sol.x, sol.fun
        dof = max(r.size - 6, 1)
        try:
            cov_e = np.linalg.inv(sol.jac.T @ sol.jac) * (r @ r) / dof
        except np.linalg.LinAlgError:
            cov_e = np.full((2, 2), np.inf)
    else:
        e = _successive(residual_for, SUCCESSIVE_STEP / 2)
        cov_e = np.eye(2) * (SUCCESSIVE_STEP / 2) ** 2 / 12  # uniform over one step
    D = _E_to_D(e)
    # propagate cov(e) -> cov(D) through the closed-form map
    Je = np.empty((2, 2))
    for i in range(2):
        de = np.zeros(2)
        de[i] = 1e-7
        Je[:, i] = (_E_to_D(e + de) - _E_to_D(e - de)) / 2e-7
    cov_D = Je @ cov_e @ Je.T
    rms = float(np.sqrt(np.mean(residual_for(e) ** 2)))
    return D, {"sigma": np.sqrt(np.abs(np.diag(cov_D))), "rms_delta_um": rms,
               "method": d_method}


def _perspective_roll_maps(apparatus, front, pivot_mm, psi_mrad):
    """B_k (4, 2, 2) and, per k, (M dt_k (6, 2), M N_k (6, 2)): the near-range tangent
    differences dt of orientation k, mapped to k+1 by the best linear A_k, and what A_k
    leaves over (N_k = dt_{k+1} - A_k dt_k), all turned onto the CCD by M."""
    M = ccd_rotation_matrix(psi_mrad * 1e-3, front)
    u = apparatus.sources_mount()[0] - np.asarray(pivot_mm)  # (4, 4, 3)
    dt = _pair_vectors(u[..., :2] / np.abs(u[..., 2:3]))  # (4, 6, 2)
    B, extra = np.empty((4, 2, 2)), []
    for k in range(4):
        d1, d2 = dt[k], dt[(k + 1) % 4]
        At = np.linalg.lstsq(d1, d2, rcond=None)[0]  # d2 ~ d1 @ At
        B[k] = M @ At.T @ M.T
        extra.append((d1 @ M.T, (d2 - d1 @ At) @ M.T))
    return B, extra


def _successive(fun, step: float) -> np.ndarray:
    """The note's successive approximation: move each component of e by +-step while the
    sum of squared deltas falls. Its precision is the step (the note's floor)."""
    e = np.zeros(2)
    best = np.sum(fun(e) ** 2)
    for _ in range(100000):
        moved = False
        for i in range(2):
            for sgn in (1.0, -1.0):
                trial = e.copy()
                trial[i] += sgn * step
                val = np.sum(fun(trial) ** 2)
                if val < best:
                    e, best, moved = trial, val, True
                    break
        if not moved:
            return e
    return e


def distortion_appendix2(apparatus: Apparatus, spots_um: np.ndarray, orientation: int, *,
                         range_index: int = 0, start=None) -> np.ndarray:
    """Appendix II: D (2,) from one orientation and the block's relative source positions.

    Fits m and D to |K^-1 V_ab| = m |S_ab| over the six pairs (the exact form of the note's
    eq. 11, whose first-order cos theta should read cos^2 theta). Dx >= 0 by convention.
    """
    V = _pair_vectors(spots_um[range_index, orientation]) / 1000.0  # (6, 2)
    s_m = apparatus.sources_mount()[range_index, orientation]
    S = np.linalg.norm(_pair_vectors(s_m[:, :2]), axis=-1)  # (6,)

    def res(x):
        m, D = x[0], x[1:]
        return (np.linalg.norm(undistort(V, D), axis=-1) - m * S) * 1e3

    m0 = np.sum(np.linalg.norm(V, axis=-1) * S) / np.sum(S * S)
    best = None
    starts = [start] if start is not None else ([1e-3, 0], [0, 1e-3], [7e-4, 7e-4],
                                                [7e-4, -7e-4])
    for d0 in starts:
        sol = least_squares(res, np.array([m0, *d0]), method="lm")
        if best is None or sol.cost < best.cost:
            best = sol
    D = best.x[1:]
    return -D if D[0] < 0 else D


def rotation_from_pairs(apparatus: Apparatus, spots_um: np.ndarray, D: np.ndarray, *,
                        front: bool, pivot_mm: np.ndarray | None = None
                        ) -> tuple[float, float]:
    """Stage 2: psi (mrad) and its standard error from all 48 source-pair angles.

    Compares each distortion-corrected image vector with the block's known vector, in
    the mount frame of its orientation. With pivot_mm, the source vectors are taken in
    perspective from that pivot; without it, from the source x, y alone.
    """
    U = undistort(_pair_vectors(spots_um) / 1000.0, D)  # (2, 4, 6, 2)
    U0 = -_pair_vectors(_tangent(apparatus, pivot_mm)) @ ccd_rotation_matrix(0.0, front).T
    ang = np.arctan2(U0[..., 1], U0[..., 0]) - np.arctan2(U[..., 1], U[..., 0])
    ang = (ang + np.pi) % (2 * np.pi) - np.pi
    zU, zU0 = U[..., 0] + 1j * U[..., 1], U0[..., 0] + 1j * U0[..., 1]
    psi = float(np.angle(np.sum(zU0 * np.conj(zU))))
    dev = (ang - psi + np.pi) % (2 * np.pi) - np.pi
    return psi * 1e3, float(np.std(dev, ddof=1) / np.sqrt(dev.size) * 1e3)


def _tangent(apparatus: Apparatus, pivot_mm) -> np.ndarray:
    """(2, 4, 4, 2) source x, y in each mount frame; with a pivot, the tangents
    (s - P)_xy / |u_z| instead, so that pair differences are taken in perspective."""
    s = apparatus.sources_mount()
    if pivot_mm is None:
        return s[..., :2]
    u = s - np.asarray(pivot_mm)
    return u[..., :2] / np.abs(u[..., 2:3])


def longitudinal_from_ranges(apparatus: Apparatus, spots_um: np.ndarray, D: np.ndarray,
                             psi_mrad: float, *, front: bool, axis_z: float = 1.0,
                             pivot_xy_mm=None) -> dict:
    """Stage 3: F, Pz (mm) by eq. 1 per orientation, their mean and standard error, and
    Pz from the ratio of image sizes (independent of the block calibration).

    With pivot_xy_mm (the second pass), eq. 1 is solved in perspective: the scale
    F a_z = U . (-M dt) / |dt|^2 with t = u_xy / u_z per source must agree at both ranges,
    which fixes Pz (secant iterations from the first-pass value).
    """
    M = ccd_rotation_matrix(psi_mrad * 1e-3, front)
    U = undistort(_pair_vectors(spots_um) / 1000.0, D)  # (2, 4, 6, 2)
    s = apparatus.sources_mount()
    S = _pair_vectors(s[..., :2])  # (2, 4, 6, 2)
    Sp = -S @ M.T  # expected image direction, unit magnification
    m = np.sum(U * Sp, axis=(-1, -2)) / np.sum(S * S, axis=(-1, -2))  # (2, 4)
    z = s[..., 2].mean(axis=-1)  # (2, 4) mount z of each range
    Fa = m[0] * m[1] * (z[1] - z[0]) / (m[0] - m[1])  # F a_z per orientation
    Pz = z[0] - Fa / m[0]
    if pivot_xy_mm is not None:
        Pz, Fa = _perspective_eq1(U, s, M, np.asarray(pivot_xy_mm), Pz)
    F = Fa / axis_z
    h = np.sqrt(np.sum(U * U, axis=(-1, -2)))  # image sizes (4,) per range
    rho = h[0] / h[1]
    Pz_ratio = (z[1] - z[0] * rho) / (1 - rho)
    se = lambda v: float(np.std(v, ddof=1) / np.sqrt(v.size))
    return {"F": float(F.mean()), "F_se": se(F), "Pz": float(Pz.mean()), "Pz_se": se(Pz),
            "Pz_ratio": float(Pz_ratio.mean()), "magnification": m,
            "F_per_orientation": F, "Pz_per_orientation": Pz}


def _perspective_eq1(U, s, M, pivot_xy, Pz0):
    """Per orientation, Pz where the perspective scales of the two ranges agree, and that
    scale F a_z. U: (2, 4, 6, 2) mm, s: (2, 4, 4, 3) mount mm, Pz0: (4,) start."""
    def scales(Pz):  # (2, 4) F a_z seen at each range for pivot z = Pz (per orientation)
        u = s.copy()
        u[..., :2] -= pivot_xy
        u[..., 2] -= Pz[None, :, None]
        dt = _pair_vectors(u[..., :2] / u[..., 2:3])
        return np.sum(U * (-dt @ M.T), axis=(-1, -2)) / np.sum(dt * dt, axis=(-1, -2))

    a, b = Pz0 - 0.5, Pz0 + 0.5
    ga, gb = (lambda f: f[0] - f[1])(scales(a)), (lambda f: f[0] - f[1])(scales(b))
    for _ in range(30):
        c = b - gb * (b - a) / np.where(gb != ga, gb - ga, 1.0)
        a, ga = b, gb
        b = c
        f = scales(b)
        gb = f[0] - f[1]
        if np.all(np.abs(b - a) < 1e-10):
            break
    return b, scales(b).mean(axis=0)


def transverse_from_flips(apparatus: Apparatus, spots_um: np.ndarray, D: np.ndarray,
                          psi_mrad: float, F: float, Pz: float, *, sensor_code: int) -> dict:
    """Stage 4: Px, Py (mm), tx, ty (mrad) and the block offset (mm) from each flip pair.

    Per spot, d / F = a_xy - a_z (s_xy + (R_k^T delta)_xy - P_xy) / u_z is linear in
    (a_xy, P_xy, delta) once F, Pz, psi and D are known; the 0/180 ("vertical") and
    90/270 ("horizontal") pairs are solved separately and averaged.
    """
    front = sensor_code > 0
    M = ccd_rotation_matrix(psi_mrad * 1e-3, front)
    centre = np.asarray(sensor_for_code(sensor_code).centre_um)
    s = apparatus.sources_mount()  # (2, 4, 4, 3)
    q = undistort((spots_um - centre) / 1000.0, D)
    d = q @ M  # M^T q, (2, 4, 4, 2)
    sgn = 1.0 if front else -1.0
    az = sgn
    sols = []
    for pair in ((0, 2), (1, 3)):
        kk = list(pair)
        c = az / (s[:, kk][..., 2] - Pz)  # (2, 2, 4) a_z / u_z per spot
        Rt = np.stack([apparatus.T_global_mount(k).R.T[:2, :2] for k in pair])  # (2, 2, 2)
        rhs0 = d[:, kk] / F  # (2, 2, 4, 2)
        for _ in range(3):  # a_z depends weakly on a_xy
            A = np.zeros((2, 2, 4, 2, 6))
            A[..., 0, 0] = A[..., 1, 1] = 1.0
            A[..., 0, 2] = A[..., 1, 3] = c
            A[..., 4:6] = -c[..., None, None] * Rt[None, :, None, :, :]
            rhs = rhs0 + c[..., None] * s[:, kk, :, :2]
            x = np.linalg.lstsq(A.reshape(-1, 6), rhs.reshape(-1), rcond=None)[0]
            az_new = sgn * np.sqrt(max(1 - x[0] ** 2 - x[1] ** 2, 0.0))
            c, az = c * az_new / az, az_new
        sols.append(x)
    v, hz = sols
    mean = (v + hz) / 2
    return {"axis_mrad": mean[:2] * 1e3, "pivot_xy_mm": mean[2:4], "offset_xy_mm": mean[4:6],
            "axis_se_mrad": np.abs(v[:2] - hz[:2]) / 2 * 1e3,
            "pivot_xy_se_mm": np.abs(v[2:4] - hz[2:4]) / 2,
            "vertical": v, "horizontal": hz, "axis_z": az}


def fit_analytic(apparatus: Apparatus, measurements: Measurements, *, sensor_code: int = 1,
                 d_method: str = "lsq", uncertainty: str = "propagate",
                 appendix2: bool = False, device_id: str = "BCAM") -> FitResult:
    """The note's staged analytic calibration; see the module docstring for the stages.

    uncertainty: "propagate" (default) carries the spot noise, estimated from the
    residuals, through the whole staged solution by finite differences (64 more solutions,
    ~0.2 s); "scatter" gives each stage's internal scatter as the note's error lines do
    (fast, but from as few as two samples, so only indicative). appendix2: add Appendix
    II's D for each orientation to the diagnostics. Diagnostics also hold each stage's
    values and the Pz ratio estimate; the result, the block offset found by the flips.
    """
    valid = ("propagate", "scatter")
    if uncertainty not in valid:
        raise ValueError(f"uncertainty must be one of {valid}, got {uncertainty!r}")
    if measurements.missing():
        raise MissingSpotsError(f"analytic: the note's staged solution needs all 64 numbers "
                                f"(its flips and rolls pair every spot); missing: "
                                f"{', '.join(measurements.missing())}")
    spots = measurements.spots_um
    camera, scatter, offset, diag = _stages(apparatus, spots, sensor_code, d_method)
    camera = camera.with_(id=device_id)
    residuals = spots - predict_spots(camera, apparatus, offset_xy_mm=offset)
    sigma, diag["sigma_kind"] = scatter, "internal scatter of each stage"
    sigma_spot = None
    if uncertainty == "propagate":
        sigma_spot = float(np.sqrt(np.sum(residuals**2) / (residuals.size - 11)))
        J = _input_jacobian(apparatus, spots, sensor_code, d_method, camera.constants())
        sigma = sigma_spot * np.sqrt(np.sum(J**2, axis=1))
        diag["sigma_kind"] = f"spot noise {sigma_spot:.4g} um (from residuals) propagated"
    if appendix2:
        diag["appendix2_distortion"] = [
            distortion_appendix2(apparatus, spots, k, start=camera.distortion).tolist()
            for k in range(4)]
    return FitResult("analytic", camera, sigma, residuals, spot_sigma_um=sigma_spot,
                     block_offset_mm=np.asarray(offset, float), diagnostics=diag)


def start_camera(apparatus: Apparatus, measurements: Measurements, *, sensor_code: int
                 ) -> Camera:
    """A start for the iterative fits: the staged solution, on spots where one missing spot
    of a (range, orientation) is filled in by the affine map of its three companions (a
    guess, only ever a start); a generic camera where that fails."""
    spots = measurements.spots_um.copy()
    s_m = apparatus.sources_mount()[..., :2]  # (2, 4, 4, 2) mm
    for r in range(2):
        for k in range(4):
            bad = ~np.isfinite(spots[r, k]).all(axis=1)  # (4,)
            if bad.sum() == 1:
                A = np.c_[s_m[r, k][~bad], np.ones(3)]  # (3, 3): exact affine of three
                coef = np.linalg.lstsq(A, spots[r, k][~bad], rcond=None)[0]
                spots[r, k][bad] = np.r_[s_m[r, k][bad][0], 1.0] @ coef
    try:
        return fit_analytic(apparatus, Measurements(spots), sensor_code=sensor_code,
                            uncertainty="scatter").camera
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        return Camera([10.0, 17.0, -16.0], [0, 0], 154.0, 0.0, sensor_code=sensor_code)


def _stages(apparatus, spots, sensor_code, d_method):
    """All four stages, twice: (camera, scatter sigma (9,), block offset (2,), diagnostics)."""
    front = sensor_code > 0
    D, d_info = distortion_from_rolls(apparatus, spots, front=front, d_method=d_method)
    pivot, axis_z = None, 1.0 if front else -1.0
    for npass in range(2):
        if npass:  # the second pass: D again, in perspective
            D, d_info = distortion_from_rolls(apparatus, spots, front=front,
                                              d_method=d_method, pivot_mm=pivot,
                                              psi_mrad=psi)
        psi, psi_se = rotation_from_pairs(apparatus, spots, D, front=front, pivot_mm=pivot)
        lon = longitudinal_from_ranges(apparatus, spots, D, psi, front=front,
                                       axis_z=axis_z,
                                       pivot_xy_mm=None if pivot is None else pivot[:2])
        tr = transverse_from_flips(apparatus, spots, D, psi, lon["F"], lon["Pz"],
                                   sensor_code=sensor_code)
        pivot = np.array([*tr["pivot_xy_mm"], lon["Pz"]])
        axis_z = tr["axis_z"]
    camera = Camera(pivot_mm=pivot, axis_mrad=tr["axis_mrad"], ccd_to_pivot_mm=lon["F"],
                    ccd_rotation_mrad=psi, distortion=D, sensor_code=sensor_code)
    scatter = np.array([*tr["pivot_xy_se_mm"], lon["Pz_se"], *tr["axis_se_mrad"],
                        lon["F_se"], psi_se, *d_info["sigma"]])
    diag = {"distortion_stage": d_info, "Pz_ratio_mm": lon["Pz_ratio"],
            "magnification": lon["magnification"].tolist()}
    return camera, scatter, tr["offset_xy_mm"], diag


def _input_jacobian(apparatus, spots, sensor_code, d_method, c0, h_um: float = 0.01):
    """(9, 64) d constants / d spot coordinates of the staged solution (forward steps)."""
    J = np.empty((9, spots.size))
    flat = spots.reshape(-1)
    for i in range(flat.size):
        p = flat.copy()
        p[i] += h_um
        cam = _stages(apparatus, p.reshape(spots.shape), sensor_code, d_method)[0]
        J[:, i] = (cam.constants() - c0) / h_um
    return J


__all__ = ["fit_analytic", "start_camera", "distortion_from_rolls", "distortion_appendix2",
           "rotation_from_pairs", "longitudinal_from_ranges", "transverse_from_flips"]
