"""What every fit checks: the data it is given make sense, and the camera it returns is one.

Order of calls: a solver's `fit_*` calls `check_data(apparatus, measurements)` first and
`check_result(result, apparatus)` on what it returns; each raises `FitRefusedError` (a
ValueError) naming the reason, so that nonsense is refused by name, never answered.

Given (LIMITS states each limit and why):
- every number of the apparatus finite and within LENGTH_LIMIT_MM of the origin; the two
  ranges distinct and ordered (far beyond near by MIN_RANGE_GAP_MM); the four sources
  spread (no two within MIN_SOURCE_GAP_MM);
- every spot finite or left out (NaN; an infinity is not "left out") and within
  SPOT_LIMIT_UM; at each range and orientation the measured spots spread (their rms
  distance from their mean at least MIN_SPOT_SPREAD_UM: the same point four times says
  nothing about the camera), and at least one spot measured at each range and orientation.
Returned:
- the nine constants and their sigmas finite;
- inside PHYSICAL: F in (F_MIN_MM, F_MAX_MM), the pivot within PIVOT_LIMIT_MM of the
  mount's origin, |D| below D_LIMIT, the axis inside the unit circle;
- the rms residual below RESIDUAL_LIMIT_UM (a model that misses its data by that much
  explains nothing);
- the condition number of the model at the result (`condition_number`: the nine-constant
  model's Jacobian over the used spots, with the block's offset, in the fits' smooth
  parameters, columns normalised) below CONDITION_LIMIT.
A good calibration is far inside every limit (condition ~25 on the note's apparatus). The
physical bounds are not the nominal range of a BCAM: that is the lab's verdict
(`virtual_bench.lab.verdict`), which FAILs a camera outside it. It fits nothing.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.sensors import sensor_for_code

from .projection import project, to_internal
from .result import FitResult

#: Any apparatus coordinate, mm: 100 m, beyond any optical table.
LENGTH_LIMIT_MM = 1e5
#: |x|, |y| of a spot, um: 100 mm, twenty times the largest sensor (the ICX424, 5.2 mm).
SPOT_LIMIT_UM = 1e5
#: far - near range, mm: closer ranges leave F and Pz undetermined (the note's are 1.3 m
#: apart; the condition number catches ranges merely too close).
MIN_RANGE_GAP_MM = 1.0
#: the distance of any two sources, mm (the note's block: 6 to 8 mm).
MIN_SOURCE_GAP_MM = 0.1
#: rms distance of a range-and-orientation's spots from their mean, um (the note's: ~500).
MIN_SPOT_SPREAD_UM = 1.0
#: the result's physical bounds (not a BCAM's nominal range: lab.verdict).
F_MIN_MM, F_MAX_MM = 1.0, 1000.0
PIVOT_LIMIT_MM = 1000.0
D_LIMIT = 0.5
#: rms of measured minus model, um: a thousand times a BCAM's spot noise (~0.1 um), above
#: what the seven-constant fit leaves of a camera with |D| = 0.05 (~50 um; random data:
#: ~1000 um).
RESIDUAL_LIMIT_UM = 100.0
#: A combination of the constants determined this many times worse than the best one is
#: not determined by the data (all-zero data: 3e6 to 4e8; a good calibration: ~25).
CONDITION_LIMIT = 1e5
LIMITS = {"apparatus": LENGTH_LIMIT_MM, "spots": SPOT_LIMIT_UM, "range gap": MIN_RANGE_GAP_MM,
          "source gap": MIN_SOURCE_GAP_MM, "spot spread": MIN_SPOT_SPREAD_UM,
          "F": (F_MIN_MM, F_MAX_MM), "pivot": PIVOT_LIMIT_MM, "|D|": D_LIMIT,
          "residual": RESIDUAL_LIMIT_UM,
          "condition": CONDITION_LIMIT}


class FitRefusedError(ValueError):
    """Data a fit cannot make sense of, or a result that is no camera; says which and why."""


def check_data(apparatus: Apparatus, measurements: Measurements, *, method: str = "fit") -> None:
    """Refuse data that cannot calibrate a camera (module docstring)."""
    numbers = apparatus.to_numbers()
    bad = np.flatnonzero(~np.isfinite(numbers) | (np.abs(numbers) > LENGTH_LIMIT_MM))
    if bad.size:
        raise FitRefusedError(f"{method}: apparatus number {bad[0] + 1} is "
                              f"{float(numbers[bad[0]])!r}: expected a finite number within "
                              f"{LENGTH_LIMIT_MM:g} mm")
    near, far = apparatus.ranges_z_mm
    if not far - near >= MIN_RANGE_GAP_MM:
        raise FitRefusedError(f"{method}: the ranges (global z) are {near:g} and {far:g} mm: "
                              f"expected the far one beyond the near one by at least "
                              f"{MIN_RANGE_GAP_MM:g} mm")
    xy = apparatus.sources_xy_mm
    gaps = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))[np.triu_indices(4, 1)]
    if gaps.min() < MIN_SOURCE_GAP_MM:
        raise FitRefusedError(f"{method}: two sources of the block are {gaps.min():.3g} mm "
                              f"apart: expected distinct sources (at least "
                              f"{MIN_SOURCE_GAP_MM:g} mm)")
    _check_spots(measurements.spots_um, method)


def _check_spots(spots: np.ndarray, method: str) -> None:
    """spots (2, 4, 4, 2) um: finite or NaN, within SPOT_LIMIT_UM, spread at each pose."""
    flat = spots.reshape(-1)
    bad = np.flatnonzero(np.isinf(flat) | (np.abs(np.nan_to_num(flat)) > SPOT_LIMIT_UM))
    if bad.size:
        raise FitRefusedError(f"{method}: spot number {bad[0] + 1} of 64 is {float(flat[bad[0]]):g}: "
                              f"expected a finite image position within {SPOT_LIMIT_UM:g} um "
                              "(NaN: left out)")
    lit = np.isfinite(spots).all(axis=-1)  # (2, 4, 4): all poses at once
    n = lit.sum(axis=-1)  # (2, 4)
    s = np.where(lit[..., None], spots, 0.0)
    mean = s.sum(axis=2) / np.maximum(n, 1)[..., None]  # (2, 4, 2)
    d2 = np.where(lit, np.sum((s - mean[:, :, None]) ** 2, axis=-1), 0.0)
    spread = np.sqrt(d2.sum(axis=-1) / np.maximum(n, 1))  # (2, 4) rms distance from the mean
    for r, k in zip(*np.nonzero((n == 0) | ((n > 1) & (spread < MIN_SPOT_SPREAD_UM)))):
        rname, deg = ("near", "far")[r], (0, 90, 180, 270)[k]  # the first, in pose order
        if n[r, k] == 0:
            raise FitRefusedError(f"{method}: no spot measured at the {rname} range in "
                                  f"orientation {deg}")
        raise FitRefusedError(f"{method}: the {n[r, k]} spots at the {rname} range in "
                              f"orientation {deg} lie within {spread[r, k]:.3g} um of their "
                              f"mean: expected the block's sources apart (at least "
                              f"{MIN_SPOT_SPREAD_UM:g} um rms)")


def condition_number(result: FitResult, apparatus: Apparatus) -> float:
    """The condition number of the nine-constant model at result's camera (module
    docstring): sqrt of the eigenvalue ratio of the column-normalised J^T J, J (2 n, 11)
    over the n used spots, the nine smooth parameters and the block's offset (x, y)."""
    cam = result.camera
    x = to_internal(cam)
    off = np.zeros(2) if result.block_offset_mm is None else np.asarray(result.block_offset_mm)
    s_m = apparatus.sources_mount(offset_xy_mm=off).reshape(-1, 3)  # (32, 3)
    centre = np.asarray(sensor_for_code(cam.sensor_code).centre_um)
    _, J, Js = project(x, s_m, front=cam.sensor_code > 0, centre_um=centre)
    Rt = np.stack([apparatus.T_global_mount(k).R.T for k in range(4)])  # (4, 3, 3)
    d_off = np.broadcast_to(Rt[None, :, None, :, :2], (2, 4, 4, 3, 2)).reshape(-1, 3, 2)
    J = np.concatenate([J, np.einsum("nij,njk->nik", Js, d_off)], axis=2)  # (32, 2, 11)
    used = np.isfinite(result.residuals_um).all(axis=-1).reshape(-1)
    A = J[used].reshape(-1, 11)
    norms = np.linalg.norm(A, axis=0)
    if not np.all(np.isfinite(A)) or np.any(norms == 0):
        return float("inf")
    w = np.linalg.eigvalsh((A / norms).T @ (A / norms))
    return float(np.sqrt(w[-1] / w[0])) if w[0] > 0 else float("inf")


