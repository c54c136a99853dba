"""One virtual calibration of the bench's camera, as the note calibrated real ones.

Order of calls: `run_calibration(bench, out_dir=..., seed=..., errors=ErrorSources())`:
1. the truth: where the camera sits in each mount (the roll cage's balls, moved by the
   camera's seating error), the light centroids of the sources, the entrance pupil;
2. the acquisition (`procedure`): source block calibration, granite bar, data, each image
   written to the session as it is taken (resumable);
3. the measured apparatus: the CMM's balls (with its errors), the block's sources from the
   stage (`block_calibration`, the stage's scale error included), no rotation;
4. a joint fit, the granite bar's rotation bias, then all three solvers with it;
5. Freiburg's accuracy tests (`freiburg`) of each method's camera, and their prediction.
Returns a result dict (JSON-ready) and writes it to the session. The camera here is the
simulated one; `calibrate_with_camera` runs steps 2-4 with any camera adapter.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from . import block_calibration as bc
from . import procedure
from .apparatus import Apparatus, Measurements
from .apparatus_errors import ApparatusSpec, cmm_measured, seated
from .bench import Bench
from .fitting import METHODS, result_json, run_method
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


def _with_sources(app: Apparatus, xy, rotation_mrad: float) -> Apparatus:
    return Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                     sources_xy_mm=np.asarray(xy, float), source_rotation_mrad=rotation_mrad,
                     source_ids=app.source_ids)


def _rotation_bias(spots, plan, apparatus_cmm, xy, meas) -> tuple[float, float, float]:
    """(measured track mrad, block rotation mrad, its sigma) by the bias method: the
    rotation that makes the joint fit's predicted granite track match the measured one
    (solved from fits at 0 and 1 mrad; psi follows the rotation linearly)."""
    _, track = bc.granite_track(spots, plan)
    measured, track_sigma = bc.track_fit(track)
    pred = []
    for rho in (0.0, 1.0):
        cam = run_method("joint", _with_sources(apparatus_cmm, xy, rho), meas).camera
        pred.append(bc.predicted_track_mrad(cam, _with_sources(apparatus_cmm, xy, rho), plan))
    slope = pred[1] - pred[0]
    return measured, (measured - pred[0]) / slope, track_sigma / abs(slope)


def _add_apparatus_sigma(method, fit, apparatus, meas, spec, rho_sigma, rng) -> None:
    """Fold what the apparatus's specs leave open into fit.sigma (and its covariance)."""
    from .apparatus_errors import apparatus_sigma
    s_app = apparatus_sigma(method, apparatus, meas, spec, rng=rng)
    fit.diagnostics["sigma_fit"] = fit.sigma.tolist()
    fit.diagnostics["sigma_apparatus"] = s_app.tolist()
    fit.diagnostics["rotation_bias_sigma_mrad"] = rho_sigma
    fit.sigma[:] = np.hypot(fit.sigma, s_app)
    if "covariance" in fit.diagnostics:
        fit.diagnostics["covariance"] = (np.asarray(fit.diagnostics["covariance"])
                                         + np.diag(s_app ** 2)).tolist()


