"""The lab's main job, `bcam-lab calibrate`: a calibration with everything around it.

Order of calls: `run_job(bench, out_dir=..., seed=..., record=DeviceRecord(...))`, on a
Dask cluster (`lab.parallel`) whose workers render while this process writes, analyses
and reports (`lab.render_ahead`; by Dask's priorities, highest first):
1. the budget's flat-mirror renders (`lab.budget`, when the mirror figure is on: its
   bias row) fill the workers' first seconds, while here the set-up and truth are made;
2. the calibration itself (`lab.calibration.run_calibration`) runs here in out_dir,
   resumable, its images rendered ahead on the workers and written here as they come,
   Freiburg's sources observed there behind them; its files: bench.json, calibration.txt
   (apparatus and the 64 numbers in the field's format, with the record's device id, type
   and operator, which `bcam-lab fit` and the field's software read; also appended to
   `record.append_to`), cameras.txt (the seven-constant camera string for the field's
   software, and the nine constants), beside the calibration.json and constants.json of
   the run (`lab.results`);
3. once its images are taken and analysed, the repeat's images and the error budget go
   to the workers: the budget's clean data from the calibration's own renders (its
   images' light centroids and its Freiburg sources': nothing rendered again), then its
   draws (they need the measured spot noise), while here the Freiburg tests end and
4. repeatability (the note's Table 7), as the note did it: the calibration again in
   out_dir/repeat with the first one's CMM numbers, block positions and rotation bias,
   the camera, roll cage and block placed again, new noise;
5. the budget gathered, then job.json and report.md with its figures, drawn from the
   folder (`lab.report`).
`run_camera_job` runs steps 2 and 5 with any camera (no truth, no repeat, no budget).
Returns the `results.Job`; `job_json(job)` is what `--json` prints.
"""
from __future__ import annotations

import contextlib
import json
import os
import time

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_text_atomic
from virtual_bench.core.bench import Bench
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.core.placements import placement_sigmas
from virtual_bench.core.sensors import sensor_by_name

from .budget import budget_clean, clean_task, gather_budget, shots_rays, submit_budget
from .calibration import apparatus_spec, camera_options, run_calibration, session_header
from .parallel import dask_client, default_workers
from .plan import acquisition_plan
from .procedure import calibrate_with_camera, procedure_plan
from .render_ahead import REPEAT_PRIORITY, RenderAhead, camera_token
from .records import DeviceRecord, Resolved, database_text, login_name, write_database
from .report import write_report
from .stage_scan import stage_centres_mm
from .version import package_version
from .results import CalibrationRun, Job, load_job, save_job, save_run
from .session import Session

BUDGET_DRAWS = 16  # draws per error term: each row's RMS known to ~18 %
#: the budget's clean data from the images: a short task that the budget's analyses wait
#: for, ahead of the repeat's images (lab.render_ahead's priorities)
CLEAN_PRIORITY = 18


def _provenance(kind: str, seed: int, bench: Bench, camera: dict | None = None) -> str:
    """The comment of a database entry: what wrote it, how."""
    v = package_version()
    what = f"virtual calibration, seed {seed}, bench {bench['name']}" if kind == "simulated" \
        else f"{kind} camera {camera.get('id') if camera else ''}, seed {seed}"
    return f"written by bcam-lab {v}: {what}"


def cameras_text(run: CalibrationRun, device_id: str) -> str:
    """cameras.txt: the camera string for the field's software (the seven-constant fit),
    then each nine-constant result's constants, which no field camera string can hold."""
    fits = run.calibration.fits
    lines = ["# camera string for the field's software: the seven-constant fit (D = 0, the "
             "field's model) of the same data"]
    if "field" in fits:
        lines.append("field: " + fits["field"].camera.with_(id=device_id).to_string())
    lines.append("# the nine constants of each method (Px Py Pz mm, tx ty mrad, F mm, psi "
                 "mrad, Dx Dy x 1e-3); not camera strings: the field drops D")
    for m, f in fits.items():
        if m != "field":
            lines.append(f"{m}: " + " ".join(f"{x:.6f}" for x in nine.printed(f.constants())))
    lines += [f"{m}: refused: {why}" for m, why in run.calibration.refused.items()]
    return "\n".join(lines) + "\n"


