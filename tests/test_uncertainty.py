"""Honest uncertainties: the measured spot noise, the apparatus's errors to first order
against refits, and the verdict on calibrations that went wrong."""
import numpy as np
import pytest

from conftest import ideal_bench
from solver_data import table5_like_camera
from solvers import METHODS, linear
from virtual_bench.core.apparatus import Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.note_bench import note_apparatus
from virtual_bench.core.synthetic import synthetic_measurements
from virtual_bench.lab.fit import run_method
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.uncertainty import apparatus_covariance, apparatus_sigma, measured_spot_noise


def test_spot_noise_is_measured_from_the_straight_tracks():
    """Hand-made tracks: straight lines in both coordinates plus Gaussian noise of known
    sigma per range and axis; the estimate must find it within its own precision."""
    rng = np.random.default_rng(3)
    plan = acquisition_plan()
    truth = np.array([[0.12, 0.20], [0.30, 0.08]])  # [near/far, x/y]
    spots = {}
    for s in plan:
        k = 0 if s.range_name == "near" else 1
        line = np.array([800.0, 600.0]) + np.array([-127.0, 3.0]) * s.stage_mm[0]
        spots[s.name] = tuple(line + rng.normal(0, truth[k] * 1.0))
    noise = measured_spot_noise(spots, plan)
    assert noise.dof.tolist() == [38, 13]
    rel = noise.sigma_um / truth - 1
    assert np.all(np.abs(rel) < 3 / np.sqrt(2 * noise.dof[:, None])), rel
    # without the tracks there is nothing to measure the noise on: no guess
    data_only = [s for s in plan if s.step == "data"]
    assert measured_spot_noise(spots, data_only) is None



def test_the_tracks_are_left_out_only_where_both_their_uses_are_given():
    """The stage scan measures the block and the near noise, the granite bar the rotation
    and the far noise: a given block (or rotation) alone keeps its tracks for the noise."""
    from virtual_bench.lab.procedure import procedure_plan

    def steps(**given):
        return {s.step for s in procedure_plan((5, 6, 7, 8), **given)}
    assert steps() == {"stage", "block", "granite", "data"}
    assert steps(block_given=True) == {"stage", "granite", "data"}
    assert steps(block_given=True, rotation_given=True) == {"stage", "granite", "data"}
    assert steps(block_given=True, noise_given=True) == {"granite", "data"}
    assert steps(rotation_given=True, noise_given=True) == {"stage", "block", "data"}
    assert steps(block_given=True, rotation_given=True, noise_given=True) == {"data"}

@pytest.mark.parametrize("method", ["analytic", "global"])
def test_apparatus_covariance_matches_refits_with_drawn_apparatus(method):
    """The first-order apparatus covariance, carried through the fit's Jacobian, against
    the standard deviation of refits of the same numbers with 150 apparatus drawn at the
    same specs (`draw_apparatus`): they agree to the Monte Carlo's own precision for the
    methods that respond linearly (not D of the global fit, whose part is ~1e-6: second
    order; nor the joint fit, whose weak Pz-F direction responds at second order: the
    lab uses the Monte Carlo for all three)."""
    rng = np.random.default_rng(5)
    cam, app = table5_like_camera(rng), note_apparatus()
    meas, _ = synthetic_measurements(cam, app, seed=2, spot_sigma_um=0.1,
                                     block_offset_sigma_mm=0.3)
    spec = ApparatusSpec(rotation_mrad=0.05)
    fit = run_method(method, app, meas)
    cov = apparatus_covariance(app, fit.camera, fit.block_offset_mm, spec)
    J = fit.jacobian_spots[:9]
    linear_sigma = np.sqrt(np.diag(J @ cov @ J.T))
    mc = apparatus_sigma(method, app, meas, spec, rng=rng, n=150)
    ratio = (linear_sigma / mc)[:7]
    # std of a 150-sample standard deviation: ~6 %; 3 sigma and a little nonlinearity
    assert np.all(np.abs(ratio - 1) < 0.2), (method, ratio)


