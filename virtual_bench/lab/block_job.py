"""`bcam-lab calibrate-block`: the source block calibrated once, on its own, and written as
the apparatus measurement every camera calibration after it takes.

Order of calls: `run_block_job(camera, kind, bench, out_dir=..., seed=...)`:
1. the note's procedure with one camera (4.1: the stage scan at 0 and 90 degrees, the
   block's four sources, the granite bar; 4.2: the 32 data images the rotation bias needs,
   since the bar's track is compared with what a calibrated camera predicts), through
   `lab.calibration.run_calibration` on the virtual bench (its CMM measurement, set-up and
   truth drawn from the seed; no Freiburg test) or `lab.job.run_camera_job` with any other
   camera (the balls and ranges of `apparatus_cmm`, a CMM's file): the session holds that
   camera's whole calibration (images, calibration.txt, report.md), a by-product;
2. the rotation's 1-sigma (`rotation_sigma_mrad`): the granite track's scatter and the
   data's, carried through the bias method's derivatives (`lab.rotation`), first order;
3. `apparatus.txt`: the apparatus measurement alone in the field's format
   (`lab.apparatus_file.block_entry_text`: the CMM's balls, the ranges, the calibrated
   sources, the rotation; the rotation's sigma in its comment), appended to
   `record.append_to` where given (the camera's own device entry is not: it is the
   block's tool here); `block.json`: the same with the magnifications, the sigmas and, on
   the virtual bench, the truth and the found minus the true source positions.
Returns (the block camera's `results.Job`, `BlockResult`).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.atomic import write_text_atomic
from virtual_bench.core.bench import Bench
from virtual_bench.core.database import append_entries
from virtual_bench.core.error_model import ErrorModel

from .apparatus_file import block_entry_text
from .calibration import run_calibration
from .job import _finish, _provenance, _write_outputs, run_camera_job
from .measure import for_fits
from .records import DeviceRecord, login_name
from .results import Calibration, Job
from .rotation import rotation_bias
from .session import Session
from .stage_scan import stage_centres_mm

APPARATUS_FILE, BLOCK_FILE = "apparatus.txt", "block.json"


@dataclass(frozen=True)
class BlockResult:
    """The block's calibration: the apparatus written (CMM balls, ranges, calibrated
    sources, rotation), the rotation's 1-sigma, apparatus.txt's text and block.json."""

    apparatus: Apparatus
    rotation_sigma_mrad: float
    text: str
    summary: dict


def rotation_sigma_mrad(cal: Calibration) -> float:
    """The rotation bias's 1-sigma (mrad): the granite spots' scatter and the 64 data
    numbers' covariance (spot noise, stated apparatus and placement errors) through the
    bias method's derivatives (`lab.rotation.rotation_bias`), first order."""
    spots = for_fits(cal.spots, cal.excluded_spots)
    code = cal.fits["joint"].camera.sensor_code
    rb = rotation_bias(spots, cal.plan, cal.apparatus, cal.block_xy_mm, cal.measurements, code)
    far = np.asarray(cal.spot_noise.sigma_um)[1]  # (x, y) um: the granite bar's range
    var = float(np.sum((rb.d_rho_d_track * far[None, :]) ** 2))
    cov = np.diag(cal.spot_noise.per_number().reshape(-1) ** 2)
    if cal.numbers_covariance is not None:
        cov = cov + cal.numbers_covariance
    d = np.nan_to_num(rb.d_rho_d_data)
    return float(np.sqrt(var + d @ cov @ d))


def _truth_summary(cal: Calibration, truth: dict) -> dict:
    """The block's truth beside what was found: the sources as the apparatus places them
    (its rotation applied) against the light's true centroids at the near range as the
    block was placed there (turned by its true rotation and placement), about their
    centroids (the offset is the fits')."""
    want = np.asarray(truth["sources_xy_true_mm"], float)
    found = cal.apparatus.sources_global()[0, :, :2]
    d = (found - found.mean(0)) - (want - want.mean(0))
    return {"sources_xy_true_mm": want.tolist(),
            "rotation_true_mrad": float(truth["block_rotation_mrad"]),
            "placed_minus_true_um": (d * 1e3).tolist(),
            "placed_minus_true_rms_um": float(np.sqrt(np.mean(d ** 2)) * 1e3)}


