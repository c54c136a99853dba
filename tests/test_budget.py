"""The error budget's parts against independent truths: its first-order spot shifts
against the tracer's spots of a moved set-up, Freiburg's mechanical bearings against
a hand-made rotation, and the budget's own bookkeeping."""
import numpy as np
import pytest

from conftest import ideal_bench
from virtual_bench.core import constants as nine
from virtual_bench.core.camera import Camera
from virtual_bench.core.placements import N_VECTOR, Placements, placement_sigmas
from virtual_bench.lab import budget as bg
from virtual_bench.lab.accuracy import evaluate, mechanical_moved
from virtual_bench.lab.plan import acquisition_plan


def test_first_order_spot_shifts_match_the_tracer_of_a_moved_set_up():
    """Placements 10x the bench's sizes: the tracer's spot moves (float64 tracer, the same
    rays) against the budget's Jacobian through the ideal camera's exact constants: equal
    to 1 % (the light centroid goes through the pupil, not exactly the pinhole of the
    constants, and the second order of a move 10x the real ones)."""
    from scenes.render import BenchRenderer
    bench = ideal_bench()
    renderer = BenchRenderer(bench, tracer="reference", source="uniform", diffraction=False)
    camera = renderer.optics.ideal_camera()
    shots = [s for s in acquisition_plan() if s.name in (
        "data_near_o000_s5", "data_far_o090_s7", "data_near_o270_s8", "stage_o090_i03")]
    G = bg._spot_jacobian(camera, renderer.apparatus, renderer.p_sources_global, shots)
    model = bench.error_model()
    sizes = placement_sigmas(model)
    v = np.random.default_rng(5).normal(0, 1, N_VECTOR) * sizes * 10
    moved = renderer.with_placements(Placements.from_vector(v))
    for i, s in enumerate(shots):
        kw = dict(n_rays=4096, seed=11, pixels=False, shift_global_mm=(*s.stage_mm, 0.0))
        a = renderer.spot(s.orientation_deg, s.range_name, s.source_id, **kw).centroid_um
        b = moved.spot(s.orientation_deg, s.range_name, s.source_id, **kw).centroid_um
        predicted = G[i, :, :-1] @ v
        assert np.linalg.norm(predicted) > 0.1  # a move worth testing, um
        # 1 % of the move (its second order is the move times the angles, not per axis)
        assert np.linalg.norm(np.asarray(b) - a - predicted) \
            < 0.005 + 0.01 * np.linalg.norm(predicted)


def test_a_mount_measured_turned_turns_every_mechanical_bearing():
    """The flat and slot balls moved so that the measured frame turns by 20 urad about
    mount y: every absolute bearing error about -20 urad in x, sagittas unchanged."""
    camera = Camera.from_constants([10, 17, -16, 0, 0, 154, 0, 0, 0], sensor_code=1)
    pts = camera.pivot_mm + np.array([[0, 0, 2000.0], [5, -3, 2200.0], [1, 1, 4400.0]])
    obs = {"points": pts, "spots": camera.image_of(pts), "pairs": np.array([[0, 2], [1, 2]])}
    balls = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -40.0], [30.0, 0.0, -20.0]])
    assert evaluate(camera, mechanical_moved(obs, balls, 0.0, np.zeros((3, 3)))
                    ).absolute_rms_urad < 1e-6
    th = 20e-6
    R = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    d = balls @ R.T - balls  # the measured balls, turned about the cone
    e = evaluate(camera, mechanical_moved(obs, balls, 0.0, d))
    err = np.array(e.absolute_errors_urad)
    assert np.allclose(err[:, 0], err[0, 0], atol=0.5) and abs(abs(err[0, 0]) - 20) < 1.0
    assert e.sagitta_rms_urad < 0.5


@pytest.fixture(scope="module")
def tiny_clean():
    return make_tiny_clean()


