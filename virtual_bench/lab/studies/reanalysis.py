"""Render once, analyse many: a finished virtual calibration session analysed again from its
stored images (or sidecars), another way, without rendering anything.

Order of calls: `reanalyse(session_dir, analysis)` -> `results.Calibration`:
1. the session's header (bench, seed, error model) and its run (`results.load_run`:
   the plan, the CMM's measured balls, the truth);
2. the spots of the analysis: "field", the field's threshold centroid of every stored
   image (`lab.measure`); "light", the renderer's noise-free light centroid recorded in
   each image's sidecar; "model", the true camera's nine-constant image of each hole's
   true centre (recorded in the sidecar, as placed: seating, cage and block placements
   and the stage's true travel in it), noise-free;
3. the analysis (`lab.analysis.analyse`) with the run's own settings (the error model's
   apparatus spec, placement sigmas, seed, solver options, a given block where the run
   was given one): "field" and "light" with the CMM's measured balls, as the run had
   them; "model" with the true apparatus (the bench's balls); "field" with the camera's
   fixed pattern's correlations from the images, as the run had them.
So field minus light is what the spot analysis does to the constants, light minus model
what the optics beyond nine constants and the apparatus's measurement do.
`spot_differences(session_dir)` gives the per-spot field-minus-light statistics.
Nothing is written.
"""
from __future__ import annotations

import os

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.bench import bench_from_dict
from virtual_bench.core.camera import Camera
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.core.placements import placement_sigmas
from virtual_bench.core.reading import load_json

from ..analysis import analyse
from ..calibration import apparatus_spec, stated_prnu
from ..measure import for_fits, measure
from ..procedure import session_pattern
from ..results import Calibration, CalibrationRun, load_run
from ..session import HEADER, Session
from .spec import ANALYSES, SweepError


def _header(session_dir: str) -> dict:
    """The session's header, with the bench and the error model it was run with;
    SweepError naming the file otherwise."""
    path = os.path.join(session_dir, HEADER)
    try:
        header = load_json(path)
    except (OSError, ValueError, RecursionError) as e:  # UnicodeDecodeError is a ValueError
        raise SweepError(f"{path}: unreadable session header ({str(e)[:200]})") from None
    missing = [k for k in ("bench", "errors")
               if not isinstance(header, dict) or not isinstance(header.get(k), dict)]
    if missing:
        raise SweepError(f"{path}: expected a session header (a JSON object) with its "
                         f"{' and '.join(missing)} as objects, as calibrate writes it")
    return header


def model_spots(session: Session, plan, truth_camera: Camera) -> dict:
    """{shot name: (x_um, y_um)} the true camera's image of each shot's hole centre, in
    the true mount frame of the shot as its sidecar records it (noise-free)."""
    out = {}
    for shot in plan:
        _, meta = session.load(shot.name)
        p = np.array(meta["spots"][0]["p_source_mount_mm"], float)
        out[shot.name] = tuple(float(v) for v in truth_camera.image_of(p))
    return out


def reanalyse(session_dir: str, analysis: str, *, run: CalibrationRun | None = None
              ) -> Calibration:
    """The session's images analysed as `analysis` (module docstring); run: the
    session's run when it is loaded already."""
    if analysis not in ANALYSES:
        raise ValueError(f"analysis {analysis!r}: expected one of {', '.join(ANALYSES)}")
    run = load_run(session_dir) if run is None else run
    header = _header(session_dir)
    bench = bench_from_dict(header["bench"], source=os.path.join(session_dir, HEADER))
    model = ErrorModel.from_json(header["errors"])
    cal = run.calibration
    plan = cal.plan
    session = Session(session_dir)
    if not cal.fits:
        raise SweepError(f"{session_dir}: the session's calibration holds no fit: nothing "
                         "to reanalyse against")
    code = next(iter(cal.fits.values())).camera.sensor_code
    true_app = bench.apparatus()
    cov_pattern = None
    if analysis == "field":
        measured, excluded = measure(session, plan, threshold=cal.threshold, source="field")
        cov_pattern = session_pattern(session, plan, true_app.source_ids,
                                      sigma_response=stated_prnu(bench, model),
                                      threshold=cal.threshold, excluded=excluded)
    elif analysis == "light":
        measured, excluded = measure(session, plan, source="render")
    else:
        truth = Camera.from_constants(nine.from_json(run.truth["camera"], where="truth"),
                                      sensor_code=code)
        measured, excluded = model_spots(session, plan, truth), {}
    balls = true_app.balls_global if analysis == "model" else cal.apparatus.balls_global
    app = Apparatus(balls_global=balls, ranges_z_mm=true_app.ranges_z_mm,
                    sources_xy_mm=true_app.sources_xy_mm,
                    source_rotation_mrad=true_app.source_rotation_mrad,
                    source_ids=true_app.source_ids)
    kept = {}
    if not any(s.step == "block" for s in plan):  # the run was given the block's truth
        kept["block_xy_mm"] = run.truth["sources_xy_true_mm"]
    options = ({"analytic": {"d_method": "successive"}}
               if model.is_on("analytic_d_grid") else None)
    return analyse(for_fits(measured, excluded), excluded, plan, app, sensor_code=code,
                   nominal_xy_mm=bench["source_block"]["sources_xy_global_mm"],
                   spec=apparatus_spec(model), placement_sigmas=placement_sigmas(model),
                   seed=run.seed, method_options=options, measured=measured,
                   taken=cal.taken, threshold=cal.threshold, cov_pattern=cov_pattern, **kept)


def run_spot_source(session_dir: str) -> str:
    """The analysis the run itself made: "field" with the spot noise on, else "light"."""
    model = ErrorModel.from_json(_header(session_dir)["errors"])
    return "field" if model.is_on("spot_noise") else "light"


def spot_differences(session_dir: str, plan) -> dict:
    """Field minus light centroid over the data step's spots (um): the mean and std of
    each axis, the rms of the length and the largest length, and their count."""
    session = Session(session_dir)
    d = []
    for shot in plan:
        if shot.step != "data":
            continue
        _, meta = session.load(shot.name)
        s = meta.get("spot", {})
        if s.get("x_um") is None:
            continue
        light = meta["spots"][0]["centroid_um"]
        d.append((s["x_um"] - light[0], s["y_um"] - light[1]))
    d = np.array(d, float).reshape(-1, 2)
    if not len(d):
        nan = float("nan")
        return {"field_minus_light_n": 0, **{k: nan for k in (
            "field_minus_light_mean_x_um", "field_minus_light_mean_y_um",
            "field_minus_light_std_x_um", "field_minus_light_std_y_um",
            "field_minus_light_rms_um", "field_minus_light_max_um")}}
    length = np.hypot(d[:, 0], d[:, 1])
    return {"field_minus_light_n": int(len(d)),
            "field_minus_light_mean_x_um": float(d[:, 0].mean()),
            "field_minus_light_mean_y_um": float(d[:, 1].mean()),
            "field_minus_light_std_x_um": float(d[:, 0].std(ddof=1)) if len(d) > 1 else 0.0,
            "field_minus_light_std_y_um": float(d[:, 1].std(ddof=1)) if len(d) > 1 else 0.0,
            "field_minus_light_rms_um": float(np.sqrt(np.mean(length ** 2))),
            "field_minus_light_max_um": float(length.max())}
