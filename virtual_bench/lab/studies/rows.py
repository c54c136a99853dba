"""The table's rows of one sweep point x seed x analysis: one row per method.

Order of calls: `rows_of(calibration, run, ...)` with the analysis's `results.Calibration`
(the run's own, or `studies.reanalysis.reanalyse`'s) and the session's run (its truth and,
for the run's own analysis, its Freiburg tests) -> [row dict]. Every row holds the point's
swept values, the seed, the analysis and method, the settings, and per constant (`NAMES`:
Px Py Pz mm, tx ty mrad, F mm, psi mrad, Dx Dy dimensionless) the fit, its stated sigma,
the truth, the bias (fit minus truth, `core.constants.difference`) and z (bias / sigma),
and pairs_c, the note's own error line (its Table 3: the global fit's |vertical -
horizontal| / 2; NaN for the other methods, which have no orientation rows);
the fit's rms residual, the Freiburg figures measured and predicted (the run's own
analysis only: the others have no Freiburg images; NaN there), and the field-minus-light
spot statistics of the session's images. Plain floats and strings only (JSON-ready).
"""
from __future__ import annotations

import math

import numpy as np

from virtual_bench.core import constants as nine

from ..accuracy import SETUP_NAMES as FREIBURG_SETUPS
from ..results import Calibration, CalibrationRun
FIGURES = ("sagitta_rms_urad", "absolute_rms_urad")


def constant_columns() -> list[str]:
    """The per-constant columns, in NAMES order: c, sigma_c, truth_c, bias_c, z_c."""
    return [f"{p}{c}" for c in nine.NAMES for p in ("", "sigma_", "truth_", "bias_", "z_")]


def pairs_columns() -> list[str]:
    """pairs_c per constant, in NAMES order: the global fit's |vertical - horizontal| / 2."""
    return [f"pairs_{c}" for c in nine.NAMES]


def freiburg_columns() -> list[str]:
    """freiburg_4m_sagitta_rms_urad, ..._predicted, for both setups and both figures."""
    return [f"{s}_{f}{p}" for s in FREIBURG_SETUPS for f in FIGURES for p in ("", "_predicted")]


def _f(x) -> float:
    return float("nan") if x is None else float(x)


def _freiburg(run: CalibrationRun, method: str, own: bool) -> dict:
    out = {c: float("nan") for c in freiburg_columns()}
    if not own or not run.freiburg:
        return out
    for s in FREIBURG_SETUPS:
        test = run.freiburg.get(s)
        if test is None or method not in test.methods:
            continue
        for f in FIGURES:
            out[f"{s}_{f}"] = _f(getattr(test.methods[method], f))
            out[f"{s}_{f}_predicted"] = _f(getattr(test.predicted[method], f))
    return out


def rows_of(cal: Calibration, run: CalibrationRun, *, point_index: int, point: dict,
            seed: int, analysis: str, own: bool, settings: dict, spot_stats: dict
            ) -> list[dict]:
    """The rows (module docstring) of one analysis; own: it is the run's own analysis
    (its Freiburg tests apply)."""
    truth = nine.from_json(run.truth["camera"], where="truth")
    model_error = run.truth.get("constants_truth", {}).get("model_error_rms_um")
    rows = []
    for method in sorted(cal.fits):
        f = cal.fits[method]
        v = f.constants()
        bias = nine.difference(v, truth)
        sigma = np.asarray(f.sigma, float)
        pairs = f.diagnostics.get("rows", {}).get("Error")  # the global fit's Table 3 rows
        row = {"point": point_index, **{k: point[k] for k in point}, "seed": int(seed),
               "analysis": analysis, "method": method}
        for i, c in enumerate(nine.NAMES):
            row[c] = float(v[i])
            row[f"sigma_{c}"] = float(sigma[i])
            row[f"truth_{c}"] = float(truth[i])
            row[f"bias_{c}"] = float(bias[i])
            row[f"z_{c}"] = float(bias[i] / sigma[i]) if sigma[i] > 0 else float("nan")
            row[f"pairs_{c}"] = float("nan") if pairs is None else float(pairs[i])
        row["rms_residual_um"] = float(f.rms_residual_um)
        row["n_rejected"] = len(f.rejected_spots)
        row["model_error_rms_um"] = _f(model_error)
        row.update(_freiburg(run, method, own))
        row.update(spot_stats)
        row.update({f"setting_{k}": v for k, v in settings.items()})
        rows.append({k: (float(x) if isinstance(x, float) and math.isnan(x) else x)
                     for k, x in row.items()})
    return rows
