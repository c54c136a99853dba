"""The lab's main job, `bcam-lab calibrate`: a virtual calibration with everything around it.

Order of calls: `run_job(bench, out_dir=..., seed=...)`:
1. the calibration itself (`virtual_calibration.run_calibration`) in out_dir, resumable;
2. its files: bench.json, calibration.txt (apparatus and the 64 numbers in the field's
   format, which `bcam-lab fit` reads), constants.json, cameras.txt (camera strings);
3. repeatability (the note's Table 7): the whole calibration again in out_dir/repeat with
   a remounted camera, a replaced block (a new offset) and new noise, applying the first
   calibration's rotation bias as the note did;
4. the error budget: one calibration per error source with only it on, in out_dir/budget;
5. report.md with its figures.
Returns the job dict; `job_json(job)` is what `--json` prints.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

from .atomic import write_text_atomic
from .bench import Bench
from .calibration_db import calibration_text
from .fitting import METHODS, compare_table, result_json, result_table
from .report import write_report
from .virtual_calibration import ErrorSources, run_calibration

BUDGET = ("spot_noise", "cmm", "block_calibration", "placement", "mirror_figure")


def _tables(cal: dict) -> dict:
    """The note's Table 3 (global fit per orientation) and Table 6 (analytic - global)."""
    f = cal["fits"]
    return {"table3": result_table(f["global"]), "table6": compare_table(f["analytic"], f["global"])}


def _public(result: dict) -> dict:
    return {k: v for k, v in result.items() if not k.startswith("_")}


def _write_outputs(out_dir: str, bench: Bench, seed: int, result: dict) -> None:
    cal = result["_cal"]
    cid = bench["camera"]["id"]
    write_text_atomic(os.path.join(out_dir, "bench.json"),
                      json.dumps({"seed": seed, "bench": bench.to_dict()}, indent=1) + "\n")
    write_text_atomic(os.path.join(out_dir, "calibration.txt"), calibration_text(
        cal["apparatus"], cal["measurements"], device_id=cid, calibration_time=f"seed {seed}"))
    write_text_atomic(os.path.join(out_dir, "constants.json"),
                      json.dumps(_public(result), indent=1) + "\n")
    lines = [f"{m}: {f.camera.to_string()}    (with D: {f.camera.to_string(with_distortion=True)})"
             for m, f in cal["fits"].items()]
    write_text_atomic(os.path.join(out_dir, "cameras.txt"), "\n".join(lines) + "\n")


