"""`bcam-lab calibrate --apparatus FILE`: one camera calibrated with the apparatus a lab
measured before (`bcam-lab calibrate-block`), from its data images alone.

Order of calls: `run_data_job(camera, kind, bench, out_dir=..., seed=...,
app_file=read_apparatus_file(FILE))`:
1. the camera: any camera adapter (through LWDAQ, the stand-in, a replay), or, with
   camera None, the virtual bench's (`virtual_camera`: the set-up's placements drawn from
   the seed as `lab.calibration.draw_setup` draws them, the true apparatus the bench's,
   the truth of its constants by `scenes.truth`);
2. the session (`lab.session`, resumable; its header holds the flow's settings and the
   file's apparatus, so that a resumed session is this calibration);
3. the calibration (`lab.camera_flow.calibrate_camera_data`): 8 images (four sources
   flashed together) or 32 (`one_at_a_time`), `exposures` of each, averaged; the
   apparatus's stated errors are the bench's error model's (CMM, block calibration,
   placements; `lab.calibration.apparatus_spec`) with the rotation's 1-sigma the file
   states;
4. the files, as the main job writes them: calibration.txt (the file's apparatus entry as
   it is there, and this camera's device entry paired with it; appended to
   `record.append_to`), cameras.txt, bench.json, flow.json (the images' plan),
   calibration.json, constants.json (with the truth on the virtual bench), job.json,
   report.md. No repeat, no budget, no Freiburg test: those are the main job's.
Returns the `results.Job`.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, replace

from virtual_bench.core.atomic import write_text_atomic
from virtual_bench.core.bench import Bench
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.core.placements import placement_sigmas

from hardware.simulated import SimulatedCamera

from .apparatus_file import ApparatusFile, camera_database_text
from .camera_acquire import stderr_lines
from .camera_flow import calibrate_camera_data
from .calibration import check_sensor_code, _truth, apparatus_spec, draw_setup
from .job import _finish, _provenance, cameras_text
from .plan import camera_plan
from .records import DeviceRecord, login_name, write_database
from .results import CalibrationRun, Job, save_run
from .session import Session

FLOW_FILE = "flow.json"


@dataclass(frozen=True)
class DataOptions:
    """How the camera's data is taken: four sources flashed together (8 images) or one at
    a time (32), and how many exposures of each image are averaged."""

    one_at_a_time: bool = False
    exposures: int = 1

    def to_json(self) -> dict:
        return {"one_at_a_time": self.one_at_a_time, "exposures": self.exposures}


def virtual_camera(bench: Bench, model: ErrorModel, seed: int, *, spp: int, tracer: str,
                   source: str) -> tuple[SimulatedCamera, dict, Bench]:
    """The virtual bench's camera for one calibration: (camera, truth, the bench as
    rendered): the set-up's placements drawn from seed as the main job draws them, the
    true apparatus the bench's, the truth (`lab.calibration`'s: the constants, the light's
    centroids, the placements)."""
    bench = bench if model.is_on("mirror_figure") else bench.with_flat_mirrors()
    setup = draw_setup(bench, model, seed)
    camera = SimulatedCamera(bench, seed=seed, spp=spp, apparatus=setup.apparatus,
                             placements=setup.placements, tracer=tracer, source=source)
    return camera, _truth(bench, camera.renderer, setup), bench


def _method_options(model: ErrorModel) -> dict | None:
    return {"analytic": {"d_method": "successive"}} if model.is_on("analytic_d_grid") else None


def check_type(record: DeviceRecord, app_file: ApparatusFile) -> DeviceRecord:
    """The record with the apparatus's calibration type (a device entry is paired with the
    apparatus of its own type); ValueError where --calibration-type names another."""
    want = app_file.calibration_type
    if record.calibration_type not in (None, want):
        raise ValueError(f"--calibration-type {record.calibration_type}: {app_file.path}'s "
                         f"apparatus_measurement is of calibration_type {want!r}, and a "
                         "device calibration pairs with the apparatus of its own type: "
                         "calibrate the block for that type, or leave the option out")
    return replace(record, calibration_type=want).check()


def run_data_job(camera, kind: str, bench: Bench, *, out_dir: str, seed: int,
                 app_file: ApparatusFile, options: DataOptions = DataOptions(),
                 resume: bool = False, positioner=None, record: DeviceRecord = DeviceRecord(),
                 errors: ErrorModel | None = None, spp: int = 16, tracer: str = "mitsuba",
                 source: str = "model", say=stderr_lines) -> Job:
    """The camera-only calibration job (module docstring). camera None: the virtual bench's
    (kind "simulated"; errors, spp, tracer and source as for `bcam-lab calibrate`)."""
    t_all = time.perf_counter()
    record = check_type(record, app_file)
    model = bench.error_model() if errors is None else errors
    truth: dict = {"camera": None}
    header = {"seed": seed, "camera_kind": kind,
              "camera_data": {**options.to_json(),
                              "apparatus": app_file.apparatus.to_numbers().tolist()}}
    resolved = {}
    if camera is None:
        camera, truth, bench = virtual_camera(bench, model, seed, spp=spp, tracer=tracer,
                                              source=source)
        truth["cmm_ball_errors_mm"] = (app_file.apparatus.balls_global
                                       - camera.renderer.apparatus.balls_global).tolist()
        header.update(errors=model.to_json(), spp=spp, tracer=tracer, source=source)
        resolved["r"] = record.resolve(bench["camera"]["sensor"],
                                       default_id=bench["camera"]["id"],
                                       default_operator="bcam-lab")
    header.update(bench=bench.to_dict(), camera=camera.describe())
    session = Session.open(out_dir, header, resume=resume)

    def code_of(sensor: str) -> int:
        if kind == "simulated":
            return check_sensor_code(sensor, resolved["r"].sensor_code)
        resolved["r"] = record.resolve(sensor, default_id=camera.describe()["id"],
                                       default_operator=login_name())
        return resolved["r"].sensor_code
    timings: dict = {}
    spec = replace(apparatus_spec(model), rotation_mrad=app_file.rotation_sigma_mrad or 0.0)
    cal = calibrate_camera_data(camera, session, app_file.apparatus,
                                rotation_sigma_mrad=app_file.rotation_sigma_mrad or 0.0,
                                one_at_a_time=options.one_at_a_time,
                                exposures=options.exposures, positioner=positioner,
                                spec=spec, placement_sigmas=placement_sigmas(model),
                                method_options=_method_options(model), seed=seed,
                                sensor_code_of=code_of, timings=timings, say=say)
    r = resolved["r"]
    run = CalibrationRun(seed=seed, device_id=r.device_id, calibration=cal, truth=truth,
                         errors=model.to_json() if kind == "simulated" else None,
                         spp=spp if kind == "simulated" else None,
                         camera=None if kind == "simulated" else camera.describe(),
                         timings_s=timings)
    save_run(out_dir, run)
    _write_files(out_dir, session, bench, seed, run, app_file, r, options, kind,
                 record.append_to)
    timings["total_s"] = time.perf_counter() - t_all
    job = Job(seed, r.device_id, bench["name"], kind, run, timings_s=timings,
              images_taken=cal.taken)
    return _finish(out_dir, job)


def _write_files(out_dir: str, session: Session, bench: Bench, seed: int,
                 run: CalibrationRun, app_file: ApparatusFile, r, options: DataOptions,
                 kind: str, append_to: str | None) -> None:
    """bench.json, flow.json, calibration.txt (and the append), cameras.txt."""
    cal = run.calibration
    plan = camera_plan(cal.apparatus.source_ids, one_at_a_time=options.one_at_a_time,
                       exposures=options.exposures)
    write_text_atomic(os.path.join(out_dir, "bench.json"),
                      json.dumps({"seed": seed, "bench": bench.to_dict()}, indent=1) + "\n")
    flow = {**options.to_json(), "apparatus_file": app_file.path,
            "apparatus_entry": app_file.entry.where(),
            "rotation_sigma_mrad": app_file.rotation_sigma_mrad,
            "images": [s.to_json() for s in plan]}
    write_text_atomic(os.path.join(out_dir, FLOW_FILE), json.dumps(flow, indent=1) + "\n")
    what = (f"the camera's data only ({len(plan)} images"
            + (", one source at a time" if options.one_at_a_time else ", sources flashed together")
            + (f", {options.exposures} exposures averaged" if options.exposures > 1 else "")
            + f") with the apparatus of {os.path.basename(app_file.path)}")
    text = camera_database_text(app_file, cal.raw_measurements(), device_id=r.device_id,
                                operator_name=r.operator_name,
                                time_s=session.started_unix_s(),
                                provenance=_provenance(kind, seed, bench, run.camera) + "; "
                                + what)
    write_database(out_dir, text, append_to)
    write_text_atomic(os.path.join(out_dir, "cameras.txt"), cameras_text(run, r.device_id))
