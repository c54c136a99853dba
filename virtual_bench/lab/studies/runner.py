"""One task of a sweep: one point x seed, on whichever process or Dask worker runs it.

Order of calls: `run_task(spec_json, point_index, seed, sessions_dir, analyses)`:
1. the point's bench and error model from the sweep's spec (`studies.spec`: the bench
   travels in the spec, so a worker needs only the installed lab);
2. its session, `sessions_dir/pNNN_sS/`: a finished one (constants.json) is loaded, an
   interrupted one resumed (no image taken again, `lab.session`), a new one calibrated
   (`lab.calibration.run_calibration`: renders, the run's own analysis, Freiburg);
3. each analysis asked for: the run's own (its spot source) as the run made it, any
   other re-analysed from the stored images (`studies.reanalysis`), no rendering;
4. the rows of each (`studies.rows`).
Returns {"rows": {analysis: [row]}, "timings_s": {...}}; the caller writes the rows.
Everything is seeded by (point, seed): which worker runs a task does not change it.
"""
from __future__ import annotations

import os
import time

from ..calibration import run_calibration
from ..results import CONSTANTS_FILE, load_run
from ..session import HEADER
from .reanalysis import reanalyse, run_spot_source, spot_differences
from .rows import rows_of
from .spec import SweepSpec, task_name


def session_dir(sessions_dir: str, point_index: int, seed: int) -> str:
    """The session folder of one point x seed."""
    return os.path.join(sessions_dir, task_name(point_index, seed))


def ensure_session(spec: SweepSpec, point_index: int, seed: int, folder: str) -> tuple:
    """(run, render_s) of the point x seed: loaded when finished, else calibrated (an
    interrupted session resumed)."""
    if os.path.exists(os.path.join(folder, CONSTANTS_FILE)):
        return load_run(folder), 0.0
    point = spec.points()[point_index]
    bench = spec.bench_of(point)
    t0 = time.perf_counter()
    run = run_calibration(bench, out_dir=folder, seed=seed, errors=spec.error_model(bench),
                          spp=spec.spp, resume=os.path.exists(os.path.join(folder, HEADER)),
                          freiburg=spec.freiburg, tracer=spec.tracer, source=spec.source,
                          diffraction=spec.diffraction)
    return run, time.perf_counter() - t0


def run_task(spec_json: dict, point_index: int, seed: int, sessions_dir: str,
             analyses: list[str]) -> dict:
    """The task (module docstring)."""
    spec = SweepSpec.from_json(spec_json)
    point = spec.points()[point_index]
    folder = session_dir(sessions_dir, point_index, seed)
    run, calibrate_s = ensure_session(spec, point_index, seed, folder)
    t0 = time.perf_counter()
    own = run_spot_source(folder)
    stats = spot_differences(folder, run.calibration.plan)
    rows = {}
    for analysis in analyses:
        cal = run.calibration if analysis == own else reanalyse(folder, analysis, run=run)
        rows[analysis] = rows_of(cal, run, point_index=point_index, point=point, seed=seed,
                                 analysis=analysis, own=analysis == own,
                                 settings=spec.settings(), spot_stats=stats)
    t = run.timings_s
    render_s = (t.get("setup_s", 0.0) + t.get("acquisition_s", 0.0)
                + t.get("freiburg_s", 0.0)) if calibrate_s else 0.0
    return {"rows": rows, "timings_s": {
        "calibrate_s": calibrate_s, "render_s": render_s,
        "run_analysis_s": calibrate_s - render_s if calibrate_s else 0.0,
        "reanalysis_s": time.perf_counter() - t0}}