def run_job(bench: Bench, *, out_dir: str, seed: int, resume: bool = False,
            budget: bool = True, repeat: bool = True, spp: int = 16, progress=None,
            tracer: str = "mitsuba", source: str = "model") -> dict:
    """The main job (module docstring)."""
    t_all = time.perf_counter()
    kw = {"spp": spp, "progress": progress, "tracer": tracer, "source": source,
          "resume": resume}
    main = run_calibration(bench, out_dir=out_dir, seed=seed, **kw)
    _write_outputs(out_dir, bench, seed, main)
    timings = dict(main["timings_s"])
    job = {"seed": seed, "camera_id": bench["camera"]["id"], "bench_name": bench["name"],
           "methods": list(METHODS), "main": _public(main)}
    cal = main["_cal"]
    job["tables"] = _tables(cal)
    joint = cal["fits"]["joint"]
    job["spots_um"] = cal["measurements"].spots_um
    job["residuals_um"] = joint.residuals_um
    from .session import Session
    img, _ = Session(out_dir).load(cal["plan"][-32].name)
    t, l, b, r = img.bounds
    job["spot_image"] = img.pixels[t:b + 1, l:r + 1]
    if repeat:
        t0 = time.perf_counter()
        rng = np.random.default_rng([seed, 7])
        moved = bench.with_values(source_block__offset_xy_mm=rng.normal(0, 0.3, 2).tolist())
        again = run_calibration(moved, out_dir=os.path.join(out_dir, "repeat"), seed=seed + 1,
                                freiburg=False, rotation_bias_mrad=main["rotation_bias_mrad"],
                                **kw)
        _write_outputs(os.path.join(out_dir, "repeat"), moved, seed + 1, again)
        from .report import _vec
        job["repeatability"] = {m: (_vec(again["methods"][m]) - _vec(main["methods"][m])).tolist()
                                for m in METHODS}
        timings["repeatability_s"] = time.perf_counter() - t0
    if budget:
        t0 = time.perf_counter()
        job["budget"] = {}
        cases = [(n or "none", ErrorSources.only(n)) for n in (None, *BUDGET)]
        cases.append(("all but cmm (ideal balls)", ErrorSources(cmm=False)))
        for label, errs in cases:
            folder = os.path.join(out_dir, "budget", label.split(" ")[0] if "(" not in label
                                  else "ideal_balls")
            r = run_calibration(bench, out_dir=folder, seed=seed, errors=errs, **kw)
            _write_outputs(folder, bench, seed, r)
            job["budget"][label] = {k: {"sagitta_rms_urad": v["joint"]["sagitta_rms_urad"],
                                                 "absolute_rms_urad": v["joint"]["absolute_rms_urad"]}
                                             for k, v in r["freiburg"].items()}
        timings["error_budget_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    job["timings_s"] = timings
    write_report(out_dir, job)
    return job


def job_json(job: dict) -> dict:
    """The `--json` object: for each method the constants, sigma, truth and the Freiburg
    figures (freiburg_4m, freiburg_16m: sagitta_rms_urad, absolute_rms_urad)."""
    main = job["main"]
    out = {"seed": job["seed"], "camera_id": job["camera_id"], "methods": {}}
    for m, js in main["methods"].items():
        entry = {"constants": {k: js[k] for k in ("pivot_mm", "axis_mrad", "ccd_to_pivot_mm",
                                                   "ccd_rotation_mrad", "distortion")},
                 "sigma": js["sigma"], "camera_string": js["camera_string"],
                 "truth": main["truth"]}
        for name, d in (main.get("freiburg") or {}).items():
            entry[name] = {k: d[m][k] for k in ("sagitta_rms_urad", "absolute_rms_urad")}
        out["methods"][m] = entry
    out["timings_s"] = job["timings_s"]
    return out


def run_camera_job(camera, kind: str, bench: Bench, *, out_dir: str, seed: int,
                   apparatus, resume: bool = False, positioner=None, progress=None) -> dict:
    """The procedure with any camera (a real one through LWDAQ, a replay): acquisition,
    block calibration, rotation bias, the three solvers, the files and the report. There
    is no truth and no Freiburg test: those need the virtual bench."""
    from .session import Session
    from .virtual_calibration import calibrate_with_camera
    t0 = time.perf_counter()
    header = {"bench": bench.to_dict(), "seed": seed, "camera_kind": kind,
              "camera": camera.describe()}
    session = Session.open(out_dir, header, resume=resume)
    timings = {}
    cal = calibrate_with_camera(camera, session, apparatus,
                                nominal_xy_mm=apparatus.sources_xy_mm, progress=progress,
                                positioner=positioner, timings=timings)
    result = {"seed": seed, "camera": camera.describe(), "truth": {"camera": None},
              "magnifications": cal["magnifications"], "block_xy_mm": cal["block_xy_mm"].tolist(),
              "rotation_bias_mrad": cal["rotation_bias_mrad"],
              "rotation_bias_sigma_mrad": cal["rotation_bias_sigma_mrad"],
              "images_taken": cal["taken"],
              "methods": {m: result_json(f, camera.describe()["id"]) for m, f in cal["fits"].items()},
              "_cal": cal}
    _write_outputs(out_dir, bench, seed, result)
    timings["total_s"] = time.perf_counter() - t0
    job = {"seed": seed, "camera_id": camera.describe()["id"], "bench_name": bench["name"],
           "methods": list(METHODS), "main": _public(result), "timings_s": timings,
           "kind": kind, "tables": _tables(cal),
           "spots_um": cal["measurements"].spots_um,
           "residuals_um": cal["fits"]["joint"].residuals_um}
    write_report(out_dir, job)
    return job
