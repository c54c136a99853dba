"""One virtual calibration of the bench's camera, as the note calibrated real ones, with
its truth.

Order of calls: `run_calibration(bench, out_dir=..., seed=..., errors=bench.error_model())`:
1. the set-up (`draw_setup`): the camera's seating, the roll cage's placement per image
   set, the block's per range (`core.placements`), the CMM's measured balls, the stage's
   scale error, each at the error model's sizes (`core.error_model`);
2. the truth: the light centroids of the sources, the entrance pupil, the camera's true
   nine constants by the two routes of `scenes.truth` and its model error;
3. the procedure with the simulated camera (`lab.procedure`): acquisition, spots, the
   block calibration, the rotation bias, every solver, with the measured apparatus; or,
   as the note's repeat (`repeat_of`), the first calibration's CMM numbers, block
   positions, rotation bias and spot noise with a camera, cage and block placed again;
   with the block calibration off, the true block positions (the stage scan is still
   taken: its tracks measure the spot noise);
4. Freiburg's accuracy tests (`lab.accuracy`) of each method's camera with Freiburg's own
   errors, and their prediction.
Returns a `results.CalibrationRun`, saved in the session (`results.save_run`). A new
error source is a term of `core.error_model` and a draw in `core.placements` (or here).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.apparatus_errors import ApparatusSpec, cmm_measured
from virtual_bench.core.bench import Bench
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.core.placements import Placements, placement_sigmas
from virtual_bench.core.sensors import sensor_by_name

from hardware.simulated import SimulatedCamera
from scenes.pupil import entrance_pupil_mount, radiance_centroid_mm
from scenes.render import BenchRenderer
from scenes.truth import truth_for_sources

from . import stage_scan
from .accuracy import (AccuracyTest, FreiburgErrors, distinct_sources, evaluate,
                       freiburg_setups, mechanical, observe, predicted,
                       render_noise_um)
from .procedure import calibrate_with_camera
from .render_ahead import RenderAhead, camera_token, freiburg_answers
from .results import Calibration, CalibrationRun, save_run
from .session import Session

def apparatus_spec(model: ErrorModel) -> ApparatusSpec:
    """The stated specs of the apparatus's error terms that are on (the others perfect):
    the CMM (its 3-D RMS figures per coordinate), the block calibration (1 um per source,
    the stage's scale). The camera's seating is a placement (`core.placements`), not a
    spec of the mount frames here."""
    return ApparatusSpec(
        cmm_accuracy_mm=model.size("cmm", "accuracy_mm") / np.sqrt(3),
        cmm_repeatability_mm=model.size("cmm", "repeatability_mm") / np.sqrt(3),
        seating_mm=0.0, seating_mrad=0.0,
        block_position_mm=1e-3 if model.is_on("block_calibration") else 0.0,
        block_scale=model.size("block_calibration", "stage_scale"))


@dataclass(frozen=True)
class Setup:
    """The truth of one calibration's set-up: the bench's apparatus (balls where they
    are), the placements of every image set, the CMM's measured balls, the stage's scale
    error."""

    apparatus: Apparatus
    placements: Placements
    cmm_balls: np.ndarray
    stage_scale_error: float


def draw_setup(bench: Bench, model: ErrorModel, seed: int) -> Setup:
    """The set-up of a calibration with seed: every draw is made whatever is on (a term
    that is off draws zeros), so switching one term leaves the others' values."""
    rng = np.random.default_rng([seed, 2000])
    app = bench.apparatus()
    placements = Placements.draw(model, rng)
    cmm = cmm_measured(app.balls_global, apparatus_spec(model), rng)
    eps = float(rng.normal(0.0, 1.0) * model.size("block_calibration", "stage_scale"))
    return Setup(app, placements, cmm, eps)


def session_header(bench: Bench, model: ErrorModel, *, seed: int, spp: int, tracer: str,
                   source: str, diffraction: bool = True, image_seed: int | None = None,
                   repeat: bool = False) -> dict:
    """The header of a calibration's session (`lab.session`): the settings a resumed run
    must give again (the bench as the error model has it, the model, seed, rays, tracer,
    source, whether it is a repeat). It draws and renders nothing."""
    b = bench if model.is_on("mirror_figure") else bench.with_flat_mirrors()
    header = {"bench": b.to_dict(), "seed": seed, "camera_kind": "simulated",
              "errors": model.to_json(), "spp": spp, "tracer": tracer, "source": source,
              **({} if diffraction else {"diffraction": False}),
              "repeat_of": "the first calibration" if repeat else None}
    if image_seed is not None:
        header["image_seed"] = image_seed
    return header


def camera_options(bench: Bench, model: ErrorModel, seed: int, *, spp: int, tracer: str,
                   source: str, diffraction: bool = True, image_seed: int | None = None
                   ) -> tuple[Bench, Setup, dict]:
    """(the bench as the model has it, the set-up drawn with seed, the keywords of its
    `hardware.simulated.SimulatedCamera`): what `run_calibration` renders with, and what
    a render-ahead camera made before it needs (`lab.render_ahead`)."""
    bench = bench if model.is_on("mirror_figure") else bench.with_flat_mirrors()
    setup = draw_setup(bench, model, seed)
    return bench, setup, {"seed": seed if image_seed is None else image_seed, "spp": spp,
                          "apparatus": setup.apparatus, "placements": setup.placements,
                          "stage_scale": 1 + setup.stage_scale_error, "tracer": tracer,
                          "source": source, "diffraction": diffraction}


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


def _truth(bench: Bench, renderer: BenchRenderer, setup: Setup) -> dict:
    """The truth of a simulated calibration: the camera's constants (scenes.truth), the
    entrance pupil (scenes.pupil), the light's centroids, the set-up's errors."""
    light = radiance_centroid_mm(renderer.radiance, renderer.hole_radius_mm)
    true_xy = renderer.p_sources_global[0, :, :2] + light  # the light's centroids, near
    truth = {"entrance_pupil_mount_mm": entrance_pupil_mount(renderer.optics).tolist(),
             "stage_scale_error": setup.stage_scale_error,
             "light_centroid_offset_mm": light.tolist(),
             "sources_xy_true_mm": true_xy.tolist(),
             "block_rotation_mrad": bench["source_block"]["rotation_mrad"],
             "placements": setup.placements.to_json(),
             "cmm_ball_errors_mm": (setup.cmm_balls - setup.apparatus.balls_global).tolist()}
    truth.update(camera_truth_json(renderer))
    return truth


def _freiburg_options(truth: dict, *, seed: int, spp: int,
                      errors: FreiburgErrors) -> dict:
    """The keywords of `lab.accuracy.observe` for both Freiburg setups."""
    return {"pivot_mount_mm": np.array(truth["entrance_pupil_mount_mm"]), "spp": spp,
            "seed": seed, "noisy": errors.noisy, "images": errors.images_averaged}


def submit_freiburg(camera, truth: dict, *, seed: int, spp: int,
                    errors: FreiburgErrors) -> dict:
    """{setup: futures of its distinct sources' spots} on a render-ahead camera's workers
    (`lab.render_ahead`); {} for a camera that renders only here."""
    if not hasattr(camera, "submit_freiburg"):
        return {}
    kw = _freiburg_options(truth, seed=seed, spp=spp, errors=errors)
    return {name: camera.submit_freiburg(distinct_sources(pairs), **kw)
            for name, pairs in freiburg_setups().items()}


def submit_render_noise(camera, truth: dict, *, seed: int, spp: int) -> dict:
    """{setup: a future of its renders' own noise (`lab.accuracy.render_noise_um`)} on a
    render-ahead camera's workers; {} for a camera that renders only here."""
    if not hasattr(camera, "submit_render_noise"):
        return {}
    pivot = np.array(truth["entrance_pupil_mount_mm"])
    return {name: camera.submit_render_noise(distinct_sources(pairs), pivot_mount_mm=pivot,
                                             spp=spp, seed=seed)
            for name, pairs in freiburg_setups().items()}


def _freiburg(renderer: BenchRenderer, cal: Calibration, truth: dict, *, seed: int,
              spp: int, errors: FreiburgErrors, submitted: dict | None = None,
              render_noise: dict | None = None) -> dict[str, AccuracyTest]:
    """Both Freiburg setups for every method, with Freiburg's own errors, and each
    method's prediction. submitted: `submit_freiburg`'s futures (else observed here);
    render_noise: `submit_render_noise`'s (else measured here)."""
    # the far range's spot noise, measured on the calibration's images, per axis
    # (and its share that averaging images leaves: the camera's fixed pattern)
    sigma = float(np.sqrt(np.mean(cal.spot_noise.sigma_um[1] ** 2))) if errors.noisy else 0.0
    pattern = cal.spot_noise.pattern_um
    pattern = float(np.sqrt(np.mean(pattern[1] ** 2))) if errors.noisy and pattern is not None \
        else 0.0
    T0 = renderer.apparatus.T_global_mount(0)
    balls_mount = T0.inverse().apply(renderer.apparatus.balls_global[0])  # (3, 3)
    rng = np.random.default_rng([seed, 5000])
    kw = _freiburg_options(truth, seed=seed, spp=spp, errors=errors)
    out = {}
    for name, pairs in freiburg_setups().items():
        futures = (submitted or {}).get(name)
        obs = observe(renderer, pairs, **kw, light_offset_mm=truth["light_centroid_offset_mm"],
                      spots=None if futures is None else
                      freiburg_answers([f.result() for f in futures]))
        obs = mechanical(obs, balls_mount, errors, rng, setup=name)
        if name in (render_noise or {}):
            render = render_noise[name].result()
        else:
            render = render_noise_um(renderer, distinct_sources(pairs),
                                     pivot_mount_mm=kw["pivot_mount_mm"], spp=spp, seed=seed)
        out[name] = AccuracyTest(
            name, {m: evaluate(f.camera, obs) for m, f in cal.fits.items()},
            {m: predicted(f.camera, f.covariance, obs, spot_sigma_um=sigma,
                          pattern_sigma_um=pattern, render_sigma_um=render, errors=errors,
                          balls_mount=balls_mount, setup=name) for m, f in cal.fits.items()})
    return out


def check_sensor_code(sensor_name: str, sensor_code: int | None) -> int:
    """The fits' sensor code: sensor_code, which must be of the images' sensor, or the
    images' sensor front-facing (the virtual camera looks along mount +z)."""
    sensor = sensor_by_name(sensor_name)
    if sensor_code is None:
        return sensor.code
    if abs(int(sensor_code)) != sensor.code:
        raise ValueError(f"sensor code {sensor_code:+d} is not the bench's camera's "
                         f"sensor ({sensor.name}, {sensor.code})")
    return int(sensor_code)


def stated_prnu(bench: Bench, model: ErrorModel) -> float:
    """The camera's pixel response non-uniformity the analysis states (`lab.fixed_pattern`):
    the bench's `[camera.ccd] pixel_response_sigma` where the sensor's noise is on."""
    return float(bench["camera.ccd"]["pixel_response_sigma"]) if model.is_on("spot_noise") \
        else 0.0


def analysis_options(model: ErrorModel, truth: dict) -> dict:
    """The analysis's options (`lab.analysis.analyse` keywords) of a virtual calibration
    under model: the apparatus's and the set-up's stated errors, the analytic method's D
    search, and the true block positions where the block calibration is off. A
    regression (`lab.regress`) refits a calibration's spots with the same."""
    out = {"spec": apparatus_spec(model), "placement_sigmas": placement_sigmas(model),
           "method_options": {"analytic": {"d_method": "successive"}}
           if model.is_on("analytic_d_grid") else None}
    if not model.is_on("block_calibration"):
        out["block_xy_mm"] = truth["sources_xy_true_mm"]
    return out


def run_calibration(bench: Bench, *, out_dir: str, seed: int, errors: ErrorModel | None = None,
                    spp: int = 16, resume: bool = False, freiburg: bool = True,
                    repeat_of: Calibration | None = None, tracer: str = "mitsuba",
                    source: str = "model", progress=None, sensor_code: int | None = None,
                    stage_centres_mm: dict | None = None, device_id: str | None = None,
                    image_seed: int | None = None, diffraction: bool = True,
                    client=None, ahead: RenderAhead | None = None, behind=None
                    ) -> CalibrationRun:
    """The whole virtual calibration (module docstring), saved in out_dir. errors: the
    error model (default: the bench's). repeat_of: the note's repeat of that calibration
    (its CMM numbers, block positions, rotation bias and spot noise kept; no stage scan,
    block images or granite bar taken). tracer, source: as for scenes.render.BenchRenderer
    (reference + uniform runs without Mitsuba). sensor_code: of the fits (default: the
    bench's sensor, front-facing; a different sensor is an error); stage_centres_mm: the
    stage scan's (default: `lab.stage_scan` from the bench's nominal geometry); device_id:
    default the bench camera's id. image_seed: the simulated camera's seed (its rays and
    noise; default seed): another one takes new images of the same set-up (seed draws the
    set-up's errors), as a reference set measures its seed-to-seed spread. diffraction=False
    leaves the exit pupil's diffraction out of every image (ten times cheaper; a study's
    choice, recorded in the session). client: a Dask client whose workers render the images
    and observe Freiburg's sources ahead (`lab.render_ahead`; the same files); ahead: the
    render-ahead camera of this calibration, made (and prefetched) earlier
    (`camera_options`); behind: called once the images are taken and analysed (a job queues
    its own work behind them) with {"calibration", "session", "camera", "setup", "freiburg":
    `submit_freiburg`'s futures}."""
    model = bench.error_model() if errors is None else errors
    timings = {}
    t0 = time.perf_counter()
    header = session_header(bench, model, seed=seed, spp=spp, tracer=tracer, source=source,
                            diffraction=diffraction, image_seed=image_seed,
                            repeat=repeat_of is not None)
    bench, setup, options = camera_options(bench, model, seed, spp=spp, tracer=tracer,
                                           source=source, diffraction=diffraction,
                                           image_seed=image_seed)
    if ahead is not None:
        if ahead.token != camera_token(bench, options):
            raise ValueError("the render-ahead camera given is not this calibration's")
        camera = ahead
    elif client is not None:
        camera = RenderAhead(client, bench, options)
    else:
        camera = SimulatedCamera(bench, **options)
    truth = _truth(bench, camera.renderer, setup)
    freiburg_errors = FreiburgErrors.from_model(model)
    submitted = submit_freiburg(camera, truth, seed=seed, spp=spp, errors=freiburg_errors) \
        if freiburg else {}
    render_noise = submit_render_noise(camera, truth, seed=seed, spp=spp) if freiburg else {}
    timings["setup_s"] = time.perf_counter() - t0
    session = Session.open(out_dir, header, resume=resume)
    if stage_centres_mm is None:
        stage_centres_mm = stage_scan.stage_centres_mm(bench)
    app_cmm = Apparatus(balls_global=setup.cmm_balls, ranges_z_mm=setup.apparatus.ranges_z_mm,
                        sources_xy_mm=setup.apparatus.sources_xy_mm,
                        source_rotation_mrad=setup.apparatus.source_rotation_mrad,
                        source_ids=setup.apparatus.source_ids)
    options = analysis_options(model, truth)
    if repeat_of is not None:
        app_cmm = repeat_of.apparatus
        options.update(block_xy_mm=repeat_of.block_xy_mm,
                       rotation_bias_mrad=repeat_of.rotation_bias_mrad,
                       rotation_bias_sigma_mrad=repeat_of.rotation_bias_sigma_mrad,
                       spot_noise=repeat_of.spot_noise)
    truth["apparatus_cmm_numbers"] = app_cmm.to_numbers().tolist()  # what the fits were given
    cal = calibrate_with_camera(
        camera, session, app_cmm, nominal_xy_mm=bench["source_block"]["sources_xy_global_mm"],
        seed=seed, spot_source="field" if model.is_on("spot_noise") else "render",
        progress=progress, timings=timings, stage_centres_mm=stage_centres_mm,
        sensor_code_of=lambda name: check_sensor_code(name, sensor_code),
        pixel_response_sigma=stated_prnu(bench, model), **options)
    if behind is not None:
        behind({"calibration": cal, "session": session, "camera": camera, "setup": setup,
                "freiburg": submitted})
    run = CalibrationRun(seed=seed, device_id=device_id or bench["camera"]["id"],
                         calibration=cal, truth=truth, errors=model.to_json(), spp=spp,
                         timings_s=timings)
    if freiburg:
        t0 = time.perf_counter()
        run.freiburg = _freiburg(camera.renderer, cal, truth, seed=seed, spp=spp,
                                 errors=freiburg_errors, submitted=submitted,
                                 render_noise=render_noise)
        timings["freiburg_s"] = time.perf_counter() - t0
    save_run(out_dir, run)
    return run