def make_tiny_clean():
    """Clean data made by hand (no tracer): spots of the ideal camera, its exact truth."""
    from scenes.optics import Optics
    bench = ideal_bench()
    camera = Optics.from_bench(bench).ideal_camera()
    app = bench.apparatus()
    plan = acquisition_plan()
    pts = bg._shot_points_mount(app, app.sources_global(), Placements.none(), plan, 1.0)
    spots = dict(zip([s.name for s in plan], camera.image_of(pts)))
    G = bg._spot_jacobian(camera, app, app.sources_global(), plan)
    fp = camera.pivot_mm + np.array([[0, 0, 2200.0], [3, 2, 2200.0], [1, -1, 4400.0]])
    obs = {"freiburg_4m": {"points": fp, "spots": camera.image_of(fp),
                           "pairs": np.array([[0, 2], [1, 2]])}}
    T0 = app.T_global_mount(0)
    return bg.CleanData(spots, {s.name: G[i] for i, s in enumerate(plan)}, obs, app,
                        np.asarray(bench["source_block"]["sources_xy_global_mm"]),
                        camera.constants(), T0.inverse().apply(app.balls_global[0]), plan,
                        1), bench


def test_the_budget_is_seeded_and_its_terms_are_the_models(tiny_clean):
    from virtual_bench.lab.calibration import apparatus_spec
    from virtual_bench.lab.uncertainty import SpotNoise
    clean, bench = tiny_clean
    model = bench.error_model().with_switches("none,cmm,block_range,freiburg_mount")
    noise = SpotNoise(np.full((2, 2), 0.15), np.full(2, 40.0), "test")
    kw = dict(noise=noise, spec=apparatus_spec(model), seed=4, draws=3,
              methods=("joint", "analytic", "global"))
    a, b = bg.run_budget(clean, model, **kw), bg.run_budget(clean, model, **kw)
    assert a == b and a["terms"] == ["cmm", "block_range", "freiburg_mount"]
    c = bg.run_budget(clean, model, **{**kw, "seed": 5})
    assert c["rows"]["cmm"] != a["rows"]["cmm"]
    # the Freiburg mount's term moves no constant, only the bearings
    row = a["rows"]["freiburg_mount"]["joint"]
    assert not np.any(row["constants"]) and row["freiburg_4m"]["absolute_rms_urad"] > 5
    # the range's placement moves Pz (the note: the block's ranges set Pz and F)
    assert a["rows"]["block_range"]["analytic"]["constants"][2] > 0.05
    # exact spots, exact apparatus: the reference is the truth (model error 0)
    ref = np.array(a["bias"]["model and method"]["joint"]["constants"])
    assert np.all(np.abs(nine.printed(ref)) < 1e-3), ref


def test_the_total_superposes_every_draw_of_every_term_once_per_pairing(tiny_clean):
    from virtual_bench.lab.uncertainty import SpotNoise
    clean, bench = tiny_clean
    model = bench.error_model().with_switches("none,cmm,block_range,freiburg_mount")
    noise = SpotNoise(np.full((2, 2), 0.15), np.full(2, 40.0), "test")
    jobs = bg.budget_draws(clean, model, noise=noise, seed=4, draws=5)
    per = {t: [d for label, d in jobs if label == t] for t in ("cmm", "block_range",
                                                               "freiburg_mount")}
    totals = [d for label, d in jobs if label == "total"]
    assert len(totals) == bg.PAIRINGS * 5 and bg.PAIRINGS > 1
    orders = bg.pairing_orders(list(per), seed=4, draws=5)
    for p, order in enumerate(orders):
        for t, o in order.items():
            assert sorted(o) == list(range(5)), (p, t)  # every draw once in each pairing
        for k, d in enumerate(totals[5 * p:5 * p + 5]):  # the pairing's superpositions
            assert np.array_equal(d.balls, per["cmm"][order["cmm"][k]].balls)
            assert np.array_equal(d.mount, per["freiburg_mount"][order["freiburg_mount"][k]]
                                  .mount)
    assert all(np.array_equal(o, np.arange(5)) for o in orders[0].values())
    assert any(not np.array_equal(orders[1][t], orders[2][t]) for t in per)