def check_result(result: FitResult, apparatus: Apparatus) -> FitResult:
    """Refuse a result that is no camera (module docstring); returns it, its condition
    number added to its diagnostics."""
    m = result.method
    v, sigma = result.constants(), np.asarray(result.sigma, float)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(sigma))):
        raise FitRefusedError(f"{m}: the fit gave non-finite constants or sigmas: the data "
                              "do not determine a camera")
    F, D = v[5], float(np.hypot(*v[7:9]))
    why = []
    if not F_MIN_MM < F < F_MAX_MM:
        why.append(f"F = {F:.6g} mm outside ({F_MIN_MM:g}, {F_MAX_MM:g})")
    if np.linalg.norm(v[:3]) > PIVOT_LIMIT_MM:
        why.append(f"the pivot {np.linalg.norm(v[:3]):.6g} mm from the mount's origin "
                   f"(limit {PIVOT_LIMIT_MM:g})")
    if D >= D_LIMIT:
        why.append(f"|D| = {D:.4g} (limit {D_LIMIT:g})")
    if not result.rms_residual_um < RESIDUAL_LIMIT_UM:
        why.append(f"residuals {result.rms_residual_um:.4g} um rms (limit "
                   f"{RESIDUAL_LIMIT_UM:g})")
    if why:
        raise FitRefusedError(f"{m}: no physical camera: {'; '.join(why)}: the data do not "
                              "describe a BCAM on this apparatus")
    cond = condition_number(result, apparatus)
    if not cond < CONDITION_LIMIT:
        raise FitRefusedError(f"{m}: the data do not determine the constants: condition "
                              f"number {cond:.3g} of the model at the result (limit "
                              f"{CONDITION_LIMIT:g})")
    result.diagnostics["condition_number"] = cond
    return result
