"""The staged analytic solver of the note (sec. 4.3.1, with Appendix II).

Order of calls: `fit_analytic(apparatus, measurements)` -> FitResult. The stages live in
`solvers.analytic_stages` (each usable alone, on a batch of measurements): D from the
90-degree rolls (least squares, or the note's successive approximation with its 0.02 %
step, `d_method="successive"`), psi from the source pairs, F and Pz from the two ranges,
Px, Py, tx, ty from the flips with the block's offset. `distortion_appendix2` gives a
second D from one orientation and the relative sources (Appendix II).
Floor on exact data (benchmarks/solver_accuracy.py, 50 cameras like Table 5 in cages
tilted by 3 mrad): below 1e-5 mm or mrad for every constant (the transverse stage
neglects the block offset's small z component in each mount frame), below 1e-10 for D;
documented as 2e-5 and 1e-9. With d_method="successive" D's floor is the note's step.

Uncertainty: the solution is run on the 64 numbers and on each of them moved by 0.01 um,
as one batch, which gives its Jacobian with respect to its inputs (`jacobian_spots`; with
d_method="successive", the least-squares solution's: the note's steps have no derivative); the
covariance carries the spot noise through it (from the residuals unless the caller gives
the spot covariance: `solvers.linear`). uncertainty="scatter" gives instead each stage's
internal scatter, as the note's error lines do (from as few as two samples: indicative).
A spot left out (NaN) makes the staged solution impossible: `fit_analytic` refuses with
`MissingSpotsError` naming it.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from virtual_bench.core.apparatus import Apparatus, Measurements, predict_spots
from virtual_bench.core.camera import Camera, undistort

from . import linear
from .checks import check_data, check_result
from .analytic_stages import distortion_from_rolls, e_to_D, pair_vectors, solve_stages
from .result import FitResult, MissingSpotsError

SUCCESSIVE_STEP = 2e-4  # the note's 0.02 % step on each component of D
JACOBIAN_STEP_UM = 0.01
UNCERTAINTIES = ("propagate", "scatter")
D_METHODS = ("lsq", "successive")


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
    V = pair_vectors(spots_um[range_index, orientation]) / 1000.0  # (6, 2)
    s_m = apparatus.sources_mount()[range_index, orientation]
    S = np.linalg.norm(pair_vectors(s_m[:, :2]), axis=-1)  # (6,)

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


def _successive_stage(geo, spots, pivot, psi):
    """Stage 1 by the note's successive approximation, element by element: (D (B, 2), info)."""
    D, infos = [], []
    for b in range(len(spots)):
        pv = None if pivot is None else pivot[b:b + 1]
        ps = None if psi is None else psi[b:b + 1]
        _, info = distortion_from_rolls(geo, spots[b:b + 1], pivot_mm=pv, psi_mrad=ps)
        e = _successive(lambda x: info["fun"](x[None])[0], SUCCESSIVE_STEP / 2)
        D.append(e_to_D(e[None])[0])
        infos.append({**info, "e": e[None]})
    return np.array(D), {**infos[0], "successive": True}


def _d_sigma(d_info) -> np.ndarray:
    """The D stage's scatter (2,): cov(e) from its Jacobian and residuals, carried to D."""
    if d_info.get("successive"):
        cov_e = np.eye(2) * (SUCCESSIVE_STEP / 2) ** 2 / 12  # uniform over one step
    else:
        J, r = d_info["jacobian"][0], d_info["residuals"][0]
        cov_e = np.linalg.pinv(J.T @ J) * (r @ r) / max(r.size - 6, 1)
    e = d_info["e"][0]
    Je = np.empty((2, 2))
    for i in range(2):
        de = np.zeros(2)
        de[i] = 1e-7
        Je[:, i] = (e_to_D((e + de)[None])[0] - e_to_D((e - de)[None])[0]) / 2e-7
    return np.sqrt(np.abs(np.diag(Je @ cov_e @ Je.T)))


def _solution_and_jacobian(apparatus, spots, sensor_code) -> tuple[dict, np.ndarray]:
    """The stages' solution of the 64 numbers (`solve_stages`'s dict, batch of 1) and its
    (11, 64) Jacobian d(constants, block offset) / d(the 64 numbers): the second pass on
    the numbers and on each of them moved by JACOBIAN_STEP_UM, one batch of 65 that shares
    the first pass of the unmoved numbers (it moves the result by < 3e-5 of its sigma).
    Each moved solution's D is taken on the solution's branch: D and -D are one
    distortion, and the convention Dx >= 0 flips Dy's sign where Dx crosses 0, which a D
    near 0 does within a step (the derivative was then 2 |D| / step: at a true D of 0, 3
    fits in 100 stated a D sigma 62-79x the joint fit's, and the covariance predicted 5x
    the 4.4 m Freiburg sagitta measured; tests/test_solvers.py)."""
    first = solve_stages(apparatus, spots[None], sensor_code, passes=1)
    moved = spots[None] + np.eye(64).reshape(64, 2, 4, 4, 2) * JACOBIAN_STEP_UM
    out = solve_stages(apparatus, np.concatenate([spots[None], moved]), sensor_code,
                       first_pass=first)
    values = np.concatenate([out["constants"], out["offset_xy_mm"]], axis=1)  # (65, 11)
    flip = values[1:, 7:9] @ values[0, 7:9] < 0
    values[1:][flip, 7:9] *= -1  # each D on the solution's branch
    return _element(out, 0), ((values[1:] - values[0]) / JACOBIAN_STEP_UM).T