def test_a_draws_fits_started_at_the_reference_give_the_analytic_starts_answers(
        tiny_clean, monkeypatch):
    import solvers.global_fit
    import solvers.joint
    import solvers.joint_apparatus
    from virtual_bench.lab.calibration import apparatus_spec
    from virtual_bench.lab.uncertainty import SpotNoise
    clean, bench = tiny_clean
    model = bench.error_model()
    noise = SpotNoise(np.full((2, 2), 0.07), np.full(2, 40.0), "test")
    options = bg._options(model, noise, apparatus_spec(model))
    start = bg.reference_start(clean, options)
    jobs = [d for label, d in bg.budget_draws(clean, model, noise=noise, seed=2, draws=2)
            if label in ("spot_noise", "cage_placement", "total")]
    cold = [bg._fits(clean, d, bg.ALL_METHODS, options, None) for d in jobs]

    def refused(*a, **k):
        raise AssertionError("the analytic start was computed though a start was given")
    for module in (solvers.global_fit, solvers.joint, solvers.joint_apparatus):
        monkeypatch.setattr(module, "start_camera", refused)
    for d, cold in zip(jobs, cold):
        warm = bg._fits(clean, d, bg.ALL_METHODS, options, None, start)
        for m in cold:  # to well below a thousandth of a sigma (Pz ~0.6 mm, F ~0.06)
            diff = nine.printed(nine.difference(warm[m].constants(), cold[m].constants()))
            assert np.all(np.abs(diff) < 1e-4), (m, diff)


def test_the_pairings_average_the_terms_chance_correlation_down():
    """Linear terms a_ik (independent draws): the quadrature sum over the total's RMS
    scatters about 1 by the chance products of terms, which the pairings average."""
    terms, n = ["spot_noise", "cmm", "cage_placement", "block_range"], 16
    spread = {}
    for pairings in (1, bg.PAIRINGS):
        ratios = []
        for seed in range(300):
            a = np.random.default_rng([seed, 1]).normal(size=(len(terms), n))  # (terms, n)
            orders = bg.pairing_orders(terms, seed=seed, draws=n)[:pairings]
            total = [sum(a[i, o[t][k]] for i, t in enumerate(terms))
                     for o in orders for k in range(n)]
            quad = np.sqrt(np.sum(np.mean(a ** 2, axis=1)))
            ratios.append(quad / np.sqrt(np.mean(np.square(total))))
        spread[pairings] = np.std(ratios)
    # chance products average as 1/sqrt(pairings), to the floor of the terms' sample
    # means' products: 0.169 at one pairing, 0.079 at 4, 0.063 at 8 (0.7 allows for it)
    assert spread[bg.PAIRINGS] < 0.7 * spread[1], spread


def test_clean_data_from_a_calibrations_renders_equal_a_perfect_set_ups():
    """What `clean_from_images` takes from a calibration's images (the light centroids of
    a set-up with placements 3x the bench's and a stage scale error), moved back through
    G, against the renders of the perfect set-up itself (other rays): within the rays'
    noise, measured as two perfect renders' difference; without the move back they differ
    by far more."""
    from scenes.render import BenchRenderer
    bench = ideal_bench()
    model = bench.error_model()
    renderer = BenchRenderer(bench, tracer="reference", source="uniform", diffraction=False)
    plan = [s for s in acquisition_plan() if s.name in (
        "data_near_o000_s5", "data_far_o090_s7", "data_near_o180_s6", "data_far_o270_s8",
        "stage_o090_i03", "granite_i04")]
    v = np.random.default_rng(8).normal(0, 1, N_VECTOR) * placement_sigmas(model) * 3
    placed, eps = Placements.from_vector(v), 2e-4
    moved = renderer.with_placements(placed)

    def spot(r, s, seed, scale=1.0):
        return np.asarray(r.spot(s.orientation_deg, s.range_name, s.source_id, n_rays=4096,
                                 seed=seed, pixels=False,
                                 shift_global_mm=(*(np.array(s.stage_mm) * scale), 0.0)
                                 ).centroid_um)
    light = {s.name: spot(moved, s, 20 + i, 1 + eps) for i, s in enumerate(plan)}
    clean = bg.clean_from_images(moved, plan, sensor_code=1, light_um=light, freiburg={},
                                 placements=placed, stage_scale_error=eps)
    perfect = np.array([spot(renderer, s, 40 + i) for i, s in enumerate(plan)])
    again = np.array([spot(renderer, s, 60 + i) for i, s in enumerate(plan)])
    noise = np.sqrt(np.mean((perfect - again) ** 2))  # two renders' difference, um
    got = np.array([clean.spots[s.name] for s in plan])
    raw = np.array([light[s.name] for s in plan])
    assert np.sqrt(np.mean((got - perfect) ** 2)) < 2 * noise + 1e-3
    assert np.sqrt(np.mean((raw - perfect) ** 2)) > 10 * noise
    assert set(clean.G) == {s.name for s in plan} and clean.G[plan[0].name].shape == (
        2, N_VECTOR + 1)


