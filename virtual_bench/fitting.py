"""Orchestration of the solvers: one name per method, tables and JSON of their results.

Order of calls: `run_method(name, apparatus, measurements, ...)` -> solvers.FitResult;
`result_json(result)` for `fit --json`; `result_table(result)` for the note-style table;
`compare_table(analytic, global)` for the note's Table 6. This module imports the
solvers; the core modules it sits beside do not.
"""
from __future__ import annotations

import numpy as np

from .apparatus import Apparatus, Measurements

METHODS = ("analytic", "global", "joint")


def run_method(method: str, apparatus: Apparatus, measurements: Measurements, *,
               sensor_code: int = 1, device_id: str = "BCAM", **options):
    """Run one solver by name (options go to it). Raises ValueError listing the names."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: expected one of {', '.join(METHODS)}")
    if method == "analytic":
        from solvers.analytic import fit_analytic as f
    elif method == "global":
        from solvers.global_fit import fit_global as f
    else:
        from solvers.joint import fit_joint as f
    return f(apparatus, measurements, sensor_code=sensor_code, device_id=device_id, **options)


def result_json(result, device_id: str) -> dict:
    """The `fit --json` object of one result."""
    c = result.camera
    out = {"method": result.method, "device_id": device_id, **c.constants(),
           "sigma": result.sigma_dict(), "rms_residual_um": result.rms_residual_um,
           "camera_string": c.to_string(), "sensor_code": c.sensor_code}
    for key in ("n_rejected", "rejected_spots", "block_offset_mm", "observability"):
        if key in result.diagnostics:
            out[key] = result.diagnostics[key]
    return out


def result_table(result) -> str:
    """A table like the note's: for `global` every orientation row, else one row + sigma."""
    from solvers.result import constants_table_header, constants_table_row
    lines = [f"method: {result.method}   rms residual {result.rms_residual_um:.4f} um",
             constants_table_header()]
    rows = result.diagnostics.get("rows")
    if rows:
        lines += [constants_table_row(k, np.array(v)) for k, v in rows.items()]
    else:
        lines.append(constants_table_row("constants", result.constants()))
    lines.append(constants_table_row("sigma", result.sigma))
    if "n_rejected" in result.diagnostics:
        lines.append(f"rejected spots: {result.diagnostics['n_rejected']} "
                     f"{result.diagnostics['rejected_spots']}")
    if "block_offset_mm" in result.diagnostics:
        off = result.diagnostics["block_offset_mm"]
        lines.append(f"block offset: {off[0]:.4f} {off[1]:.4f} mm")
    if "appendix2_distortion" in result.diagnostics:
        lines.append("Appendix II D x 1e3 per orientation: " + "; ".join(
            f"{d[0] * 1e3:.4f} {d[1] * 1e3:.4f}" for d in result.diagnostics["appendix2_distortion"]))
    obs = result.diagnostics.get("observability")
    if obs:
        lines.append(f"observability: condition {obs['condition_number']:.3g}; weakest: "
                     + "; ".join(w["combination"] for w in obs["weakest"]))
    return "\n".join(lines)


def compare_table(analytic, global_) -> str:
    """Analytic minus global for each constant (the note's Table 6)."""
    from solvers.result import constants_table_header, constants_table_row
    return "\n".join([constants_table_header(),
                      constants_table_row("analytic", analytic.constants()),
                      constants_table_row("global", global_.constants()),
                      constants_table_row("difference", analytic.constants()
                                          - global_.constants())])