def calibrate_with_camera(camera, session: Session, apparatus_cmm: Apparatus, *,
                          nominal_xy_mm, true_xy_mm=None, spot_source: str = "field",
                          rotation_bias_mrad: float | None = None, progress=None,
                          positioner=None, spec=None, rng=None,
                          timings: dict | None = None) -> dict:
    """Steps 2-4 with any camera adapter: acquire, calibrate the block, fit, find the
    rotation bias, fit with all methods. true_xy_mm replaces the block calibration; a
    given rotation_bias_mrad (from an earlier calibration, as the note applied its
    granite-bar result to all later ones) replaces the granite bar, which is not taken.
    spec: the apparatus's stated errors (default: the note's CMM, a kinematic mount, the
    block calibration); each method's sigma then adds what they leave open
    (`apparatus_errors`), and the rotation bias's own sigma."""
    from dataclasses import replace
    timings = {} if timings is None else timings
    plan = procedure.acquisition_plan(apparatus_cmm.source_ids)
    if rotation_bias_mrad is not None:
        plan = [s for s in plan if s.step != "granite"]
    t0 = time.perf_counter()
    taken = procedure.acquire(camera, session, plan, progress=progress, positioner=positioner)
    timings["acquisition_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    spots = procedure.measure(session, plan, source=spot_source)
    timings["spot_analysis_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mags = bc.magnifications(spots, plan)
    xy = bc.block_positions(spots, plan, mags, apparatus_cmm, nominal_centre_xy_mm=np.mean(
        nominal_xy_mm, axis=0)) if true_xy_mm is None else np.asarray(true_xy_mm, float)
    meas = Measurements(procedure.data_spots(spots, plan, apparatus_cmm.source_ids))
    measured_track, rho, rho_sigma = None, rotation_bias_mrad, 0.0
    if rotation_bias_mrad is None:
        measured_track, rho, rho_sigma = _rotation_bias(spots, plan, apparatus_cmm, xy, meas)
    apparatus = _with_sources(apparatus_cmm, xy, rho)
    timings["block_calibration_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fits = {m: run_method(m, apparatus, meas) for m in METHODS}
    spec = replace(spec if spec is not None else ApparatusSpec(), rotation_mrad=rho_sigma)
    for m, f in fits.items():
        _add_apparatus_sigma(m, f, apparatus, meas, spec, rho_sigma,
                             rng if rng is not None else np.random.default_rng(0))
    timings["fits_s"] = time.perf_counter() - t0
    return {"plan": plan, "spots": spots, "taken": taken, "magnifications": mags,
            "block_xy_mm": xy, "rotation_bias_mrad": float(rho),
            "rotation_bias_sigma_mrad": float(rho_sigma), "apparatus": apparatus,
            "measurements": meas, "fits": fits, "granite_track_mrad": measured_track}


def _spec_for(errors: ErrorSources) -> ApparatusSpec:
    """The stated specs of the error sources that are on (the others are perfect)."""
    return ApparatusSpec(
        cmm_accuracy_mm=SPEC.cmm_accuracy_mm * errors.cmm,
        cmm_repeatability_mm=SPEC.cmm_repeatability_mm * errors.cmm,
        seating_mm=SPEC.seating_mm * errors.placement,
        seating_mrad=SPEC.seating_mrad * errors.placement,
        block_position_mm=SPEC.block_position_mm * errors.block_calibration,
        block_scale=SPEC.block_scale * errors.block_calibration)


def _flat_mirrors(bench: Bench) -> Bench:
    return bench.with_values(camera__mirror1__sag_spherical_waves=0.0,
                             camera__mirror1__sag_cylindrical_waves=0.0,
                             camera__mirror2__sag_spherical_waves=0.0,
                             camera__mirror2__sag_cylindrical_waves=0.0)


def _truth(bench: Bench, renderer, eps: float) -> dict:
    """The truth of a simulated calibration, from the geometry (scenes.pupil)."""
    from scenes.pupil import entrance_pupil_mount, radiance_centroid_mm
    light = radiance_centroid_mm(renderer.radiance, renderer.hole_radius_mm)
    true_xy = renderer.p_sources_global[0, :, :2] + light  # the light's centroids, global
    truth = {"entrance_pupil_mount_mm": entrance_pupil_mount(renderer.optics).tolist(),
             "stage_scale_error": float(eps), "light_centroid_offset_mm": light.tolist(),
             "sources_xy_true_mm": true_xy.tolist(),
             "block_rotation_mrad": bench["source_block"]["rotation_mrad"]}
    try:
        truth["camera"] = renderer.optics.ideal_camera().constants()
    except ValueError as e:
        truth["camera"], truth["camera_note"] = None, str(e)
    return truth


def _freiburg(renderer, cal: dict, truth: dict, *, seed: int, noisy: bool) -> dict:
    """Both Freiburg setups for every method, and the joint fit's prediction."""
    from .freiburg import evaluate, freiburg_setups, observe, predicted
    pupil = np.array(truth["entrance_pupil_mount_mm"])
    joint = cal["fits"]["joint"]
    sigma = joint.diagnostics.get("spot_sigma_um_per_axis", 0.0) if noisy else 0.0
    out = {}
    for name, pairs in freiburg_setups().items():
        obs = observe(renderer, pairs, pivot_mount_mm=pupil, n_rays=2 ** 16, seed=seed,
                      noisy=noisy, light_offset_mm=truth["light_centroid_offset_mm"])
        out[name] = {m: evaluate(f.camera, obs, pupil) for m, f in cal["fits"].items()}
        out[name]["predicted_joint"] = predicted(
            joint.camera, joint.diagnostics["covariance"], obs, spot_sigma_um=sigma)
    return out


def run_calibration(bench: Bench, *, out_dir: str, seed: int, errors: ErrorSources =
                    ErrorSources(), spp: int = 16, resume: bool = False, freiburg: bool = True,
                    rotation_bias_mrad: float | None = None, tracer: str = "mitsuba",
                    source: str = "model", progress=None) -> dict:
    """The whole virtual calibration (module docstring); returns the result dict.
    tracer, source: as for scenes.render.BenchRenderer (reference + uniform runs
    without Mitsuba)."""
    from hardware.simulated import SimulatedCamera
    timings = {}
    t0 = time.perf_counter()
    rng = np.random.default_rng([seed, 2000])
    bench = bench if errors.mirror_figure else _flat_mirrors(bench)
    app_true, app_cmm = true_apparatus(bench, rng, errors)
    eps = rng.normal(0, SPEC.block_scale) if errors.block_calibration else 0.0
    camera = SimulatedCamera(bench, seed=seed, spp=spp, apparatus=app_true,
                             stage_scale=1 + eps, tracer=tracer, source=source)
    truth = _truth(bench, camera.renderer, eps)
    timings["setup_s"] = time.perf_counter() - t0
    header = {"bench": bench.to_dict(), "seed": seed, "camera_kind": "simulated",
              "errors": asdict(errors), "spp": spp, "tracer": tracer, "source": source}
    session = Session.open(out_dir, header, resume=resume)
    cal = calibrate_with_camera(
        camera, session, app_cmm, nominal_xy_mm=bench["source_block"]["sources_xy_global_mm"],
        spec=_spec_for(errors), rng=np.random.default_rng([seed, 99]),
        true_xy_mm=None if errors.block_calibration else truth["sources_xy_true_mm"],
        spot_source="field" if errors.spot_noise else "render",
        rotation_bias_mrad=rotation_bias_mrad, progress=progress, timings=timings)
    result = {"seed": seed, "errors": asdict(errors), "spp": spp, "truth": truth,
              "magnifications": cal["magnifications"], "block_xy_mm": cal["block_xy_mm"].tolist(),
              "rotation_bias_mrad": cal["rotation_bias_mrad"],
              "rotation_bias_sigma_mrad": cal["rotation_bias_sigma_mrad"],
              "images_taken": cal["taken"],
              "methods": {m: result_json(f, bench["camera"]["id"]) for m, f in cal["fits"].items()}}
    for m, f in cal["fits"].items():
        if "covariance" in f.diagnostics:
            result["methods"][m]["covariance"] = f.diagnostics["covariance"]
    if freiburg:
        t0 = time.perf_counter()
        result["freiburg"] = _freiburg(camera.renderer, cal, truth, seed=seed,
                                       noisy=errors.spot_noise)
        timings["freiburg_s"] = time.perf_counter() - t0
    result["timings_s"] = timings
    result["_cal"] = cal
    return result