def _write(out_dir: str, cal: Calibration, sigma: float, resolved, time_s: int,
           provenance: str, truth: dict | None, append_to: str | None) -> BlockResult:
    text = block_entry_text(cal.apparatus, calibration_type=resolved.calibration_type,
                            time_s=time_s, operator_name=resolved.operator_name,
                            rotation_sigma_mrad=sigma, provenance=provenance)
    summary = {"apparatus_file": APPARATUS_FILE, "calibration_type": resolved.calibration_type,
               "measurement_time": int(time_s), "block_camera": resolved.device_id,
               "source_ids": list(cal.apparatus.source_ids),
               "sources_xy_mm": np.asarray(cal.block_xy_mm).tolist(),
               "rotation_mrad": cal.rotation_bias_mrad, "rotation_sigma_mrad": sigma,
               "rotation_track_sigma_mrad": cal.rotation_bias_sigma_mrad,
               "granite_track_mrad": cal.granite_track_mrad,
               "magnifications": None if cal.magnifications is None
               else cal.magnifications.to_json(),
               "images": len(cal.plan), "verdict": cal.verdict.to_json()}
    if truth and truth.get("sources_xy_true_mm") is not None:
        summary["truth"] = _truth_summary(cal, truth)
    write_text_atomic(os.path.join(out_dir, APPARATUS_FILE), text)
    write_text_atomic(os.path.join(out_dir, BLOCK_FILE), json.dumps(summary, indent=1) + "\n")
    if append_to:
        append_entries(append_to, text)
    return BlockResult(cal.apparatus, sigma, text, summary)


def run_block_job(camera, kind: str, bench: Bench, *, out_dir: str, seed: int,
                  apparatus_cmm: Apparatus | None = None, resume: bool = False,
                  positioner=None, progress=None, record: DeviceRecord = DeviceRecord(),
                  spp: int = 16, tracer: str = "mitsuba", source: str = "model",
                  errors: ErrorModel | None = None) -> tuple[Job, BlockResult]:
    """The block's calibration (module docstring). camera: None for the virtual bench's
    (kind "simulated", drawn from bench and seed), else any camera adapter with
    apparatus_cmm (the CMM's balls and ranges; its sources are the nominal ones the block
    calibration starts from). record: the entries' type and operator (its device id
    names the block's camera); its append_to receives the apparatus entry only."""
    record = record.check()
    inner = replace(record, append_to=None)
    if camera is None:
        model = bench.error_model() if errors is None else errors
        resolved = inner.resolve(bench["camera"]["sensor"], default_id=bench["camera"]["id"],
                                 default_operator="bcam-lab")
        run = run_calibration(bench, out_dir=out_dir, seed=seed, errors=model, spp=spp,
                              resume=resume, freiburg=False, tracer=tracer, source=source,
                              progress=progress, sensor_code=resolved.sensor_code,
                              stage_centres_mm=stage_centres_mm(bench),
                              device_id=resolved.device_id)
        _write_outputs(out_dir, bench, seed, run, resolved)
        job = _finish(out_dir, Job(seed, resolved.device_id, bench["name"], "simulated", run,
                                   timings_s=dict(run.timings_s),
                                   images_taken=run.calibration.taken))
        truth = run.truth
    else:
        job = run_camera_job(camera, kind, bench, out_dir=out_dir, seed=seed,
                             apparatus=apparatus_cmm, resume=resume, positioner=positioner,
                             progress=progress, record=inner)
        run = job.main
        resolved = inner.resolve(run.camera.get("sensor") or bench["camera"]["sensor"],
                                 default_id=run.camera["id"], default_operator=login_name())
        truth = None
    cal = run.calibration
    block = _write(out_dir, cal, rotation_sigma_mrad(cal), resolved,
                   Session(out_dir).started_unix_s(),
                   "bcam-lab calibrate-block: the source block calibrated (note 4.1); "
                   + _provenance(kind, seed, bench, run.camera), truth, record.append_to)
    return job, block

