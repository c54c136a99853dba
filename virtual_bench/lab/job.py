"""The lab's main job, `bcam-lab calibrate`: a calibration with everything around it.

Order of calls: `run_job(bench, out_dir=..., seed=...)`:
1. the calibration itself (`lab.calibration.run_calibration`) in out_dir, resumable;
2. its files: bench.json, calibration.txt (apparatus and the 64 numbers in the field's
   format, which `bcam-lab fit` reads), cameras.txt (camera strings), beside the
   calibration.json and constants.json of the run (`lab.results`);
3. repeatability (the note's Table 7): the whole calibration again in out_dir/repeat with
   a remounted camera, a replaced block (a new offset) and new noise, applying the first
   calibration's rotation bias as the note did;
4. the error budget: one calibration per error source with only it on, in out_dir/budget;
5. job.json, then report.md with its figures, drawn from the folder (`lab.report`).
`run_camera_job` runs steps 1, 2 and 5 with any camera (no truth, no repeat, no budget).
Returns the `results.Job`; `job_json(job)` is what `--json` prints.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

from virtual_bench.core.atomic import write_text_atomic
from virtual_bench.core.bench import Bench
from virtual_bench.core.database import calibration_text

from .calibration import ErrorSources, run_calibration
from .procedure import calibrate_with_camera
from .report import write_report
from .results import CalibrationRun, Job, load_job, save_job, save_run
from .session import Session

BUDGET = ("spot_noise", "cmm", "block_calibration", "placement", "mirror_figure")


def _write_outputs(out_dir: str, bench: Bench, seed: int, run: CalibrationRun) -> None:
    """bench.json, calibration.txt and cameras.txt of a run."""
    cal = run.calibration
    write_text_atomic(os.path.join(out_dir, "bench.json"),
                      json.dumps({"seed": seed, "bench": bench.to_dict()}, indent=1) + "\n")
    write_text_atomic(os.path.join(out_dir, "calibration.txt"), calibration_text(
        cal.apparatus, cal.measurements, device_id=run.device_id,
        calibration_time=f"seed {seed}"))
    lines = [f"{m}: {f.camera.to_string()}    (with D: {f.camera.to_string(with_distortion=True)})"
             for m, f in cal.fits.items()]
    write_text_atomic(os.path.join(out_dir, "cameras.txt"), "\n".join(lines) + "\n")


def _repeat(bench: Bench, main: CalibrationRun, out_dir: str, seed: int, kw: dict) -> dict:
    """The note's Table 7: the calibration again (block moved, camera remounted, new
    noise, the first rotation bias applied); each method's second minus first (9,)."""
    rng = np.random.default_rng([seed, 7])
    moved = bench.with_values(source_block__offset_xy_mm=rng.normal(0, 0.3, 2).tolist())
    folder = os.path.join(out_dir, "repeat")
    again = run_calibration(moved, out_dir=folder, seed=seed + 1, freiburg=False,
                            rotation_bias_mrad=main.calibration.rotation_bias_mrad, **kw)
    _write_outputs(folder, moved, seed + 1, again)
    first, second = main.calibration.fits, again.calibration.fits
    return {m: (second[m].constants() - first[m].constants()).tolist() for m in first}


def _budget(bench: Bench, out_dir: str, seed: int, kw: dict) -> dict:
    """One calibration per error source with only it on (and one with none, one with all
    but the CMM): the joint fit's Freiburg figures of each."""
    out = {}
    cases = [(n or "none", ErrorSources.only(n)) for n in (None, *BUDGET)]
    cases.append(("all but cmm (ideal balls)", ErrorSources(cmm=False)))
    for label, errs in cases:
        folder = os.path.join(out_dir, "budget", "ideal_balls" if "(" in label
                              else label.split(" ")[0])
        r = run_calibration(bench, out_dir=folder, seed=seed, errors=errs, **kw)
        _write_outputs(folder, bench, seed, r)
        out[label] = {k: {"sagitta_rms_urad": v.methods["joint"].sagitta_rms_urad,
                          "absolute_rms_urad": v.methods["joint"].absolute_rms_urad}
                      for k, v in r.freiburg.items()}
    return out