def _write_outputs(out_dir: str, bench: Bench, seed: int, run: CalibrationRun,
                   resolved: Resolved, *, append_to: str | None = None,
                   kind: str = "simulated") -> None:
    """bench.json, calibration.txt (and the append), cameras.txt of a run."""
    write_text_atomic(os.path.join(out_dir, "bench.json"),
                      json.dumps({"seed": seed, "bench": bench.to_dict()}, indent=1) + "\n")
    text = database_text(run.calibration, resolved,
                         time_s=Session(out_dir).started_unix_s(),
                         provenance=_provenance(kind, seed, bench, run.camera))
    write_database(out_dir, text, append_to)
    write_text_atomic(os.path.join(out_dir, "cameras.txt"),
                      cameras_text(run, resolved.device_id))


def _prefetch_repeat(client, bench: Bench, model: ErrorModel, seed: int, kw: dict
                     ) -> RenderAhead:
    """The repeat's camera, its images submitted (behind the main calibration's): the
    repeat takes no stage scan, block images or granite bar."""
    b, _, options = camera_options(bench, model, seed + 1, spp=kw["spp"], tracer=kw["tracer"],
                                   source=kw["source"])
    camera = RenderAhead(client, b, options, priority=REPEAT_PRIORITY)
    camera.prefetch(procedure_plan(bench["source_block"]["source_ids"],
                                   stage_centres_mm=kw["stage_centres_mm"],
                                   rotation_given=True, block_given=True,
                                   noise_given=True))
    return camera


def _repeat(bench: Bench, main: CalibrationRun, out_dir: str, seed: int, kw: dict,
            resolved: Resolved, ahead: RenderAhead | None = None) -> dict:
    """The note's Table 7: the calibration again with the first's CMM numbers, block
    positions and rotation bias (camera, cage and block placed again, new noise); each
    method's second minus first (9,). ahead: its render-ahead camera (`_prefetch_repeat`)."""
    folder = os.path.join(out_dir, "repeat")
    again = run_calibration(bench, out_dir=folder, seed=seed + 1, freiburg=False,
                            repeat_of=main.calibration, ahead=ahead, **kw)
    _write_outputs(folder, bench, seed + 1, again, resolved)
    first, second = main.calibration.fits, again.calibration.fits
    return {m: (second[m].constants() - first[m].constants()).tolist()
            for m in first if m in second}


def _budget_plan(bench: Bench, centres_mm) -> list:
    """The budget's plan: the calibration's, with its stage centres (`lab.stage_scan`,
    found once per job: a second of tracing each time)."""
    return acquisition_plan(bench["source_block"]["source_ids"], stage_centres_mm=centres_mm)


def _start_flat(client, bench: Bench, model: ErrorModel, seed: int, kw: dict):
    """The flat mirrors' clean data submitted when the figure is on (the mirror figure's
    bias row; its reference alone, no draws), else None. Each shot is traced with the
    rays of the calibration's image of it (`lab.budget.shots_rays`, from the camera
    `run_calibration` will take them with): the two share their render noise, which
    cancels in the row (with rays of its own, it was the row's largest part)."""
    if not model.is_on("mirror_figure") or bench.has_flat_mirrors():
        return None
    plan = _budget_plan(bench, kw["stage_centres_mm"])
    bench_m, _, options = camera_options(bench, model, seed, spp=kw["spp"],
                                         tracer=kw["tracer"], source=kw["source"])
    rays = client.submit(shots_rays, (camera_token(bench_m, options), bench_m, options),
                         plan, pure=False)
    return client.submit(budget_clean, bench, model.switched(mirror_figure=False), plan,
                         seed=seed, spp=kw["spp"], tracer=kw["tracer"],
                         source=kw["source"], jacobian=False, rays=rays, pure=False)


