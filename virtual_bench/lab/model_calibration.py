"""`bcam-lab calibrate-model`: a model-only calibration of a note camera, for solver studies.

Order of calls: `run_model_calibration(out_dir, seed=..., camera_id=...)` draws the 64
numbers from the nine-constant model (virtual_bench.core.synthetic), writes them and the
apparatus as a database file in the field's format, fits them with all three solvers and
writes each result (JSON, camera string) beside the truth, every file atomically.

What it does not do: render images, analyse spots, calibrate the block or run the
Freiburg tests (that is `bcam-lab calibrate`, `lab.job`): its spots are the model's with
Gaussian noise, so it measures the solvers alone.
"""
from __future__ import annotations

import json
import os

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.database import calibration_text, load_calibration, write_atomic
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.synthetic import synthetic_measurements

from .fit import ALL_METHODS, result_json, run_method
from .outdir import claim
from .records import DeviceRecord, write_database
from .session import now_unix_s


def run_model_calibration(out_dir: str, *, seed: int = 1, camera_id: str = "41",
                          spot_sigma_um: float = 0.3, block_offset_sigma_mm: float = 0.5,
                          record: DeviceRecord = DeviceRecord()) -> dict:
    """Calibrate note camera `camera_id` (Table 5) from model data; returns the summary.

    Writes to out_dir (a new or empty folder, `lab.outdir`): calibration.txt (the field's format, with the record's device id,
    operator and type; also appended to record.append_to), truth.json, and per method
    <method>.json; summary.json holds all of it with the seed."""
    cams = {c.id.removeprefix("BCAM"): c for c in note_cameras()}
    if camera_id not in cams:
        raise ValueError(f"unknown camera {camera_id!r}: expected one of {', '.join(cams)}")
    truth_cam = cams[camera_id]
    resolved = record.check().resolve(truth_cam.sensor.name, default_id=truth_cam.id,
                                      default_operator="bcam-lab")
    truth_cam = truth_cam.with_(sensor_code=resolved.sensor_code)
    apparatus = note_apparatus()
    meas, truth = synthetic_measurements(truth_cam, apparatus, seed=seed,
                                         spot_sigma_um=spot_sigma_um,
                                         block_offset_sigma_mm=block_offset_sigma_mm)
    claim(out_dir, "model")
    db = os.path.join(out_dir, "calibration.txt")
    text = calibration_text(apparatus, meas, device_id=resolved.device_id,
                            calibration_type=resolved.calibration_type,
                            time_s=now_unix_s(), operator_name=resolved.operator_name,
                            provenance=f"bcam-lab calibrate-model: note camera {camera_id}, "
                                       f"seed {seed}, spot sigma {spot_sigma_um} um")
    write_database(out_dir, text, record.append_to)
    write_atomic(os.path.join(out_dir, "truth.json"), json.dumps(truth, indent=1))
    apparatus, meas, _, _ = load_calibration(db)  # fit what was written, as a user would
    summary = {"seed": seed, "source": "nine-constant model with Gaussian spot noise",
               "truth": truth, "methods": {}}
    true_vec = truth_cam.constants()
    for m in ALL_METHODS:
        res = run_method(m, apparatus, meas, device_id=resolved.device_id,
                         sensor_code=resolved.sensor_code)
        js = result_json(res, resolved.device_id)
        err = res.constants() - true_vec
        js["error_vs_truth"] = err.tolist()
        js["error_in_sigma"] = (err / np.where(res.sigma > 0, res.sigma, np.nan)).tolist()
        write_atomic(os.path.join(out_dir, f"{m}.json"), json.dumps(js, indent=1))
        summary["methods"][m] = js
    write_atomic(os.path.join(out_dir, "summary.json"), json.dumps(summary, indent=1))
    return summary


def summary_text(summary: dict) -> str:
    """Constants, sigma and error against the truth for each method, one block each."""
    kw = {"label_width": 10, "width": 12, "decimals": 5}
    lines = [f"virtual calibration of {summary['truth']['camera_id']} "
             f"(seed {summary['seed']}, {summary['source']}, spot noise "
             f"{summary['truth']['spot_sigma_um']} um)",
             nine.table_header(label_width=10, width=12),
             nine.table_row("truth", nine.from_json(summary["truth"]["camera"]), **kw)]
    for m, js in summary["methods"].items():
        lines.append(nine.table_row(m + " err", js["error_vs_truth"], **kw))
        lines.append(nine.table_row(m + " sig", nine.from_json(js["sigma"]), **kw))
    return "\n".join(lines)
