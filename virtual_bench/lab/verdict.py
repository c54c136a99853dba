"""The verdict on a calibration: checks with stated limits, each PASS, WARN or FAIL.

Order of calls: `judge(calibration, warnings=...)` -> `Verdict` (its `passed` is False when
any check FAILs); `verdict.to_json()` is what constants.json, `--json` and the report show;
`bcam-lab calibrate --strict` exits 3 on a FAIL. The checks, in order (LIMITS holds every
limit, with where it comes from):
- images: every data image of the plan measured (32 numbers x 2);
- residuals: each method's residual rms against the rms its error model explains;
- orientation pairs: the global fit's vertical (0/180) minus horizontal (90/270) solution
  against its own sigma;
- methods: analytic minus global against the note's Table 6 spread (D where measured);
- nominal range: each constant inside the range of a BCAM (`NOMINAL`);
- bounds: no data spot touching its image's analysis bounds;
- rejected spots: each spot the joint fit left out, named, with its image's warnings;
- apparatus: the block's offset and rotation found against what the note's bench allows.
It judges; it computes no constant.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core import constants as nine

from .note_figures import TABLE6_STD
from .plan import Shot
from .results import FAIL, PASS, WARN, Calibration, Check, Verdict
#: (warn above, fail above) of each check, and where it comes from.
LIMITS = {
    "residual_ratio": (1.5, 3.0, "a model that holds its data has ratio ~1 +- 0.1 (64 "
                                 "numbers); 3 is an error the model does not have"),
    "orientation_pairs_z": (3.0, 5.0, "|V - H| / sigma(V - H) of a Gaussian; 9 of them"),
    "methods_table6": (3.0, 6.0, "|analytic - global| in units of the note's Table 6 std"),
    "block_offset_mm": (2.0, 5.0, "the note: a small unknown transverse offset on a "
                                  "straightedge"),
    "block_rotation_mrad": (10.0, 20.0, "the note measured 3.6 mrad"),
}
#: The nominal range of each constant of a BCAM (the note's Tables 4-5, widened to what a
#: camera of this design can be): (low, high), `core.constants` order, |D| below NOMINAL_D.
NOMINAL = np.array([[0.0, 20.0], [10.0, 25.0], [-30.0, 0.0], [-10.0, 10.0], [-10.0, 10.0],
                    [140.0, 170.0], [-100.0, 100.0], [-0.05, 0.05], [-0.05, 0.05]])
NOMINAL_D = 0.05


def _graded(name: str, value: float, key: str, detail: str) -> Check:
    warn, fail, why = LIMITS[key]
    status = PASS if value <= warn else WARN if value <= fail else FAIL
    return Check(name, status, float(value), f"WARN > {warn:g}, FAIL > {fail:g}", detail)


def _images(cal: Calibration) -> list[Check]:
    data = [s for s in cal.plan if s.step == "data"]
    # measured, those left out of the fits for touching the bounds included (`_bounds`)
    ok = int(np.sum(np.all(np.isfinite(cal.raw_measurements().spots_um), axis=-1)))
    status = PASS if ok == len(data) == 32 else FAIL
    return [Check("images", status, float(ok), "all 32 data spots",
                  f"{ok} of {len(data)} data spots measured; {cal.taken} images taken in this "
                  f"run of {len(cal.plan)} planned")]


def _residuals(cal: Calibration) -> list[Check]:
    out = []
    for m, f in cal.fits.items():
        ratio = f.diagnostics.get("residual_ratio")
        if ratio is None or m == "field":  # D = 0 by design: its residuals hold D's signal
            continue
        exp = f.diagnostics["residual_rms_expected_um"]
        out.append(_graded(f"residuals {m}", ratio, "residual_ratio",
                           f"rms {f.rms_residual_um:.3f} um per coordinate against "
                           f"{exp:.3f} um that spot noise and apparatus explain"))
    return out


def _orientation_pairs(cal: Calibration, cov_numbers: np.ndarray | None) -> list[Check]:
    g = cal.fits.get("global")
    if g is None or g.rows_jacobian is None or cov_numbers is None:
        return []
    rows = np.array([g.diagnostics["rows"][k] for k in ("0", "90", "180", "270")])
    d = (rows[0] + rows[2] - rows[1] - rows[3]) / 2  # vertical minus horizontal
    J = (g.rows_jacobian[0] + g.rows_jacobian[2] - g.rows_jacobian[1] - g.rows_jacobian[3]) / 2
    s = np.sqrt(np.diag(J @ cov_numbers @ J.T))
    z = np.abs(d / s)[:7]  # D's rows are folded (Dx >= 0) and not Gaussian near 0
    k = int(np.argmax(z))
    return [_graded("orientation pairs", z[k], "orientation_pairs_z",
                    f"largest |V - H| / sigma: {nine.NAMES[k]} ({d[k]:+.4g} against sigma "
                    f"{s[k]:.3g})")]


def _methods(cal: Calibration) -> list[Check]:
    """|analytic - global| against the note's Table 6 spread; D's two rows only where both
    methods measure D (|D| above 3 of its sigma): at D near 0 its direction is undefined
    and the fold Dx >= 0 makes its components meaningless (as for the orientation pairs)."""
    if not {"analytic", "global"} <= set(cal.fits):
        return []
    a, g = cal.fits["analytic"], cal.fits["global"]
    d = np.abs(a.constants() - g.constants()) / TABLE6_STD
    measured = all(np.hypot(*f.constants()[7:]) > 3 * np.hypot(*f.sigma[7:]) for f in (a, g))
    if not measured:
        d = d[:7]
    k = int(np.argmax(d))
    return [_graded("methods", d[k], "methods_table6",
                    f"largest |analytic - global| / Table 6 std: {nine.NAMES[k]}"
                    + ("" if measured else " (D not compared: not above 3 sigma)"))]


def _nominal(cal: Calibration) -> list[Check]:
    out = []
    for m, f in cal.fits.items():
        v = f.constants()
        bad = [f"{nine.NAMES[i]} = {v[i] * nine.PRINT_SCALE[i]:.4g} outside "
               f"[{NOMINAL[i, 0] * nine.PRINT_SCALE[i]:g}, {NOMINAL[i, 1] * nine.PRINT_SCALE[i]:g}]"
               for i in range(9) if not NOMINAL[i, 0] <= v[i] <= NOMINAL[i, 1]]
        if np.hypot(*v[7:9]) > NOMINAL_D:
            bad.append(f"|D| = {np.hypot(*v[7:9]):.3g} above {NOMINAL_D:g}")
        out.append(Check(f"nominal range {m}", FAIL if bad else PASS, float(len(bad)),
                         "every constant inside a BCAM's nominal range",
                         "; ".join(bad) or "all nine inside"))
    return out


def _bounds(cal: Calibration, warnings: dict[str, list[str]]) -> list[Check]:
    touching = [s.name for s in cal.plan if s.step == "data"
                and (s.name in cal.excluded_spots
                     or any("bounds" in w for w in warnings.get(s.name, [])))]
    return [Check("bounds", WARN if touching else PASS, float(len(touching)),
                  "no data spot touching its analysis bounds",
                  ("touching, left out of every fit: " + ", ".join(touching)) if touching
                  else "none touches")]


def _rejected(cal: Calibration, warnings: dict[str, list[str]], plan: list[Shot]) -> list[Check]:
    j = cal.fits.get("joint")
    if j is None or not j.rejected_spots:
        return [Check("rejected spots", PASS, 0.0, "none left out unexplained",
                      "the joint fit used every spot")]
    out = []
    for name in j.rejected_spots:  # "far 180 deg source index 3"
        parts = name.split()
        r, o, idx = parts[0], int(parts[1]), int(parts[-1])
        shot = next((s for s in plan if s.step == "data" and s.range_name == r
                     and s.orientation_deg == o
                     and s.source_id == cal.apparatus.source_ids[idx]), None)
        why = "; ".join(warnings.get(shot.name, [])) if shot else ""
        out.append(Check("rejected spot", WARN, None, "explained by its image's warnings",
                         f"{name}: " + (f"its image warns: {why}" if why else
                                        "no warning on its image: unexplained")))
    return out


def _apparatus(cal: Calibration) -> list[Check]:
    j = cal.fits.get("joint")
    out = []
    if j is not None and j.block_offset_mm is not None:
        out.append(_graded("block offset", float(np.hypot(*j.block_offset_mm)), "block_offset_mm",
                           f"the joint fit's block offset {j.block_offset_mm[0]:+.3f} "
                           f"{j.block_offset_mm[1]:+.3f} mm from the apparatus file's sources"))
    out.append(_graded("block rotation", abs(cal.rotation_bias_mrad), "block_rotation_mrad",
                       f"rotation bias {cal.rotation_bias_mrad:+.3f} mrad"))
    return out


def _failed(cal: Calibration, failed: dict[str, str]) -> list[Check]:
    """A method without constants FAILs, but for the analytic one refusing because a data
    spot was left out for touching the bounds (WARN: expected, the bounds check names it)."""
    left_out = any(k.startswith("data_") for k in cal.excluded_spots)
    return [Check(f"method {m}", WARN if (m == "analytic" and left_out) else FAIL, None,
                  "every method gives constants", why) for m, why in failed.items()]


def judge(cal: Calibration, *, warnings: dict[str, list[str]] | None = None,
          failed: dict[str, str] | None = None, cov_numbers: np.ndarray | None = None
          ) -> Verdict:
    """Every check of the module docstring. warnings: {shot name: its image's warnings}
    (the session's sidecars); failed: {method: why} of the methods that gave no constants;
    cov_numbers: (64, 64) the numbers' covariance (spot noise and apparatus) that the
    orientation-pair check needs."""
    warnings = warnings or {}
    return Verdict(_images(cal) + _failed(cal, failed or {}) + _residuals(cal) + _orientation_pairs(cal, cov_numbers)
                   + _methods(cal) + _nominal(cal) + _bounds(cal, warnings)
                   + _rejected(cal, warnings, cal.plan) + _apparatus(cal))