def test_covariance_is_never_scaled_by_the_residuals():
    """With a given covariance of the numbers, residuals 15 times larger (an error the
    model does not hold) leave the sigma as it was, but for the Jacobian moving with the
    solution: only the residual ratio shows them."""
    rng = np.random.default_rng(8)
    cam, app = table5_like_camera(rng), note_apparatus()
    meas, _ = synthetic_measurements(cam, app, seed=3, spot_sigma_um=0.2)
    fit = run_method("joint", app, meas)
    cov = linear.diagonal(0.2)
    a = linear.set_covariance(fit, cov).sigma.copy()
    noisy = Measurements(meas.spots_um + rng.normal(0, 3.0, meas.spots_um.shape))
    fit2 = linear.set_covariance(run_method("joint", app, noisy), cov)
    assert np.all(np.abs(fit2.sigma / a - 1) < 0.5), fit2.sigma / a  # not x 15
    r = linear.expected_residual_rms(fit2.residual_jacobian, cov, linear.used(fit2))
    assert fit2.rms_residual_um / r > 10 > fit.rms_residual_um / r


class _Mixed:
    """A camera that takes its first `n` images with one camera and the rest with another
    (a session resumed with the wrong camera)."""

    def __init__(self, first, second, n):
        self.first, self.second, self.n, self.k = first, second, n, 0

    def describe(self):
        return self.first.describe()

    def take_image(self, **kw):
        self.k += 1
        return (self.first if self.k <= self.n else self.second).take_image(**kw)


def _calibrate(camera, tmp_path, name, apparatus=None):
    from virtual_bench.lab.procedure import calibrate_with_camera
    from virtual_bench.lab.session import Session
    app = apparatus if apparatus is not None else ideal_bench().apparatus()
    return calibrate_with_camera(camera, Session.open(str(tmp_path / name), {"seed": 1},
                                                      resume=False), app,
                                 nominal_xy_mm=app.sources_xy_mm)


@pytest.mark.slow
def test_verdict_passes_a_good_calibration_and_fails_a_mixed_or_a_wrong_one(tmp_path):
    from hardware.simulated import SimulatedCamera
    kw = dict(seed=1, spp=1, tracer="reference", source="uniform")
    good = _calibrate(SimulatedCamera(ideal_bench(), **kw), tmp_path, "good")
    assert good.verdict.passed, good.verdict.to_json()
    for m, f in good.fits.items():  # D's fold's bias of F stated: largest were D 0
        if m in METHODS:
            fb = f.diagnostics["fold_bias"]
            assert fb["F_mm_at_zero_D"] <= fb["F_mm_at_fitted_D"] <= 0, (m, fb)
            assert fb["F_mm_at_zero_D"] < -0.05 * f.sigma[5], (m, fb)
    # 3 images, then a camera with another lens position and CCD (the session)
    other = ideal_bench(camera__lens__centre_mount_mm=[10.5, 16.0, -20.0],
                        camera__fold__ccd_path_mm=160.0)
    mixed = _calibrate(_Mixed(SimulatedCamera(ideal_bench(), **kw),
                              SimulatedCamera(other, **kw), 3), tmp_path, "mixed")
    assert not mixed.verdict.passed, mixed.verdict.to_json()
    # the right images with a wrong apparatus file: the 90-degree mount's slot ball 30 um off
    app = ideal_bench().apparatus()
    balls = app.balls_global.copy()
    balls[1, 1] += [0.0, 0.03, 0.0]
    from virtual_bench.core.apparatus import Apparatus
    wrong = Apparatus(balls_global=balls, ranges_z_mm=app.ranges_z_mm,
                      sources_xy_mm=app.sources_xy_mm, source_ids=app.source_ids)
    bad = _calibrate(SimulatedCamera(ideal_bench(), **kw), tmp_path, "wrong", wrong)
    assert not bad.verdict.passed, bad.verdict.to_json()


