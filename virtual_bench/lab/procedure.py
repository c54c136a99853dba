"""The calibration procedure with any camera: plan -> acquire -> measure -> analyse, every
arrow kept in a `results.Calibration`.

Order of calls: `calibrate_with_camera(camera, session, apparatus_cmm, nominal_xy_mm=...)`:
1. the plan (`lab.plan`, with the stage scan's centres), without the block images when
   the block's source positions are given; the stage scan and the granite bar are also
   the spot noise's straight tracks (`lab.uncertainty`), so they are left out only when
   both their uses are given (block positions and the noise for the stage scan, the
   rotation bias and the noise for the granite bar: the note's repeat);
2. acquisition (`lab.acquire`), each image written to the session as it is taken;
3. the spots (`lab.measure`), measured again from the session's files with the camera's
   threshold; a spot that touches the analysis bounds is left out of every fit below;
4. the sensor code every fit uses: from the images' sensor, through the caller's
   `sensor_code_of` (the calibration type's rules, `lab.records`);
5. the analysis (`lab.analysis`): block calibration, rotation bias, every solver, each
   method's covariance;
6. the verdict (`lab.verdict`).
The camera reaches here as an object (`hardware.adapter.CameraAdapter`). There is no truth
here: `lab.calibration` adds it for the virtual bench.
"""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.sensors import sensor_by_name

from solvers import linear

from .acquire import acquire
from .analysis import analyse
from .fixed_pattern import pattern_covariance
from .measure import THRESHOLD, for_fits, image_warnings, measure
from .plan import acquisition_plan
from .results import Calibration
from .session import Session
from .uncertainty import SpotNoise
from .verdict import judge


def images_sensor(session: Session, plan) -> str:
    """The sensor of the session's images (from the first data image's size)."""
    shot = next((s for s in plan if s.step == "data"), plan[0])
    img, _ = session.load(shot.name)
    if img.sensor is None:
        raise ValueError(f"session image {shot.name}: no known sensor for its size")
    return img.sensor


def session_pattern(session: Session, plan, source_ids, *, sigma_response: float,
                    threshold: str, excluded) -> np.ndarray | None:
    """(64, 64) um^2 the camera's fixed pattern's errors of the data spots of the
    session's images (`lab.fixed_pattern`), those in excluded left out; None where no
    pattern is stated (sigma_response 0)."""
    if not sigma_response > 0:
        return None
    return pattern_covariance(lambda name: session.load(name)[0], plan, source_ids,
                              sigma_response=sigma_response, threshold=threshold,
                              left_out=set(excluded))


def procedure_plan(source_ids, *, stage_centres_mm: dict | None = None,
                   rotation_given: bool = False, block_given: bool = False,
                   noise_given: bool = False) -> list:
    """The shots the procedure takes (step 1 of the module docstring): the plan
    (`lab.plan`) without the block images when the block's source positions are given;
    without the stage scan when they and the spot noise are; without the granite bar when
    the rotation bias and the spot noise are. Without the noise given, the tracks are
    taken for it: the residuals' stand-in (`lab.uncertainty.residual_spot_noise`) pools
    one value where the ranges and axes differ by a quarter."""
    plan = acquisition_plan(source_ids, stage_centres_mm=stage_centres_mm)
    dropped = {"block"} if block_given else set()
    if block_given and noise_given:
        dropped.add("stage")
    if rotation_given and noise_given:
        dropped.add("granite")
    return [s for s in plan if s.step not in dropped]


def calibrate_with_camera(camera, session: Session, apparatus_cmm: Apparatus, *,
                          nominal_xy_mm, block_xy_mm=None, spot_source: str = "field",
                          rotation_bias_mrad: float | None = None,
                          rotation_bias_sigma_mrad: float = 0.0, progress=None,
                          positioner=None, spec: ApparatusSpec | None = None,
                          placement_sigmas=None, method_options: dict | None = None,
                          seed: int = 0, stage_centres_mm: dict | None = None,
                          sensor_code_of: Callable[[str], int] | None = None,
                          timings: dict | None = None,
                          pixel_response_sigma: float = 0.0,
                          spot_noise: SpotNoise | None = None) -> Calibration:
    """The procedure (module docstring). block_xy_mm (4, 2) replaces the block calibration,
    whose block images are then not taken; a given rotation_bias_mrad (from an earlier
    calibration, as the note applied its granite-bar result to all later ones) with its
    sigma replaces the granite bar's; the stage scan and the granite bar are still taken
    for the spot noise unless spot_noise is given (step 1). spec: the apparatus's stated
    errors (default: the note's CMM, a kinematic mount, the block calibration); the block
    rotation's uncertainty is carried from the granite bar's spots (`lab.rotation`) or,
    when given, added as stated; placement_sigmas: the set-up's stated placement errors
    (`lab.analysis`); method_options: extra solver options per method; seed: of the
    apparatus Monte Carlo. stage_centres_mm: the stage scan's centres (`lab.plan`).
    pixel_response_sigma: the camera's stated PRNU (relative, 1-sigma per pixel), whose
    correlated errors of the data spots (`lab.fixed_pattern`) the covariances carry
    (0: none stated; spots from the renders' light, not the images, have none).
    sensor_code_of(sensor name) -> the signed sensor code of the fits (default: the
    images' sensor, front-facing). timings (a dict) receives the seconds of each stage.
    spot_noise: the camera's spot noise measured earlier (the note's repeat: the first
    calibration's tracks); with it, the tracks whose other use is given are not taken."""
    timings = {} if timings is None else timings
    plan = procedure_plan(apparatus_cmm.source_ids, stage_centres_mm=stage_centres_mm,
                          rotation_given=rotation_bias_mrad is not None,
                          block_given=block_xy_mm is not None,
                          noise_given=spot_noise is not None)
    threshold = camera.describe().get("threshold", THRESHOLD)
    t0 = time.perf_counter()
    taken = acquire(camera, session, plan, progress=progress, positioner=positioner,
                    threshold=threshold)
    timings["acquisition_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    measured, excluded = measure(session, plan, source=spot_source, threshold=threshold)
    spots = for_fits(measured, excluded)  # NaN where left out
    cov_pattern = session_pattern(session, plan, apparatus_cmm.source_ids,
                                  sigma_response=pixel_response_sigma, threshold=threshold,
                                  excluded=excluded) if spot_source == "field" else None
    timings["spot_analysis_s"] = time.perf_counter() - t0
    sensor = images_sensor(session, plan)
    code = sensor_code_of(sensor) if sensor_code_of else sensor_by_name(sensor).code
    t0 = time.perf_counter()
    cal = analyse(spots, excluded, plan, apparatus_cmm, sensor_code=code,
                  nominal_xy_mm=nominal_xy_mm, block_xy_mm=block_xy_mm,
                  rotation_bias_mrad=rotation_bias_mrad,
                  rotation_bias_sigma_mrad=rotation_bias_sigma_mrad, spec=spec,
                  placement_sigmas=placement_sigmas, seed=seed,
                  method_options=method_options, measured=measured, taken=taken,
                  threshold=threshold, cov_pattern=cov_pattern, spot_noise=spot_noise)
    timings["analysis_s"] = time.perf_counter() - t0
    cal.verdict = judge(cal, warnings=image_warnings(session, plan), failed=cal.refused,
                        cov_numbers=linear.diagonal(cal.spot_noise.per_number())
                        + cal.numbers_covariance)
    return cal
