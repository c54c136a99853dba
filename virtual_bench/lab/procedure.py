"""The calibration procedure with any camera: plan -> acquire -> measure -> block
calibration -> fits -> uncertainty, every arrow kept in a `results.Calibration`.

Order of calls: `calibrate_with_camera(camera, session, apparatus_cmm, nominal_xy_mm=...)`:
1. the plan (`lab.plan`, with the stage scan's centres), without the granite bar when a
   rotation bias is given;
2. acquisition (`lab.acquire`), each image written to the session as it is taken;
3. the spots (`lab.measure`), measured again from the session's files with the camera's
   threshold; a spot that touches the analysis bounds is left out of every fit below;
4. the sensor code every fit uses: from the images' sensor, through the caller's
   `sensor_code_of` (the calibration type's rules, `lab.records`);
5. the block calibration (`lab.block_calibration`): magnifications, source positions;
6. the rotation bias by the note's method: joint fits at two trial rotations and the
   granite bar's track;
7. every solver (`lab.fit`, and the seven-constant `field` fit) with that apparatus, and
   each method's covariance from the spot noise measured on the images and the
   apparatus's stated errors (`lab.uncertainty`); a method that needs every spot (the
   analytic one) and lacks one is refused, by name.
Steps 4-7 are `fit_spots(measured, excluded, plan, apparatus_cmm, sensor=..., ...)`, which
a caller with spots of its own (`lab.regress`: the images of a reference set analysed
again, or another program's spots) calls without a camera or a session.
The camera reaches here as an object (`hardware.adapter.CameraAdapter`). There is no truth
here: `lab.calibration` adds it for the virtual bench.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.sensors import sensor_by_name

from solvers import linear

from . import block_calibration as bc
from .acquire import acquire
from .fit import ALL_METHODS, run_method
from .measure import THRESHOLD, data_spots, for_fits, image_warnings, measure
from .plan import acquisition_plan
from .results import Calibration
from .rotation import rotation_bias, rotation_jacobians, with_sources
from .session import Session
from .uncertainty import apparatus_covariance, assign, measured_spot_noise, residual_spot_noise
from .verdict import judge


def images_sensor(session: Session, plan) -> str:
    """The sensor of the session's images (from the first data image's size)."""
    shot = next((s for s in plan if s.step == "data"), plan[0])
    img, _ = session.load(shot.name)
    if img.sensor is None:
        raise ValueError(f"session image {shot.name}: no known sensor for its size")
    return img.sensor


def calibrate_with_camera(camera, session: Session, apparatus_cmm: Apparatus, *,
                          nominal_xy_mm, true_xy_mm=None, spot_source: str = "field",
                          rotation_bias_mrad: float | None = None,
                          rotation_bias_sigma_mrad: float = 0.0, progress=None,
                          positioner=None, spec: ApparatusSpec | None = None,
                          seed: int = 0, stage_centres_mm: dict | None = None,
                          sensor_code_of: Callable[[str], int] | None = None,
                          timings: dict | None = None) -> Calibration:
    """The procedure (module docstring). true_xy_mm replaces the block calibration; a
    given rotation_bias_mrad (from an earlier calibration, as the note applied its
    granite-bar result to all later ones) with its sigma replaces the granite bar, which is
    not taken. spec: the apparatus's stated errors (default: the note's CMM, a kinematic
    mount, the block calibration); the block rotation's uncertainty is carried from the
    granite bar's spots (`lab.rotation`) or, when given, added as stated; seed: of the
    apparatus Monte Carlo. stage_centres_mm: the stage scan's centres (`lab.plan`).
    sensor_code_of(sensor name) -> the signed sensor code of the fits (default: the
    images' sensor, front-facing). timings (a dict) receives the seconds of each stage."""
    timings = {} if timings is None else timings
    plan = acquisition_plan(apparatus_cmm.source_ids, stage_centres_mm=stage_centres_mm)
    if rotation_bias_mrad is not None:
        plan = [s for s in plan if s.step != "granite"]
    threshold = camera.describe().get("threshold", THRESHOLD)
    t0 = time.perf_counter()
    taken = acquire(camera, session, plan, progress=progress, positioner=positioner,
                    threshold=threshold)
    timings["acquisition_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    measured, excluded = measure(session, plan, source=spot_source, threshold=threshold)
    timings["spot_analysis_s"] = time.perf_counter() - t0
    return fit_spots(measured, excluded, plan, apparatus_cmm, sensor=images_sensor(session, plan),
                     nominal_xy_mm=nominal_xy_mm, true_xy_mm=true_xy_mm,
                     rotation_bias_mrad=rotation_bias_mrad,
                     rotation_bias_sigma_mrad=rotation_bias_sigma_mrad, spec=spec, seed=seed,
                     sensor_code_of=sensor_code_of, taken=taken, threshold=threshold,
                     warnings=image_warnings(session, plan), timings=timings)


def fit_spots(measured: dict, excluded: dict, plan, apparatus_cmm: Apparatus, *, sensor: str,
              nominal_xy_mm, true_xy_mm=None, rotation_bias_mrad: float | None = None,
              rotation_bias_sigma_mrad: float = 0.0, spec: ApparatusSpec | None = None,
              seed: int = 0, sensor_code_of: Callable[[str], int] | None = None,
              taken: int = 0, threshold: str = THRESHOLD, warnings: dict | None = None,
              timings: dict | None = None) -> Calibration:
    """Steps 4-7 of the procedure on spots already measured: measured {shot name: (x_um,
    y_um)} of every shot of plan (NaN: no spot), excluded {shot name: why} of those left
    out of every fit; sensor: the images' sensor name. The options are
    `calibrate_with_camera`'s; taken, threshold and warnings ({shot name: [warnings]}, for
    the verdict) are recorded. It reads and writes no file."""
    timings = {} if timings is None else timings
    spots = for_fits(measured, excluded)  # NaN where left out
    code = sensor_code_of(sensor) if sensor_code_of else sensor_by_name(sensor).code
    t0 = time.perf_counter()
    mags = bc.magnifications(spots, plan)
    xy = bc.block_positions(spots, plan, mags, apparatus_cmm, nominal_centre_xy_mm=np.mean(
        nominal_xy_mm, axis=0)) if true_xy_mm is None else np.asarray(true_xy_mm, float)
    meas = Measurements(data_spots(spots, plan, apparatus_cmm.source_ids))
    rb, rho, rho_sigma = None, rotation_bias_mrad, rotation_bias_sigma_mrad
    if rotation_bias_mrad is None:
        rb = rotation_bias(spots, plan, apparatus_cmm, xy, meas, code)
        rho, rho_sigma = rb.rotation_mrad, rb.sigma_mrad
    apparatus = with_sources(apparatus_cmm, xy, rho)
    timings["block_calibration_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # a measured rotation's uncertainty is carried from the granite spots (rotation_jacobians
    # below); a given one is an apparatus error like the others
    spec = replace(spec if spec is not None else ApparatusSpec(),
                   rotation_mrad=0.0 if rb is not None else rho_sigma)
    try:  # the nine-constant model with only the block's offset: its residuals' model
        plain = run_method("joint", apparatus, meas, sensor_code=code)
    except (ValueError, np.linalg.LinAlgError) as e:
        raise ValueError(f"the joint fit failed: {e}") from None
    noise = measured_spot_noise(spots, plan) or residual_spot_noise(plain)
    options = {"joint": {"apparatus_prior": spec, "spot_sigma_um": noise.per_number()}}
    fits, failed = {}, {}
    for m in ALL_METHODS:  # the analytic method needs all 64 numbers
        try:
            fits[m] = run_method(m, apparatus, meas, sensor_code=code, **options.get(m, {}))
        except (ValueError, np.linalg.LinAlgError) as e:
            failed[m] = str(e)
    if "joint" not in fits:
        raise ValueError(f"the joint fit failed: {failed['joint']}")
    cov_app = apparatus_covariance(apparatus, plain.camera, plain.block_offset_mm,
                                   replace(spec, rotation_mrad=rho_sigma))
    rotation = None if rb is None else rotation_jacobians(fits, rb, apparatus, meas, options)
    assign(fits, noise, cov_app, residual_model=plain.residual_jacobian, apparatus=apparatus,
           measurements=meas, spec=spec, rng=np.random.default_rng([seed, 99]),
           rotation=rotation)
    timings["fits_s"] = time.perf_counter() - t0
    cal = Calibration(plan, measured, taken, mags, xy, float(rho), float(rho_sigma),
                      None if rb is None else rb.measured_track_mrad, apparatus, meas, fits, noise, spec,
                      excluded_spots=excluded, refused=failed, threshold=threshold)
    cal.verdict = judge(cal, warnings=warnings or {}, failed=failed,
                        cov_numbers=linear.diagonal(noise.per_number()) + cov_app)
    return cal