def _submit_clean(client, bench: Bench, model: ErrorModel, seed: int, kw: dict, done: dict):
    """The budget's clean data as a task: from the calibration's own images (its
    sidecars' light centroids, its Freiburg sources' answers: nothing rendered again,
    `lab.budget.clean_task`) when it took every shot of the budget's plan (not so with
    the block calibration off), else rendered (`lab.budget.budget_clean`). done: what
    `run_calibration` gives its `behind`."""
    plan = _budget_plan(bench, kw["stage_centres_mm"])
    camera, session = done["camera"], done["session"]
    if not model.is_on("block_calibration") or not isinstance(camera, RenderAhead):
        return client.submit(budget_clean, bench, model, plan, seed=seed, spp=kw["spp"],
                             tracer=kw["tracer"], source=kw["source"], pure=False)
    light = {s.name: session.sidecar(s.name)["spots"][0]["centroid_um"] for s in plan}
    setup = done["setup"]
    return client.submit(clean_task, (camera.token, camera.bench, camera.options), plan,
                         sensor_code=sensor_by_name(bench["camera"]["sensor"]).code,
                         light_um=light, observed=done["freiburg"],
                         placements=setup.placements,
                         stage_scale_error=setup.stage_scale_error, pure=False,
                         priority=CLEAN_PRIORITY)


def _finish(out_dir: str, job: Job) -> Job:
    """Save the job and draw its report from the folder (as `bcam-lab report` does)."""
    save_job(out_dir, job)
    write_report(out_dir, load_job(out_dir))
    return job


def run_job(bench: Bench, *, out_dir: str, seed: int, resume: bool = False,
            budget: bool = True, repeat: bool = True, spp: int = 16, progress=None,
            tracer: str = "mitsuba", source: str = "model",
            record: DeviceRecord = DeviceRecord(), errors: ErrorModel | None = None,
            budget_draws: int = BUDGET_DRAWS, workers: int | None = None) -> Job:
    """The main job (module docstring). record: the database entries' device id,
    operator (default "bcam-lab", a virtual one), calibration type and sensor code.
    errors: the error model (default: the bench's). workers: the job's Dask workers, who
    render its images and run its budget (default: the cores)."""
    t_all = time.perf_counter()
    model = bench.error_model() if errors is None else errors
    resolved = record.check().resolve(bench["camera"]["sensor"],
                                      default_id=bench["camera"]["id"],
                                      default_operator="bcam-lab")
    kw = {"spp": spp, "progress": progress, "tracer": tracer, "source": source,
          "resume": resume, "sensor_code": resolved.sensor_code, "errors": model,
          "stage_centres_mm": stage_centres_mm(bench), "device_id": resolved.device_id}
    if resume:  # refused before the workers start, not after
        Session.check_resumable(out_dir, session_header(bench, model, seed=seed, spp=spp,
                                                        tracer=tracer, source=source))
    if tracer.startswith("mitsuba"):  # probed here once: the workers take its answer
        from scenes.mitsuba_optics import use_variant  # deferred: Mitsuba is optional
        use_variant()
    with contextlib.ExitStack() as stack:
        client = stack.enter_context(dask_client(workers=workers))
        flat = _start_flat(client, bench, model, seed, kw) if budget else None
        budget_tasks, ahead = {}, {}

        def behind(done):  # the main images taken and analysed: the repeat's images and
            # the budget's analyses queued, while the Freiburg tests go on here
            if repeat:
                ahead["repeat"] = _prefetch_repeat(client, bench, model, seed, kw)
            if budget:
                budget_tasks["started_s"] = time.perf_counter()
                clean = _submit_clean(client, bench, model, seed, kw, done)
                budget_tasks.update(submit_budget(
                    client, clean, model, noise=done["calibration"].spot_noise,
                    spec=apparatus_spec(model), seed=seed, draws=budget_draws,
                    parts=4 * (workers or default_workers())))  # short tasks: a tight end
        main = run_calibration(bench, out_dir=out_dir, seed=seed, client=client,
                               behind=behind, **kw)
        _write_outputs(out_dir, bench, seed, main, resolved, append_to=record.append_to)
        job = Job(seed, resolved.device_id, bench["name"], "simulated", main,
                  timings_s=dict(main.timings_s), images_taken=main.calibration.taken)
        if repeat:
            t1 = time.perf_counter()
            job.repeatability = _repeat(bench, main, out_dir, seed, kw, resolved,
                                        ahead.get("repeat"))
            job.timings_s["repeatability_s"] = time.perf_counter() - t1
        if budget:
            job.budget = gather_budget(client, budget_tasks, flat=flat)
            job.timings_s["error_budget_s"] = time.perf_counter() - budget_tasks["started_s"]
    job.timings_s["total_s"] = time.perf_counter() - t_all
    return _finish(out_dir, job)