def _element(out: dict, i: int, n: int | None = None) -> dict:
    """`solve_stages`'s dict for batch element i alone (its arrays' leading axis kept)."""
    n = len(out["constants"]) if n is None else n
    return {k: _element(v, i, n) if isinstance(v, dict)
            else v[i:i + 1] if isinstance(v, np.ndarray) and v.ndim and len(v) == n else v
            for k, v in out.items()}


def _filled(apparatus: Apparatus, spots_um: np.ndarray) -> np.ndarray:
    """spots_um (2, 4, 4, 2) with each lone missing spot of a (range, orientation) set by
    the affine map (mount x, y -> image) of the other three sources."""
    spots = spots_um.copy()
    s_m = apparatus.sources_mount()[..., :2]  # (2, 4, 4, 2) mm
    for r in range(2):
        for k in range(4):
            bad = ~np.isfinite(spots[r, k]).all(axis=1)  # (4,)
            if bad.sum() == 1:
                A = np.c_[s_m[r, k][~bad], np.ones(3)]  # (3, 3): exact affine of three
                coef = np.linalg.lstsq(A, spots[r, k][~bad], rcond=None)[0]
                spots[r, k][bad] = np.r_[s_m[r, k][bad][0], 1.0] @ coef
    return spots


def start_camera(apparatus: Apparatus, measurements: Measurements, *,
                 sensor_code: int = 1) -> Camera:
    """A start for the other solvers: the stages' first pass (no perspective terms), within
    ~1e-3 of the solution. One missing spot of a (range, orientation) is filled in by the
    affine map of its three companions (a guess, only ever a start); with more missing (or
    if the stages fail) the nominal BCAM of the note."""
    spots = _filled(apparatus, measurements.spots_um)
    nominal = Camera([10.0, 17.0, -16.0], [0, 0], 154.0, 0.0, sensor_code=sensor_code)
    if not np.all(np.isfinite(spots)):
        return nominal
    try:
        c = solve_stages(apparatus, spots[None], sensor_code, passes=1)["constants"][0]
        return Camera.from_constants(c, sensor_code=sensor_code)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        return nominal


def fit_analytic(apparatus: Apparatus, measurements: Measurements, *, sensor_code: int = 1,
                 d_method: str = "lsq", uncertainty: str = "propagate",
                 appendix2: bool = False, device_id: str = "BCAM") -> FitResult:
    """The note's staged analytic calibration; see the module docstring.

    uncertainty: "propagate" (default: the spot noise through the solution's Jacobian) or
    "scatter" (each stage's internal scatter). appendix2: add Appendix II's D for each
    orientation to the diagnostics. Diagnostics also hold the Pz ratio estimate and each
    stage's magnifications. It needs all 64 numbers: a missing spot raises ValueError."""
    if uncertainty not in UNCERTAINTIES:
        raise ValueError(f"uncertainty must be one of {UNCERTAINTIES}, got {uncertainty!r}")
    if d_method not in D_METHODS:
        raise ValueError(f"d_method must be one of {D_METHODS}, got {d_method!r}")
    check_data(apparatus, measurements, method="analytic")
    spots = measurements.spots_um
    if measurements.missing():
        raise MissingSpotsError(f"analytic: the note's staged solution needs all 64 numbers "
                                f"(its flips and rolls pair every spot); missing: "
                                f"{', '.join(measurements.missing())}")
    jacobian = None
    if uncertainty == "propagate":  # with the least-squares D: the solution comes with it
        out0, jacobian = _solution_and_jacobian(apparatus, spots, sensor_code)
    if d_method == "successive" or jacobian is None:
        stage1 = _successive_stage if d_method == "successive" else None
        out0 = solve_stages(apparatus, spots[None], sensor_code, distortion=stage1)
    c0, offset = out0["constants"][0], out0["offset_xy_mm"][0]
    camera = Camera.from_constants(c0, sensor_code=sensor_code, id=device_id)
    residuals = spots - predict_spots(camera, apparatus, offset_xy_mm=offset)
    lon, tr = out0["longitudinal"], out0["transverse"]
    diag = {"Pz_ratio_mm": float(lon["Pz_ratio"][0]),
            "magnification": lon["magnification"][0].tolist(),
            "distortion_stage_rms_delta_um": float(np.sqrt(np.mean(
                out0["d_info"]["residuals"][0] ** 2))),
            "d_method": d_method}
    fit = FitResult("analytic", camera, np.zeros(9), residuals, block_offset_mm=offset.copy(),
                    diagnostics=diag)
    if uncertainty == "propagate":
        fit.jacobian_spots = jacobian  # with "successive", the least-squares solution's
        linear.set_covariance(fit, None)
    else:
        fit.sigma = np.array([*tr["pivot_xy_se_mm"][0], lon["Pz_se"][0], *tr["axis_se_mrad"][0],
                              lon["F_se"][0], out0["psi_se"][0], *_d_sigma(out0["d_info"])])
        diag["sigma_kind"] = "internal scatter of each stage"
    if appendix2:
        diag["appendix2_distortion"] = [
            distortion_appendix2(apparatus, spots, k, start=camera.distortion).tolist()
            for k in range(4)]
    return check_result(fit, apparatus)


__all__ = ["fit_analytic", "distortion_appendix2"]
