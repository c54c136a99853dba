"""A camera's calibration with the apparatus measured before (`bcam-lab calibrate-block`):
only the camera's data is acquired, as the field calibrates cameras.

Order of calls: `calibrate_camera_data(camera, session, apparatus, ...)`:
1. the plan (`lab.plan.camera_plan`): 4 orientations x 2 ranges with the four sources
   flashed together (8 images), or one source at a time (32), each repeated `exposures`
   times;
2. acquisition with feedback (`lab.camera_acquire.take_images`);
3. the spots measured again from the session's files (`measure_images`): each image's
   spots by source (`lab.flash_spots`: flashed sources identified), the exposures of one
   spot averaged, keyed by the main plan's data names (`data_near_o000_s5`, ...), so that
   the analysis and the verdict see the 32 spots of the note's data step; a spot that
   touches the analysis bounds in any exposure is left out of the fits; with two or more
   exposures their scatter about their mean is the spot noise (pure noise, as the tracks'
   residuals are in the whole procedure; without it, the joint fit's residuals stand in);
4. the analysis (`lab.analysis.analyse`) with the apparatus's sources and rotation given
   (no block calibration, no granite bar), the rotation's stated 1-sigma an apparatus
   error like the CMM's; then the verdict (`lab.verdict`).
The camera reaches here as an object; there is no truth here (`lab.camera_job` adds it on
the virtual bench). Returns a `results.Calibration` whose plan is the 32 data spots; the
images' own plan is in the session's sidecars (and `camera_job`'s flow.json).
"""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from virtual_bench.core.apparatus import RANGE_NAMES, Apparatus
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.sensors import sensor_by_name

from solvers import linear

from .analysis import analyse
from .camera_acquire import analyse_image, image_sensor, stderr_lines, take_images
from .measure import THRESHOLD, TOUCHES, check_recorded
from .plan import Shot, acquisition_plan, camera_plan, data_shot_name
from .results import Calibration
from .session import Session
from .uncertainty import SpotNoise
from .verdict import judge


def data_plan(source_ids) -> list[Shot]:
    """The note's 32 data spots as shots (the main plan's data step): what the analysis
    and the verdict are given, whichever images they were measured on."""
    return [s for s in acquisition_plan(source_ids) if s.step == "data"]


def measure_images(session: Session, plan: list[Shot], apparatus: Apparatus, *,
                   code_of: Callable[[str], int], threshold: str = THRESHOLD
                   ) -> tuple[dict, dict, dict, SpotNoise | None]:
    """(spots, excluded, warnings, noise) of the session's images of plan (module
    docstring, step 3): spots {data name: (x_um, y_um)} averaged over the exposures (NaN
    where none was found), excluded {data name: why}, warnings {data name: the warnings
    of its images}, noise the exposures' SpotNoise (None with one exposure)."""
    found: dict[str, list[tuple[float, float]]] = {}
    excluded, warnings = {}, {}
    for shot in plan:
        img, meta = session.load(shot.name)
        check_recorded(shot, meta, session)
        spots = analyse_image(img, shot, apparatus, code_of, threshold)
        for sid in shot.lit:
            name = data_shot_name(shot.range_name, shot.orientation_deg, sid)
            found.setdefault(name, []).append(spots.position(sid))
            warnings.setdefault(name, []).extend(  # its own and the image's, not another's
                f"{shot.name}: {w}" for w in spots.warnings
                if not w.startswith("source ") or w.startswith(f"source {sid}:"))
            if sid in spots.touching():
                excluded[name] = TOUCHES
    means, ss, dof = {}, np.zeros((2, 2)), np.zeros(2)
    for name, xy in found.items():
        xy = np.array(xy, float)
        ok = xy[np.all(np.isfinite(xy), axis=1)]
        means[name] = tuple(ok.mean(axis=0)) if len(ok) else (np.nan, np.nan)
        if len(ok) >= 2:
            r = RANGE_NAMES.index(name.split("_")[1])
            ss[r] += np.sum((ok - ok.mean(axis=0)) ** 2, axis=0)
            dof[r] += len(ok) - 1
    exposures = max(len(v) for v in found.values())
    noise = None
    if exposures > 1 and np.all(dof > 0):
        noise = SpotNoise(np.sqrt(ss / dof[:, None]) / np.sqrt(exposures), dof,
                          f"the scatter of {exposures} exposures of each spot about their "
                          "mean, over the square root of their number (their mean's)")
    return means, excluded, warnings, noise


def calibrate_camera_data(camera, session: Session, apparatus: Apparatus, *,
                          rotation_sigma_mrad: float = 0.0, one_at_a_time: bool = False,
                          exposures: int = 1, positioner=None,
                          spec: ApparatusSpec | None = None, placement_sigmas=None,
                          method_options: dict | None = None, seed: int = 0,
                          sensor_code_of: Callable[[str], int] | None = None,
                          timings: dict | None = None,
                          say: Callable[[list[str]], None] = stderr_lines) -> Calibration:
    """The camera-only calibration (module docstring). spec: the apparatus's stated errors
    (its rotation_mrad is replaced by rotation_sigma_mrad); sensor_code_of(sensor name) ->
    the fits' signed sensor code (default: the images' sensor, front-facing); say: where
    the per-image feedback goes (default stderr)."""
    timings = {} if timings is None else timings
    plan = camera_plan(apparatus.source_ids, one_at_a_time=one_at_a_time, exposures=exposures)
    threshold = camera.describe().get("threshold", THRESHOLD)
    codes: dict[str, int] = {}

    def code_of(sensor: str) -> int:
        if sensor not in codes:
            codes[sensor] = (sensor_code_of(sensor) if sensor_code_of
                             else sensor_by_name(sensor).code)
        return codes[sensor]
    t0 = time.perf_counter()
    taken = take_images(camera, session, plan, apparatus=apparatus, code_of=code_of,
                        positioner=positioner, threshold=threshold, say=say)
    timings["acquisition_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    spots, excluded, warnings, noise = measure_images(session, plan, apparatus,
                                                      code_of=code_of, threshold=threshold)
    timings["spot_analysis_s"] = time.perf_counter() - t0
    img, _ = session.load(plan[0].name)
    sensor = image_sensor(img, plan[0].name)
    shots = data_plan(apparatus.source_ids)
    t0 = time.perf_counter()
    cal = analyse({k: (np.nan, np.nan) if k in excluded else v for k, v in spots.items()},
                  excluded, shots, apparatus, sensor_code=code_of(sensor),
                  nominal_xy_mm=apparatus.sources_xy_mm, block_xy_mm=apparatus.sources_xy_mm,
                  rotation_bias_mrad=apparatus.source_rotation_mrad,
                  rotation_bias_sigma_mrad=rotation_sigma_mrad, spec=spec,
                  placement_sigmas=placement_sigmas, seed=seed, method_options=method_options,
                  measured=spots, taken=taken, threshold=threshold, spot_noise=noise)
    timings["analysis_s"] = time.perf_counter() - t0
    cal.verdict = judge(cal, warnings=warnings, failed=cal.refused,
                        cov_numbers=linear.diagonal(cal.spot_noise.per_number())
                        + cal.numbers_covariance)
    return cal