def job_json(job: Job) -> dict:
    """The `--json` object: for each method the constants, sigma, truth and the Freiburg
    figures (freiburg_4m, freiburg_16m: sagitta_rms_urad, absolute_rms_urad); the field's
    camera string under "field"; the spots left out and the methods refused."""
    main = job.main
    v = main.calibration.verdict
    out = {"seed": job.seed, "camera_id": job.camera_id,
           "verdict": None if v is None else v.to_json(), "methods": {},
           "excluded_spots": main.calibration.excluded_spots,
           "refused_methods": main.calibration.refused}
    for m, js in main.methods_json().items():
        entry = {"constants": {k: js[k] for k in nine.JSON_KEYS},
                 "sigma": js["sigma"], "truth": main.truth}
        if "camera_string" in js:
            entry["camera_string"] = js["camera_string"]
        for name, test in (main.freiburg or {}).items():
            e = test.methods[m]
            entry[name] = {"sagitta_rms_urad": e.sagitta_rms_urad,
                           "absolute_rms_urad": e.absolute_rms_urad}
        out["methods"][m] = entry
    out["timings_s"] = job.timings_s
    return out


def run_camera_job(camera, kind: str, bench: Bench, *, out_dir: str, seed: int,
                   apparatus, resume: bool = False, positioner=None, progress=None,
                   record: DeviceRecord = DeviceRecord()) -> Job:
    """The procedure with any camera (a real one through LWDAQ, a replay): acquisition,
    block calibration, rotation bias, the solvers, the files and the report. There is no
    truth and no Freiburg test: those need the virtual bench. The stated uncertainties are
    the bench file's error model (its CMM, block calibration and placements: the default
    bench states the note's). record: the database
    entries' values (default: the camera's id, the user's login name as operator, the
    type of the images' sensor, front-facing); it is resolved against the images' sensor
    before the fits."""
    t0 = time.perf_counter()
    record.check()
    header = {"bench": bench.to_dict(), "seed": seed, "camera_kind": kind,
              "camera": camera.describe()}
    session = Session.open(out_dir, header, resume=resume)
    timings, resolved = {}, {}

    def code_of(sensor_name: str) -> int:
        resolved["r"] = record.resolve(sensor_name, default_id=camera.describe()["id"],
                                       default_operator=login_name())
        return resolved["r"].sensor_code
    model = bench.error_model()  # the set-up's stated errors: a real bench has them too
    cal = calibrate_with_camera(camera, session, apparatus,
                                nominal_xy_mm=apparatus.sources_xy_mm, progress=progress,
                                positioner=positioner, seed=seed, timings=timings,
                                spec=apparatus_spec(model),
                                placement_sigmas=placement_sigmas(model),
                                stage_centres_mm=stage_centres_mm(bench), sensor_code_of=code_of)
    r = resolved["r"]
    run = CalibrationRun(seed=seed, device_id=r.device_id, calibration=cal,
                         truth={"camera": None}, camera=camera.describe())
    save_run(out_dir, run)
    _write_outputs(out_dir, bench, seed, run, r, append_to=record.append_to, kind=kind)
    timings["total_s"] = time.perf_counter() - t0
    job = Job(seed, r.device_id, bench["name"], kind, run, timings_s=timings,
              images_taken=cal.taken)
    return _finish(out_dir, job)
