"""The error budget: what each error term of the model does, alone, to every method's
constants and Freiburg figures, by Monte Carlo about noise-free data, in seconds.

Order of calls: `clean_data(renderer, plan, ...)` traces every shot of the calibration's
plan and every Freiburg source once, noise-free (the fast light centroid, no pixels), with
a perfect set-up, and differentiates each shot's spot with respect to the set-up's
placements (`core.placements`) and the stage's scale through the true camera; or
`clean_from_images(renderer, plan, ...)` takes the same light centroids from a
calibration's own renders, moved back to a perfect set-up to first order; then
`run_budget(clean, model, ...)` analyses (`lab.analysis`, without uncertainties) the
reference (the clean data as they are: the model and the method's own error) and, for
each random term that is on, `draws` perturbed copies: the spot noise measured on the
calibration's images, drawn afresh; the CMM's balls; the stage's scale; the placements
(their spot shifts to first order); Freiburg's own errors. Every draw's iterative fits
start from the reference's joint camera (`reference_start`). The total is the same
draws of every term at once, superposed, in PAIRINGS pairings of them, so the rows'
quadrature sum meets it to the extent that the terms act independently and linearly.
Bias rows (no draws): the model and method (reference minus truth), the mirror figure
(reference minus truth, against the same camera with flat mirrors, when `flat` is given:
`clean_data` with the calibration's own rays of each shot, `shots_rays`, so that their
render noise cancels), the analytic fit's D grid.

What it does not do: render images (the spot noise is drawn at the measured sigma, so the
field analysis's own bias on a spot's shape is not in any row; the main calibration
has it), or re-trace a perturbed set-up (first order: exact to the size of the
perturbation squared).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES, Apparatus
from virtual_bench.core.apparatus_errors import cmm_measured
from virtual_bench.core.camera import Camera
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.core.placements import N_VECTOR, Placements
from virtual_bench.core.sensors import sensor_by_name

from scenes.pupil import entrance_pupil_mount, radiance_centroid_mm
from scenes.render import BenchRenderer

from .accuracy import (FreiburgErrors, evaluate, freiburg_setups, mechanical_moved,
                       observations, observe)
from .analysis import analyse
from .calibration import apparatus_spec, camera_truth_json
from .fit import ALL_METHODS
from .render_ahead import freiburg_answers, worker_camera, worker_renderer

#: The random terms in the budget's order, and the bias rows.
RANDOM = ("spot_noise", "cmm", "block_calibration", "camera_seating", "cage_placement",
          "block_range", "block_rotation", "block_transverse", "freiburg_sources",
          "freiburg_mount", "freiburg_spot_noise")
GEOMETRIC = ("camera_seating", "cage_placement", "block_range", "block_rotation",
             "block_transverse")
FIGURES = ("sagitta_rms_urad", "absolute_rms_urad")
TABLE6 = "analytic-global"  # the note's Table 6: the two programs' difference
N_RAYS = 1 << 15  # rays per noise-free centroid
TRACE_GROUP = 16  # centroids traced in one call (the same as one by one: BenchRenderer)
DRAWS_PRIORITY = 18  # Dask: the draws (a moment's work) ahead of other work queued
#: The total superposes the terms' draws in this many pairings: the k-th draws of every
#: term, then each term's draws in a permutation of its own. Each draw of a term enters
#: every pairing once, so the sum of squares over the total's draws holds each term's
#: sum of squares (what its row is the RMS of) PAIRINGS times, and in the linear case
#: the total differs from the quadrature sum only by chance products of independent
#: terms, which average down nearly as 1/sqrt(PAIRINGS * draws) (to a floor: the product
#: of the terms' sample means): 16 draws in 8 pairings test additivity about as 128
#: draws of every term would, at 1.8 times the fits (8 refitted terms), not 8 times. On
#: the default bench (seed 3's draws, 500 random pairings each) the worst constant's
#: sum / total lay within 1.16-1.24 at one pairing, 0.93-1.20 at 4, 0.94-1.13 at 8.
PAIRINGS = 8


@dataclass
class CleanData:
    """Noise-free data of one calibration with a perfect set-up. spots: {shot: (2,) um};
    G: {shot: (2, N_VECTOR + 1) um per unit} the spot against each placement parameter
    and (last) the stage's scale; freiburg: {setup: obs} noise-free; the apparatus (true
    balls), the block's true source positions, the truth's constants (9,), the camera's
    balls in its own mount frame (for Freiburg's mount), the plan, the sensor code."""

    spots: dict
    G: dict
    freiburg: dict
    apparatus: Apparatus
    nominal_xy_mm: np.ndarray
    truth: np.ndarray
    balls_mount: np.ndarray
    plan: list
    sensor_code: int


def _shot_points_mount(app: Apparatus, p_global: np.ndarray, placements: Placements,
                       plan, stage_scale: float) -> np.ndarray:
    """(n, 3) each shot's source in its true mount frame (p_global (2, 4, 3) as placed
    without error)."""
    out = []
    for s in plan:
        r, k = RANGE_NAMES.index(s.range_name), ORIENTATIONS_DEG.index(s.orientation_deg)
        sid = app.source_ids.index(s.source_id)
        p = placements.sources_global(p_global[r], r)[sid] \
            + np.array([*(np.array(s.stage_mm) * stage_scale), 0.0])
        out.append(placements.T_global_mount(app, k, r).inverse().apply(p))
    return np.array(out)


def _spot_jacobian(camera: Camera, app: Apparatus, p_global, plan, step: float = 1e-5
                   ) -> np.ndarray:
    """(n, 2, N_VECTOR + 1) um per unit: each shot's spot through the true camera against
    the placement parameters and the stage's scale (central differences)."""
    cols = []
    for i in range(N_VECTOR + 1):
        img = []
        for sgn in (1.0, -1.0):
            v = np.zeros(N_VECTOR)
            if i < N_VECTOR:
                v[i] = sgn * step
            scale = 1.0 + (sgn * step if i == N_VECTOR else 0.0)
            img.append(camera.image_of(_shot_points_mount(
                app, p_global, Placements.from_vector(v), plan, scale)))
        cols.append((img[0] - img[1]) / (2 * step))
    return np.stack(cols, axis=-1)


def clean_data(renderer, plan, truth: dict, *, sensor_code: int, seed: int,
               spp: int = 16, jacobian: bool = True, rays: dict | None = None) -> CleanData:
    """The noise-free data (module docstring) of renderer's bench, with its set-up made
    perfect (the renderer's scene and source are shared, not rebuilt). truth: the
    calibration's (`lab.calibration`): the camera's constants, its entrance pupil, the
    light's centroid offset. jacobian=False: no G (data that are only analysed as they
    are, never drawn about: the flat mirrors' reference). rays: {shot: (seed, rays)} of
    each shot, a calibration's images' (`SimulatedCamera.shot_rays`), so that their
    render noise and these spots' are alike and cancel in a difference of the two
    (default: N_RAYS rays a spot, seeds from seed)."""
    clean = renderer.with_placements(Placements.none())
    spots = {}
    for at in range(0, len(plan), TRACE_GROUP):  # a group's rays traced in one call
        shots = plan[at:at + TRACE_GROUP]
        holes = [clean.hole(s.orientation_deg, s.range_name, s.source_id,
                            shift_global_mm=(*s.stage_mm, 0.0)) for s in shots]
        seeds, n_rays = (range(seed + at, seed + at + len(holes)), [N_RAYS] * len(holes)) \
            if rays is None else zip(*(rays[s.name] for s in shots))
        sps = clean.spots_of_holes(holes, n_rays=list(n_rays), seeds=list(seeds),
                                   pixels=False)
        spots.update({s.name: np.asarray(sp.centroid_um, float) for s, sp in zip(shots, sps)})
    pupil = np.asarray(truth["entrance_pupil_mount_mm"], float)
    light = truth["light_centroid_offset_mm"]
    obs = {name: observe(clean, pairs, pivot_mount_mm=pupil, spp=spp, seed=seed, noisy=False,
                         light_offset_mm=light) for name, pairs in freiburg_setups().items()}
    return _clean(clean, plan, truth, spots, obs, sensor_code,
                  G=None if jacobian else np.zeros((len(plan), 2, N_VECTOR + 1)))


def clean_from_images(renderer, plan, *, sensor_code: int, light_um: dict, freiburg: dict,
                      placements: Placements, stage_scale_error: float) -> CleanData:
    """The same noise-free data from a calibration's own renders, nothing rendered
    again: light_um {shot: (2,) um} each image's light centroid (the noise-free centroid
    of the rays its pixels were binned from: its sidecar's), moved back to a perfect
    set-up through G (to first order, as every draw of the budget is; the set-up's
    placements and the stage's scale error of the calibration, its `Setup`); freiburg:
    {setup: obs} the light centroids of its Freiburg tests' renders (`observe`'s
    "light_um"), which no placement moves. tests/test_budget.py compares it with
    `clean_data`'s renders."""
    clean = renderer.with_placements(Placements.none())
    truth = perfect_truth(clean)
    G = _spot_jacobian(Camera.from_constants(nine.from_json(truth["camera"], where="truth"),
                                             sensor_code=sensor_code),
                       clean.apparatus, clean.p_sources_global, plan)
    u = np.append(placements.vector(), stage_scale_error)  # (N_VECTOR + 1,)
    spots = {s.name: np.asarray(light_um[s.name], float) - G[i] @ u
             for i, s in enumerate(plan)}
    obs = {name: {**o, "spots": np.asarray(o["light_um"], float)}
           for name, o in freiburg.items()}
    return _clean(clean, plan, truth, spots, obs, sensor_code, G=G)


def clean_task(camera: tuple, plan, *, sensor_code: int, light_um: dict, observed: dict,
               placements: Placements, stage_scale_error: float) -> CleanData:
    """`clean_from_images` on a Dask worker, with the renderer of the render-ahead camera
    that took the images (camera: its (token, bench, options), `lab.render_ahead`) and
    the Freiburg sources' answers {setup: `submit_freiburg`'s results, `observe_source`'s
    per distinct source in groups}."""
    renderer = worker_renderer(*camera)
    truth = perfect_truth(renderer)
    freiburg = {name: observations(pairs, freiburg_answers(observed[name]),
                                   pivot_mount_mm=truth["entrance_pupil_mount_mm"],
                                   light_offset_mm=truth["light_centroid_offset_mm"])
                for name, pairs in freiburg_setups().items()}
    return clean_from_images(renderer, plan, sensor_code=sensor_code, light_um=light_um,
                             freiburg=freiburg, placements=placements,
                             stage_scale_error=stage_scale_error)


def _clean(clean, plan, truth: dict, spots: dict, obs: dict, sensor_code: int, G=None
           ) -> CleanData:
    """The CleanData of a perfect set-up's renderer `clean` with these spots and
    Freiburg observations."""
    app = clean.apparatus
    constants = nine.from_json(truth["camera"], where="truth")
    if G is None:
        camera = Camera.from_constants(constants, sensor_code=sensor_code)
        G = _spot_jacobian(camera, app, clean.p_sources_global, plan)
    T0 = app.T_global_mount(0)
    return CleanData(spots, {s.name: G[i] for i, s in enumerate(plan)}, obs, app,
                     np.asarray(clean.bench["source_block"]["sources_xy_global_mm"], float),
                     constants, T0.inverse().apply(app.balls_global[0]), list(plan),
                     sensor_code)


def budget_clean(bench, model: ErrorModel, plan, *, seed: int, spp: int = 16,
                 tracer: str = "mitsuba", source: str = "model", jacobian: bool = True,
                 rays: dict | None = None) -> CleanData:
    """The clean data of the bench as the model has it (its mirrors flat when the
    mirror figure is off), from a renderer of its own with a perfect set-up: what a
    Dask worker computes beside the calibration (jacobian, rays: as for `clean_data`)."""
    if not model.is_on("mirror_figure"):
        bench = bench.with_flat_mirrors()
    renderer = BenchRenderer(bench, tracer=tracer, source=source)
    code = sensor_by_name(bench["camera"]["sensor"]).code
    return clean_data(renderer, plan, perfect_truth(renderer), sensor_code=code, seed=seed,
                      spp=spp, jacobian=jacobian, rays=rays)


def shots_rays(camera: tuple, plan) -> dict:
    """{shot: (seed, rays)} of every shot of plan as the render-ahead camera (its (token,
    bench, options), `lab.render_ahead`) takes it (`SimulatedCamera.shot_rays`): on a
    Dask worker, whose camera is then built for its images too."""
    cam = worker_camera(*camera)
    return {s.name: cam.shot_rays(shot=s.name, orientation_deg=s.orientation_deg,
                                  range_name=s.range_name, source_ids=[s.source_id],
                                  stage_mm=s.stage_mm) for s in plan}


def perfect_truth(renderer) -> dict:
    """The truth the clean data need, of renderer's camera with a perfect set-up: its
    constants (`lab.calibration.camera_truth_json`), entrance pupil, the light's
    centroid offset."""
    renderer = renderer.with_placements(Placements.none())
    truth = camera_truth_json(renderer)
    truth["entrance_pupil_mount_mm"] = entrance_pupil_mount(renderer.optics).tolist()
    truth["light_centroid_offset_mm"] = radiance_centroid_mm(
        renderer.radiance, renderer.hole_radius_mm).tolist()
    return truth


@dataclass
class Draw:
    """One perturbed copy of the clean data: spot shifts {shot: (2,) um}, the measured
    balls (None: exact), and Freiburg's: each setup's source moves {setup: (n, 3) mm},
    the mount's ball errors (3, 3) mm and the spots' noise {setup: (n, 2) um}."""

    shifts: dict = field(default_factory=dict)
    balls: np.ndarray | None = None
    sources: dict = field(default_factory=dict)
    mount: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    obs_noise: dict = field(default_factory=dict)


def draw_term(term: str, clean: CleanData, model: ErrorModel, noise_um: np.ndarray,
              rng: np.random.Generator) -> Draw:
    """One draw of one term (noise_um (2, 2) [range, axis]: the measured spot noise)."""
    d = Draw()
    one = model.only(term)
    if term == "spot_noise":
        for s in clean.plan:
            d.shifts[s.name] = rng.normal(0.0, 1.0, 2) * noise_um[RANGE_NAMES.index(
                s.range_name)]
    elif term == "cmm":
        d.balls = cmm_measured(clean.apparatus.balls_global, apparatus_spec(one), rng)
    elif term == "block_calibration":
        eps = rng.normal(0.0, 1.0) * one.size("block_calibration", "stage_scale")
        d.shifts = {s: clean.G[s][:, -1] * eps for s in clean.G}
    elif term in GEOMETRIC:
        v = Placements.draw(one, rng).vector()
        d.shifts = {s: clean.G[s][:, :-1] @ v for s in clean.G}
    elif term == "freiburg_sources":
        errors = FreiburgErrors.from_model(one)
        d.sources = {k: rng.normal(0.0, errors.sources_sigma_mm(k), o["points"].shape)
                     for k, o in clean.freiburg.items()}
    elif term == "freiburg_mount":
        d.mount = rng.normal(0.0, one.size("freiburg_mount", "sigma_mm"), (3, 3))
    elif term == "freiburg_spot_noise":
        n = int(model.sizes["freiburg_spot_noise"]["images_averaged"])
        sigma = np.sqrt(np.mean(noise_um[1] ** 2)) / np.sqrt(n)
        d.obs_noise = {k: rng.normal(0.0, sigma, o["spots"].shape)
                       for k, o in clean.freiburg.items()}
    else:
        raise ValueError(f"budget term {term!r}: expected one of {', '.join(RANDOM)}")
    return d


def superposed(draws: list[Draw]) -> Draw:
    """The draws of several terms at once (each term's perturbation added)."""
    out = Draw()
    for d in draws:
        for s, v in d.shifts.items():
            out.shifts[s] = out.shifts.get(s, 0.0) + v
        if d.balls is not None:
            out.balls = d.balls
        for name in ("sources", "obs_noise"):
            for k, v in getattr(d, name).items():
                getattr(out, name)[k] = getattr(out, name).get(k, 0.0) + v
        out.mount = out.mount + d.mount
    return out


def _fits(clean: CleanData, d: Draw, methods, options, kept, start=None) -> dict:
    """{method: FitResult} of one draw's analysis."""
    return analysis_of(clean, d, methods, options, kept, start=start).fits


def analysis_of(clean: CleanData, d: Draw, methods, options, kept=None, *, start=None):
    """The `results.Calibration` of one draw's analysis (`lab.analysis`, without
    uncertainties); kept: block_xy_mm and rotation_bias_mrad given; start: the camera
    its iterative fits start from (`reference_start`; None: the analytic start)."""
    spots = {s: tuple(clean.spots[s] + d.shifts.get(s, 0.0)) for s in clean.spots}
    app = clean.apparatus if d.balls is None else Apparatus(
        balls_global=d.balls, ranges_z_mm=clean.apparatus.ranges_z_mm,
        sources_xy_mm=clean.apparatus.sources_xy_mm,
        source_rotation_mrad=clean.apparatus.source_rotation_mrad,
        source_ids=clean.apparatus.source_ids)
    return analyse(spots, {}, clean.plan, app, sensor_code=clean.sensor_code,
                   nominal_xy_mm=clean.nominal_xy_mm, uncertainty=False, methods=methods,
                   method_options=options, start=start, **(kept or {}))


def reference_start(clean: CleanData, options: dict, kept: dict | None = None) -> Camera:
    """The joint fit's camera of the noise-free data (no draw): the start of every draw's
    iterative fits, which a draw moves by a few sigma at most (their answers are the
    analytic start's to the fits' tolerance, in about 15 % less work)."""
    return _fits(clean, Draw(), ("joint",), options, kept)["joint"].camera


def outcome(clean: CleanData, d: Draw, methods, options, kept=None, fits=None, *,
            start=None) -> dict:
    """{method: {"constants": (9,), setup: {figure: (n, 2) errors urad}}} of one draw's
    analysis, and "analytic-global": {"constants": their difference} (the note's Table
    6). kept: the block positions and rotation bias given (the note's repeat); fits: the
    analysis when it is known (a draw of Freiburg's errors only changes no fit); start:
    the fits' start (`analysis_of`)."""
    fits = _fits(clean, d, methods, options, kept, start) if fits is None else fits
    obs = {}
    for k, o in clean.freiburg.items():
        o = {**o, "spots": o["spots"] + d.obs_noise.get(k, 0.0)}
        obs[k] = mechanical_moved(o, clean.balls_mount, d.sources.get(k, 0.0), d.mount)
    out = {}
    for m, f in fits.items():
        out[m] = {"constants": f.constants()}
        for k, o in obs.items():
            e = evaluate(f.camera, o)
            out[m][k] = {"sagitta_rms_urad": np.array(e.sagitta_errors_urad),
                         "absolute_rms_urad": np.array(e.absolute_errors_urad)}
    if "analytic" in out and "global" in out:
        out[TABLE6] = {"constants": nine.difference(out["analytic"]["constants"],
                                                    out["global"]["constants"])}
    return out


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def _rms_row(outcomes: list[dict], ref: dict) -> dict:
    """{method: {"constants": (9,) RMS of the change from ref, setup: {figure: the RMS
    over draws and bearings of the errors' change from ref's}}}."""
    row = {}
    for m in ref:
        dc = np.array([nine.difference(o[m]["constants"], ref[m]["constants"])
                       for o in outcomes])
        row[m] = {"constants": np.sqrt(np.mean(dc ** 2, axis=0)).tolist()}
        for k in ref[m]:
            if k != "constants":  # the RMS over draws and bearings of the errors' change
                row[m][k] = {f: _rms([o[m][k][f] - ref[m][k][f] for o in outcomes])
                             for f in FIGURES}
    return row


def _bias_row(out: dict, against: dict) -> dict:
    """{method: {"constants": (9,) out minus against, setup: out's RMS figures}}."""
    return {m: {"constants": nine.difference(out[m]["constants"], against[m]).tolist(),
                **{k: {f: _rms(v[f]) for f in FIGURES}
                   for k, v in out[m].items() if k != "constants"}}
            for m in out if m in against}


def _options(model: ErrorModel, noise, spec) -> dict:
    """The solvers' options as the calibration's own fits have them (the same
    constants), but for the analytic method's sigma: its stages' scatter, which costs
    nothing, not the propagated one (a third of its time), as a draw uses no sigma."""
    options = {"joint": {"apparatus_prior": spec, "spot_sigma_um": noise.per_number()},
               "analytic": {"uncertainty": "scatter"}}
    if model.is_on("analytic_d_grid"):
        options["analytic"]["d_method"] = "successive"
    return options


def budget_draws(clean: CleanData, model: ErrorModel, *, noise, seed: int, draws: int = 16
                 ) -> list[tuple[str, Draw]]:
    """Every draw of the budget, labelled: "reference", each random term that is on
    (`draws` each), "total" (the same draws at once, in `total_pairings(draws)` pairings
    of `pairing_orders`). Draws of Freiburg's own terms (their spots and balls unmoved)
    need no refit."""
    terms = [t for t in RANDOM if model.is_on(t)]
    noise_um = np.asarray(noise.sigma_um, float)
    per_term = {t: [draw_term(t, clean, model, noise_um,
                              np.random.default_rng([seed, 7000, RANDOM.index(t), k]))
                    for k in range(draws)] for t in terms}
    jobs = [("reference", Draw())]
    for t in terms:
        jobs += [(t, d) for d in per_term[t]]
    for order in pairing_orders(terms, seed=seed, draws=draws) if terms else []:
        jobs += [("total", superposed([per_term[t][order[t][k]] for t in terms]))
                 for k in range(draws)]
    return jobs


def total_pairings(draws: int) -> int:
    """How many pairings the total has: PAIRINGS, or 1 for a single draw (one order)."""
    return PAIRINGS if draws > 1 else 1


def pairing_orders(terms, *, seed: int, draws: int) -> list[dict]:
    """[{term: (draws,) the order of its draws}] of each pairing of the total: the first
    the draws' own order, the others a seeded permutation per term."""
    first = {t: np.arange(draws) for t in terms}
    return [first] + [{t: np.random.default_rng([seed, 7100, p, RANDOM.index(t)])
                       .permutation(draws) for t in terms}
                      for p in range(1, total_pairings(draws))]


def budget_outcomes(clean: CleanData, jobs: list, *, options: dict, methods=ALL_METHODS,
                    kept: dict | None = None, start: Camera | None = None) -> list[dict]:
    """The outcome of each (label, Draw) of jobs, in order (a chunk of `budget_draws`),
    every fit started from start (`reference_start`; None: the analytic start). A draw
    that moves no spot and no ball reuses the reference analysis."""
    ref = None
    out = []
    for _, d in jobs:
        if not d.shifts and d.balls is None:
            ref = ref or _fits(clean, Draw(), methods, options, kept, start)
            out.append(outcome(clean, d, methods, options, kept, fits=ref))
        else:
            out.append(outcome(clean, d, methods, options, kept, start=start))
    return out


def chunk_outcomes(clean: CleanData, jobs: list, part: int, parts: int, *, options: dict,
                   methods=ALL_METHODS, kept: dict | None = None,
                   start: Camera | None = None) -> list[dict]:
    """`budget_outcomes` of jobs[part::parts]: one task of a budget spread over workers."""
    return budget_outcomes(clean, jobs[part::parts], options=options, methods=methods,
                           kept=kept, start=start)


def submit_budget(client, clean, model: ErrorModel, *, noise, spec, seed: int,
                  draws: int = 16, parts: int = 8, methods=ALL_METHODS,
                  kept: dict | None = None) -> dict:
    """The budget's tasks on a Dask client, not waited for: clean may be a future (the
    clean data being computed on a worker). Returns what `gather_budget` needs."""
    options = _options(model, noise, spec)
    f_jobs = client.submit(budget_draws, clean, model, noise=noise, seed=seed, draws=draws,
                           pure=False, priority=DRAWS_PRIORITY)  # a moment's work
    f_start = client.submit(reference_start, clean, options, kept, pure=False,
                            priority=DRAWS_PRIORITY)  # a moment's work too
    futures = [client.submit(chunk_outcomes, clean, f_jobs, i, parts, options=options,
                             methods=methods, kept=kept, start=f_start, pure=False)
               for i in range(parts)]
    return {"jobs": f_jobs, "parts": futures, "clean": clean, "options": options,
            "model": model, "methods": methods, "kept": kept, "seed": seed, "draws": draws}


def gather_budget(client, submitted: dict, *, flat=None) -> dict:
    """Wait for `submit_budget`'s tasks and summarise them (`run_budget`'s result);
    flat: the flat-mirror clean data (or its future) for the mirror figure's row."""
    jobs = client.gather(submitted["jobs"])
    done = client.gather(submitted["parts"])
    clean = submitted["clean"]
    clean = client.gather(clean) if hasattr(clean, "key") else clean
    flat = client.gather(flat) if hasattr(flat, "key") else flat
    n = len(done)
    results = [None] * len(jobs)
    for i, part in enumerate(done):
        results[i::n] = part
    return summarise(jobs, results, clean, submitted["model"], options=submitted["options"],
                     methods=submitted["methods"], flat=flat, kept=submitted["kept"],
                     seed=submitted["seed"], draws=submitted["draws"])


def run_budget(clean: CleanData, model: ErrorModel, *, noise, spec, seed: int,
               draws: int = 16, methods=ALL_METHODS, flat: CleanData | None = None,
               kept: dict | None = None, client=None, chunks: int = 8) -> dict:
    """The budget (module docstring) as JSON-ready data: {"rows": {term: row}, "total":
    row, "quadrature": row, "bias": {name: row}, "draws", "seed", "terms"}. noise: the
    calibration's measured `SpotNoise`; spec: its `ApparatusSpec` (the joint fit's
    priors, as the calibration's own fit has them). kept: block_xy_mm and
    rotation_bias_mrad given (the note's repeat; default: measured, as a first
    calibration). client: a Dask client to analyse the draws on, in `chunks` tasks
    (None: here, one after the other); the result is the same."""
    if client is not None:
        return gather_budget(client, submit_budget(
            client, client.scatter(clean), model, noise=noise, spec=spec, seed=seed,
            draws=draws, parts=chunks, methods=methods, kept=kept), flat=flat)
    jobs = budget_draws(clean, model, noise=noise, seed=seed, draws=draws)
    options = _options(model, noise, spec)
    results = budget_outcomes(clean, jobs, options=options, methods=methods, kept=kept,
                              start=reference_start(clean, options, kept))
    return summarise(jobs, results, clean, model, options=options, methods=methods,
                     flat=flat, kept=kept, seed=seed, draws=draws)


def summarise(jobs: list, results: list, clean: CleanData, model: ErrorModel, *,
              options: dict, methods, flat: CleanData | None, kept, seed: int, draws: int
              ) -> dict:
    """The budget's rows from the outcomes of its draws (`run_budget`'s result)."""
    terms = [t for t in RANDOM if model.is_on(t)]
    ref = results[0]
    by: dict = {}
    for (label, _), r in zip(jobs[1:], results[1:]):
        by.setdefault(label, []).append(r)
    rows = {t: _rms_row(by[t], ref) for t in terms}
    out = {"seed": seed, "draws": draws, "pairings": total_pairings(draws) if terms else 0,
           "terms": terms, "rows": rows,
           "total": _rms_row(by["total"], ref) if terms else None,
           "quadrature": _quadrature(rows, ref) if terms else None}
    bias = {"model and method": _bias_row(ref, _truths(ref, clean.truth))}
    if flat is not None:
        flat_ref = outcome(flat, Draw(), methods, options, kept)
        bias["model and method"] = _bias_row(flat_ref, _truths(flat_ref, flat.truth))
        bias["mirror_figure"] = mirror_row(ref, clean, flat_ref, flat)
    if options.get("analytic", {}).get("d_method") == "successive" and "analytic" in ref:
        plain = outcome(clean, Draw(), ("analytic",), None, kept)
        bias["analytic_d_grid"] = {"analytic": {"constants": nine.difference(
            ref["analytic"]["constants"], plain["analytic"]["constants"]).tolist()}}
    out["bias"] = bias
    return out


def mirror_row(ref: dict, clean: CleanData, flat_ref: dict, flat: CleanData) -> dict:
    """The mirror figure's bias row {method: {"constants": (9,)}}: the reference's error
    (ref: `outcome` of clean) less the flat mirrors' (flat_ref: `outcome` of flat), each
    against its own truth."""
    return {m: {"constants": (nine.difference(ref[m]["constants"], clean.truth)
                              - nine.difference(flat_ref[m]["constants"], flat.truth)).tolist()}
            for m in ref if m in flat_ref and m != TABLE6}


def _truths(out: dict, truth: np.ndarray) -> dict:
    """What each entry of an outcome is compared with: the truth, or 0 for Table 6's."""
    return {m: np.zeros(9) if m == TABLE6 else truth for m in out}


def _quadrature(rows: dict, ref: dict) -> dict:
    """The rows' quadrature sum, in the row layout."""
    out = {}
    for m in ref:
        out[m] = {"constants": np.sqrt(np.sum([np.square(rows[t][m]["constants"])
                                              for t in rows], axis=0)).tolist()}
        for k in ref[m]:
            if k != "constants":
                out[m][k] = {f: float(np.sqrt(sum(rows[t][m][k][f] ** 2 for t in rows)))
                             for f in FIGURES}
    return out