def _finish(out_dir: str, job: Job) -> Job:
    """Save the job and draw its report from the folder (as `bcam-lab report` does)."""
    save_job(out_dir, job)
    write_report(out_dir, load_job(out_dir))
    return job


def run_job(bench: Bench, *, out_dir: str, seed: int, resume: bool = False,
            budget: bool = True, repeat: bool = True, spp: int = 16, progress=None,
            tracer: str = "mitsuba", source: str = "model") -> Job:
    """The main job (module docstring)."""
    t_all = time.perf_counter()
    kw = {"spp": spp, "progress": progress, "tracer": tracer, "source": source,
          "resume": resume}
    main = run_calibration(bench, out_dir=out_dir, seed=seed, **kw)
    _write_outputs(out_dir, bench, seed, main)
    job = Job(seed, bench["camera"]["id"], bench["name"], "simulated", main,
              timings_s=dict(main.timings_s))
    if repeat:
        t0 = time.perf_counter()
        job.repeatability = _repeat(bench, main, out_dir, seed, kw)
        job.timings_s["repeatability_s"] = time.perf_counter() - t0
    if budget:
        t0 = time.perf_counter()
        job.budget = _budget(bench, out_dir, seed, kw)
        job.timings_s["error_budget_s"] = time.perf_counter() - t0
    job.timings_s["total_s"] = time.perf_counter() - t_all
    return _finish(out_dir, job)


def job_json(job: Job) -> dict:
    """The `--json` object: for each method the constants, sigma, truth and the Freiburg
    figures (freiburg_4m, freiburg_16m: sagitta_rms_urad, absolute_rms_urad)."""
    main = job.main
    v = main.calibration.verdict
    out = {"seed": job.seed, "camera_id": job.camera_id,
           "verdict": None if v is None else v.to_json(), "methods": {}}
    for m, js in main.methods_json().items():
        entry = {"constants": {k: js[k] for k in ("pivot_mm", "axis_mrad", "ccd_to_pivot_mm",
                                                   "ccd_rotation_mrad", "distortion")},
                 "sigma": js["sigma"], "camera_string": js["camera_string"],
                 "truth": main.truth}
        for name, test in (main.freiburg or {}).items():
            e = test.methods[m]
            entry[name] = {"sagitta_rms_urad": e.sagitta_rms_urad,
                           "absolute_rms_urad": e.absolute_rms_urad}
        out["methods"][m] = entry
    out["timings_s"] = job.timings_s
    return out


def run_camera_job(camera, kind: str, bench: Bench, *, out_dir: str, seed: int,
                   apparatus, resume: bool = False, positioner=None, progress=None) -> Job:
    """The procedure with any camera (a real one through LWDAQ, a replay): acquisition,
    block calibration, rotation bias, the three solvers, the files and the report. There
    is no truth and no Freiburg test: those need the virtual bench."""
    t0 = time.perf_counter()
    header = {"bench": bench.to_dict(), "seed": seed, "camera_kind": kind,
              "camera": camera.describe()}
    session = Session.open(out_dir, header, resume=resume)
    timings = {}
    cal = calibrate_with_camera(camera, session, apparatus,
                                nominal_xy_mm=apparatus.sources_xy_mm, progress=progress,
                                positioner=positioner, seed=seed, timings=timings)
    run = CalibrationRun(seed=seed, device_id=camera.describe()["id"], calibration=cal,
                         truth={"camera": None}, camera=camera.describe())
    save_run(out_dir, run)
    _write_outputs(out_dir, bench, seed, run)
    timings["total_s"] = time.perf_counter() - t0
    job = Job(seed, camera.describe()["id"], bench["name"], kind, run, timings_s=timings)
    return _finish(out_dir, job)