@pytest.mark.slow
def test_calibrate_strict_exits_3_on_a_failing_verdict(tmp_path, capsys):
    """A real-camera calibration replayed from a session's data images, once with the
    right apparatus file (the session's block and rotation) and once with a wrong one:
    --json carries the verdict, --strict exits 3 on FAIL."""
    import json

    from virtual_bench.core.apparatus import Apparatus
    from virtual_bench.core.database import calibration_text
    from virtual_bench.lab.cli import main
    session = tmp_path / "virtual"
    assert main(["calibrate", "--out", str(session), "--quick", "--spp", "1", "--tracer",
                 "reference", "--source", "uniform", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["verdict"]["pass"] is True and first["verdict"]["checks"]
    app = Apparatus.from_numbers(json.loads((session / "calibration.json").read_text())
                                 ["apparatus"]["numbers"])
    meas = Measurements(np.zeros((2, 4, 4, 2)))  # the replay measures its own
    balls = app.balls_global.copy()
    balls[1, 1] += [0.0, 0.03, 0.0]  # the 90-degree slot ball 30 um off
    wrong = Apparatus(balls_global=balls, ranges_z_mm=app.ranges_z_mm,
                      sources_xy_mm=app.sources_xy_mm)
    for name, a in (("right.txt", app), ("wrong.txt", wrong)):
        (tmp_path / name).write_text(calibration_text(
            a, meas, device_id="X", calibration_type="black_polar_fc", time_s=0,
            operator_name="t"))
    args = ["calibrate", "--camera", f"replay:{session}", "--positioner", "none", "--json",
            "--strict", "--one-source-at-a-time"]  # the session's 32 data images again
    assert main(args + ["--apparatus", str(tmp_path / "right.txt"),
                        "--out", str(tmp_path / "r1")]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"]["pass"] is True
    assert main(args + ["--apparatus", str(tmp_path / "wrong.txt"),
                        "--out", str(tmp_path / "r2")]) == 3
    v = json.loads(capsys.readouterr().out)["verdict"]
    assert v["pass"] is False and any(c["status"] == "FAIL" for c in v["checks"])


def _granite_case():
    """(spots, plan, apparatus, block xy, measurements, sensor code) of the note's camera
    and apparatus, every shot of the plan at the model's image of its source (the
    stage's shift included), 0.05 um of seeded noise on each."""
    from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES, Measurements
    from virtual_bench.core.note_bench import note_apparatus, note_cameras
    from virtual_bench.lab.measure import data_spots
    from virtual_bench.lab.plan import acquisition_plan
    app, camera = note_apparatus(), note_cameras()[0]
    plan = acquisition_plan(app.source_ids)
    rng = np.random.default_rng(3)
    spots = {}
    for s in plan:
        k, r = ORIENTATIONS_DEG.index(s.orientation_deg), RANGE_NAMES.index(s.range_name)
        g = app.sources_global()[r, list(app.source_ids).index(s.source_id)]
        g = g + np.array([*s.stage_mm, 0.0])
        p_mount = app.T_global_mount(k).inverse().apply(g)
        spots[s.name] = tuple(np.asarray(camera.image_of(p_mount)) + rng.normal(0, 0.05, 2))
    meas = Measurements(data_spots(spots, plan, app.source_ids))
    return spots, plan, app, app.sources_xy_mm, meas, camera.sensor_code


def test_rotation_bias_without_derivatives_is_the_same_rotation():
    """A budget's draw asks the granite bar's rotation without its derivatives: the same
    rho and sigma, and no derivative made up."""
    from virtual_bench.lab.rotation import rotation_bias
    spots, plan, app, xy, meas, code = _granite_case()
    full = rotation_bias(spots, plan, app, xy, meas, code)
    bare = rotation_bias(spots, plan, app, xy, meas, code, derivatives=False)
    assert bare.rotation_mrad == full.rotation_mrad and bare.sigma_mrad == full.sigma_mrad
    assert bare.d_rho_d_data is None and bare.d_rho_d_track is None
    assert full.d_rho_d_data.shape == (64,)
