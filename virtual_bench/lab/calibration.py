"""One virtual calibration of the bench's camera, as the note calibrated real ones, with
its truth.

Order of calls: `run_calibration(bench, out_dir=..., seed=..., errors=ErrorSources())`:
1. the truth: where the camera sits in each mount (the roll cage's balls, moved by the
   camera's seating error), the light centroids of the sources, the entrance pupil, the
   camera's true nine constants by the two routes of `scenes.truth` and its model error;
2. the procedure with the simulated camera (`lab.procedure`): acquisition, spots, the
   block calibration (the stage's scale error included), the rotation bias, every
   solver, with the measured apparatus: the CMM's balls with their errors;
3. Freiburg's accuracy tests (`lab.accuracy`) of each method's camera, and their
   prediction.
Returns a `results.CalibrationRun`, saved in the session (`results.save_run`). Which
errors the virtual apparatus has is `ErrorSources`; a new error source is a field there.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.apparatus_errors import ApparatusSpec, cmm_measured, seated
from virtual_bench.core.bench import Bench
from virtual_bench.core.sensors import sensor_by_name

from hardware.simulated import SimulatedCamera
from scenes.pupil import entrance_pupil_mount, radiance_centroid_mm
from scenes.render import BenchRenderer
from scenes.truth import truth_for_sources

from . import stage_scan
from .accuracy import AccuracyTest, evaluate, freiburg_setups, observe, predicted
from .procedure import calibrate_with_camera
from .results import Calibration, CalibrationRun, save_run
from .session import Session

#: The errors the virtual apparatus really has: drawn at the stated specs (the note's CMM
#: read as 3-D RMS, a kinematic mount repeating to ~0.1 um, the stage good to 0.02 %).
SPEC = ApparatusSpec()


@dataclass(frozen=True)
class ErrorSources:
    """Which errors a virtual calibration has (all on: the note's situation)."""

    spot_noise: bool = True         # sensor noise and the field's analysis; off: true centroids
    cmm: bool = True                # the CMM's ball measurements
    block_calibration: bool = True  # the stage's scale and the measured block positions
    placement: bool = True          # the camera's seating on the balls of each mount
    mirror_figure: bool = True      # the bench's mirror sags; off: flat mirrors

    @classmethod
    def only(cls, name: str | None) -> "ErrorSources":
        """All off but `name` (None: all off)."""
        names = [f for f in cls.__dataclass_fields__]
        if name is not None and name not in names:
            raise ValueError(f"error source {name!r}: expected one of {', '.join(names)}")
        return cls(**{f: f == name for f in names})


def true_apparatus(bench: Bench, rng, errors: ErrorSources) -> tuple[Apparatus, Apparatus]:
    """(the frames the camera truly has, as an Apparatus; the CMM's measured balls)."""
    app = bench.apparatus()
    balls_true = seated(app.balls_global, SPEC, rng) if errors.placement \
        else app.balls_global.copy()
    cmm = cmm_measured(app.balls_global, SPEC, rng) if errors.cmm else app.balls_global.copy()
    kw = dict(ranges_z_mm=app.ranges_z_mm, sources_xy_mm=app.sources_xy_mm,
              source_rotation_mrad=app.source_rotation_mrad, source_ids=app.source_ids)
    return Apparatus(balls_global=balls_true, **kw), Apparatus(balls_global=cmm, **kw)


def spec_for(errors: ErrorSources) -> ApparatusSpec:
    """The stated specs of the error sources that are on (the others are perfect)."""
    return ApparatusSpec(
        cmm_accuracy_mm=SPEC.cmm_accuracy_mm * errors.cmm,
        cmm_repeatability_mm=SPEC.cmm_repeatability_mm * errors.cmm,
        seating_mm=SPEC.seating_mm * errors.placement,
        seating_mrad=SPEC.seating_mrad * errors.placement,
        block_position_mm=SPEC.block_position_mm * errors.block_calibration,
        block_scale=SPEC.block_scale * errors.block_calibration)


def camera_truth_json(renderer: BenchRenderer) -> dict:
    """The camera's true nine constants over the calibration's field and ranges, by both
    routes of `scenes.truth` (with the model error), and the ideal camera's exact ones
    where the optics are ideal: {"camera": the truth's constants, "constants_truth":
    both routes and their comparison, "ideal_camera": exact constants or None}."""
    t = truth_for_sources(renderer.optics, renderer.data_sources_mount())
    out = {"camera": t.camera.constants_json(), "constants_truth": t.to_json()}
    try:
        ideal = renderer.optics.ideal_camera()
        out["ideal_camera"] = ideal.constants_json()
        out["ideal_camera_image_rms_um"] = t.image_rms_um(ideal)
    except ValueError as e:
        out["ideal_camera"], out["ideal_camera_note"] = None, str(e)
    return out


def _truth(bench: Bench, renderer: BenchRenderer, eps: float) -> dict:
    """The truth of a simulated calibration: the camera's constants (scenes.truth), the
    entrance pupil (scenes.pupil), the light's centroids, the apparatus's errors (the
    true apparatus in the field's 48 numbers: where the camera truly sat, which with the
    stage's scale error and each image's sidecar renders every image again)."""
    light = radiance_centroid_mm(renderer.radiance, renderer.hole_radius_mm)
    true_xy = renderer.p_sources_global[0, :, :2] + light  # the light's centroids, global
    truth = {"entrance_pupil_mount_mm": entrance_pupil_mount(renderer.optics).tolist(),
             "apparatus_true_numbers": renderer.apparatus.to_numbers().tolist(),
             "stage_scale_error": float(eps), "light_centroid_offset_mm": light.tolist(),
             "sources_xy_true_mm": true_xy.tolist(),
             "block_rotation_mrad": bench["source_block"]["rotation_mrad"]}
    truth.update(camera_truth_json(renderer))
    return truth


def _freiburg(renderer: BenchRenderer, cal: Calibration, truth: dict, *, seed: int,
              spp: int, noisy: bool) -> dict[str, AccuracyTest]:
    """Both Freiburg setups for every method, and each method's prediction."""
    pupil = np.array(truth["entrance_pupil_mount_mm"])
    # the far range's spot noise, measured on the calibration's images, per axis
    sigma = float(np.sqrt(np.mean(cal.spot_noise.sigma_um[1] ** 2))) if noisy else 0.0
    out = {}
    for name, pairs in freiburg_setups().items():
        obs = observe(renderer, pairs, pivot_mount_mm=pupil, spp=spp, seed=seed,
                      noisy=noisy, light_offset_mm=truth["light_centroid_offset_mm"])
        out[name] = AccuracyTest(
            name, {m: evaluate(f.camera, obs, pupil) for m, f in cal.fits.items()},
            {m: predicted(f.camera, f.covariance, obs, spot_sigma_um=sigma)
             for m, f in cal.fits.items()})
    return out


def _check_code(sensor_name: str, sensor_code: int | None) -> int:
    """The fits' sensor code: sensor_code, which must be of the images' sensor, or the
    images' sensor front-facing (the virtual camera looks along mount +z)."""
    sensor = sensor_by_name(sensor_name)
    if sensor_code is None:
        return sensor.code
    if abs(int(sensor_code)) != sensor.code:
        raise ValueError(f"sensor code {sensor_code:+d} is not the bench's camera's "
                         f"sensor ({sensor.name}, {sensor.code})")
    return int(sensor_code)


def run_calibration(bench: Bench, *, out_dir: str, seed: int, errors: ErrorSources =
                    ErrorSources(), spp: int = 16, resume: bool = False, freiburg: bool = True,
                    rotation_bias_mrad: float | None = None,
                    rotation_bias_sigma_mrad: float = 0.0, tracer: str = "mitsuba",
                    source: str = "model", progress=None, sensor_code: int | None = None,
                    stage_centres_mm: dict | None = None, device_id: str | None = None,
                    image_seed: int | None = None) -> CalibrationRun:
    """The whole virtual calibration (module docstring), saved in out_dir. tracer, source:
    as for scenes.render.BenchRenderer (reference + uniform runs without Mitsuba).
    sensor_code: of the fits (default: the bench's sensor, front-facing; a different
    sensor is an error); stage_centres_mm: the stage scan's (default: `lab.stage_scan`
    from the bench's nominal geometry); device_id: default the bench camera's id.
    image_seed: the simulated camera's seed (its rays and noise; default seed): another
    one takes new images of the same apparatus (seed draws the apparatus's errors), as a
    reference set measures its seed-to-seed spread."""
    timings = {}
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 2000])
    bench = bench if errors.mirror_figure else bench.with_flat_mirrors()
    app_true, app_cmm = true_apparatus(bench, rng, errors)
    eps = rng.normal(0, SPEC.block_scale) if errors.block_calibration else 0.0
    camera = SimulatedCamera(bench, seed=seed if image_seed is None else image_seed, spp=spp,
                             apparatus=app_true,
                             stage_scale=1 + eps, tracer=tracer, source=source)
    truth = _truth(bench, camera.renderer, eps)
    truth["apparatus_cmm_numbers"] = app_cmm.to_numbers().tolist()  # what the fits were given
    timings["setup_s"] = time.perf_counter() - t0
    header = {"bench": bench.to_dict(), "seed": seed, "camera_kind": "simulated",
              "errors": asdict(errors), "spp": spp, "tracer": tracer, "source": source}
    if image_seed is not None:
        header["image_seed"] = image_seed
    session = Session.open(out_dir, header, resume=resume)
    if stage_centres_mm is None:
        stage_centres_mm = stage_scan.stage_centres_mm(bench)
    cal = calibrate_with_camera(
        camera, session, app_cmm, nominal_xy_mm=bench["source_block"]["sources_xy_global_mm"],
        spec=spec_for(errors), seed=seed,
        true_xy_mm=None if errors.block_calibration else truth["sources_xy_true_mm"],
        spot_source="field" if errors.spot_noise else "render",
        rotation_bias_mrad=rotation_bias_mrad, rotation_bias_sigma_mrad=rotation_bias_sigma_mrad,
        progress=progress, timings=timings,
        stage_centres_mm=stage_centres_mm,
        sensor_code_of=lambda name: _check_code(name, sensor_code))
    run = CalibrationRun(seed=seed, device_id=device_id or bench["camera"]["id"],
                         calibration=cal,
                         truth=truth, errors=asdict(errors), spp=spp, timings_s=timings)
    if freiburg:
        t0 = time.perf_counter()
        run.freiburg = _freiburg(camera.renderer, cal, truth, seed=seed, spp=spp,
                                 noisy=errors.spot_noise)
        timings["freiburg_s"] = time.perf_counter() - t0
    save_run(out_dir, run)
    return run
