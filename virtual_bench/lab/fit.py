"""The solvers by name, and the tables and JSON of their results.

Order of calls: `run_method(name, apparatus, measurements, ...)` -> solvers.FitResult;
`result_json(result, device_id)` for `fit --json` and constants.json; `result_table(result)`
for the note-style table; `compare_table(analytic, global)` for the note's Table 6. A fit that refuses its data or
finds no physical camera raises `solvers.checks.FitRefusedError` naming the method and
why (`solvers.checks`). A new
solver goes in `solvers/` (named in `solvers.METHODS`) and is mapped here, in SOLVERS. It
computes no uncertainty beyond the solver's own (see `lab.uncertainty`).

Beside the nine-constant methods, `FIELD` ("field") is the joint fit with D fixed at 0:
the seven-constant camera of the field's software, fitted to the same data. Its camera
string is the one to give the field's software; a nine-constant result's D cannot be
written in a camera string the field reads (an 11-field string "with D" is silently cut to
its first nine by the field, and the nine-field string of a fit with D is a worse
seven-constant camera than this fit), so no nine-constant result is given a camera string.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus, Measurements

from solvers import METHODS
from solvers.analytic import fit_analytic
from solvers.checks import FitRefusedError
from solvers.global_fit import fit_global
from solvers.joint import fit_joint
from solvers.result import FitResult, MissingSpotsError

FIELD = "field"


def fit_field(apparatus: Apparatus, measurements: Measurements, **options) -> FitResult:
    """The seven-constant fit (D = 0), named FIELD."""
    res = fit_joint(apparatus, measurements, fit_distortion=False, **options)
    res.method = FIELD
    return res


SOLVERS = {**dict(zip(METHODS, (fit_analytic, fit_global, fit_joint))), FIELD: fit_field}
ALL_METHODS = (*METHODS, FIELD)


def run_method(method: str, apparatus: Apparatus, measurements: Measurements, *,
               sensor_code: int = 1, device_id: str = "BCAM", **options) -> FitResult:
    """Run one solver by name (options go to it). Raises ValueError listing the names."""
    if method not in SOLVERS:
        raise ValueError(f"unknown method {method!r}: expected one of {', '.join(SOLVERS)}")
    try:
        return SOLVERS[method](apparatus, measurements, sensor_code=sensor_code,
                               device_id=device_id, **options)
    except (FitRefusedError, MissingSpotsError) as e:
        text = str(e)
        raise type(e)(f"{method}:{text.split(':', 1)[1]}" if text.startswith("joint:")
                      else text) from None
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as e:  # mid-fit
        raise FitRefusedError(f"{method}: no camera fits these data ({e})") from None


def result_json(result: FitResult, device_id: str) -> dict:
    """The `fit --json` object of one result: its constants, sigma and residual; the
    camera string only for the seven-constant fit (FIELD), the field's model."""
    c = result.camera
    out = {"method": result.method, "device_id": device_id, **c.constants_json(),
           "sigma": nine.to_json(result.sigma), "rms_residual_um": result.rms_residual_um,
           "sensor_code": c.sensor_code}
    if result.method == FIELD:
        out["camera_string"] = c.with_(id=device_id).to_string()
    if result.method in ("joint", FIELD):
        out["n_rejected"] = len(result.rejected_spots)
        out["rejected_spots"] = list(result.rejected_spots)
    if result.block_offset_mm is not None:
        out["block_offset_mm"] = [float(v) for v in result.block_offset_mm]
    if result.observability is not None:
        out["observability"] = result.observability
    return out


def result_table(result: FitResult) -> str:
    """A table like the note's: for `global` every orientation row, else one row + sigma."""
    lines = [f"method: {result.method}   rms residual {result.rms_residual_um:.4f} um",
             nine.table_header()]
    rows = result.diagnostics.get("rows")
    if rows:
        lines += [nine.table_row(k, v) for k, v in rows.items()]
    else:
        lines.append(nine.table_row("constants", result.constants()))
    lines.append(nine.table_row("sigma", result.sigma))
    if result.method in ("joint", FIELD):
        lines.append(f"rejected spots: {len(result.rejected_spots)} {result.rejected_spots}")
    if result.block_offset_mm is not None:
        off = result.block_offset_mm
        lines.append(f"block offset: {off[0]:.4f} {off[1]:.4f} mm")
    if "appendix2_distortion" in result.diagnostics:
        lines.append("Appendix II D x 1e3 per orientation: " + "; ".join(
            f"{d[0] * 1e3:.4f} {d[1] * 1e3:.4f}"
            for d in result.diagnostics["appendix2_distortion"]))
    obs = result.observability
    if obs:
        lines.append(f"observability: condition {obs['condition_number']:.3g}; weakest: "
                     + "; ".join(w["combination"] for w in obs["weakest"]))
    return "\n".join(lines)


def compare_table(analytic: FitResult, global_: FitResult) -> str:
    """Analytic minus global for each constant (the note's Table 6)."""
    return "\n".join([nine.table_header(),
                      nine.table_row("analytic", analytic.constants()),
                      nine.table_row("global", global_.constants()),
                      nine.table_row("difference", analytic.constants() - global_.constants())])