def test_each_freiburg_setup_draws_its_own_sources_size():
    """The 4.4 m and the 16 m setups' sources at their own sizes (the bench's): in the
    calibration's mechanical bearings and in the budget's draws; a term off draws
    nothing; an error model saved before the 16 m setup had a size of its own gives it
    the 4.4 m setup's."""
    from virtual_bench.core.error_model import ErrorModel
    from virtual_bench.lab.accuracy import FreiburgErrors, mechanical
    model = ideal_bench().error_model()
    s4, s16 = (model.sizes["freiburg_sources"][k] for k in ("sigma_mm", "sigma_16m_mm"))
    assert s16 > 1.5 * s4 > 0
    errors = FreiburgErrors.from_model(model)
    obs = {"points": np.zeros((4000, 3)) + [0.0, 0.0, 4000.0], "pairs": np.zeros((0, 2), int)}
    balls = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -40.0], [30.0, 0.0, -20.0]])
    for setup, want in (("freiburg_4m", s4), ("freiburg_16m", s16)):
        got = mechanical(obs, balls, FreiburgErrors(errors.source_sigma_mm, 0.0, 1, True,
                                                    errors.source_sigma_16m_mm),
                         np.random.default_rng(3), setup=setup)["mechanical"] - obs["points"]
        assert abs(np.std(got) / want - 1) < 0.05, setup
    from types import SimpleNamespace
    clean = SimpleNamespace(freiburg={k: {"points": obs["points"]}
                                      for k in ("freiburg_4m", "freiburg_16m")})
    d = bg.draw_term("freiburg_sources", clean, model, np.zeros((2, 2)),
                     np.random.default_rng(4))
    assert abs(np.std(d.sources["freiburg_4m"]) / s4 - 1) < 0.05
    assert abs(np.std(d.sources["freiburg_16m"]) / s16 - 1) < 0.05
    assert FreiburgErrors.from_model(model.switched(freiburg_sources=False)
                                     ).sources_sigma_mm("freiburg_16m") == 0
    old = model.to_json()
    del old["freiburg_sources"]["sigma_16m_mm"]
    assert FreiburgErrors.from_model(ErrorModel.from_json(old)).sources_sigma_mm(
        "freiburg_16m") == s4


def test_the_flat_reference_traces_each_shot_with_its_images_rays():
    """The mirror figure's flat reference takes the calibration's rays of each shot
    (`SimulatedCamera.shot_rays`: the seed and ray count its image was rendered with, as
    its sidecar records them), so that the two share their render noise; without them,
    rays of its own."""
    from hardware.simulated import SimulatedCamera
    bench = ideal_bench()
    cam = SimulatedCamera(bench, seed=3, spp=4, tracer="reference", source="uniform",
                          diffraction=False)
    shots = [s for s in acquisition_plan() if s.name in ("data_near_o090_s6",
                                                         "stage_o000_i02")]
    rays = {s.name: cam.shot_rays(shot=s.name, orientation_deg=s.orientation_deg,
                                  range_name=s.range_name, source_ids=[s.source_id],
                                  stage_mm=s.stage_mm) for s in shots}
    for s in shots:
        meta = cam.take_image(shot=s.name, orientation_deg=s.orientation_deg,
                              range_name=s.range_name, source_ids=[s.source_id],
                              stage_mm=s.stage_mm).metadata
        assert (meta["seed"], meta["n_rays"]) == rays[s.name]
    truth = bg.perfect_truth(cam.renderer)
    kw = dict(sensor_code=1, seed=0, jacobian=False)
    given = bg.clean_data(cam.renderer, shots, truth, rays=rays, **kw).spots
    own = bg.clean_data(cam.renderer, shots, truth, **kw).spots
    for s in shots:
        seed, n = rays[s.name]
        sp = cam.renderer.spot(s.orientation_deg, s.range_name, s.source_id, n_rays=n,
                               seed=seed, pixels=False, shift_global_mm=(*s.stage_mm, 0.0))
        assert np.array_equal(given[s.name], sp.centroid_um)
        assert not np.array_equal(own[s.name], sp.centroid_um)
