"""Solver recovery on model data for cameras like those of the note's Table 5."""
import numpy as np
import pytest

from solvers.analytic import distortion_appendix2, fit_analytic
from solvers.global_fit import fit_global
from solvers.joint import fit_joint
from solvers.projection import from_internal, project, to_internal
from virtual_bench.core.apparatus import Measurements, predict_spots
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.synthetic import synthetic_measurements

from solver_data import table5_like_camera

#: The analytic solver's floor on exact data (mm, mrad; D dimensionless), as documented in
#: solvers/analytic.py and measured by benchmarks/solver_accuracy.py.
ANALYTIC_FLOOR = np.array([2e-5] * 7 + [1e-9] * 2)
EXACT = np.array([1e-6] * 7 + [1e-9] * 2)  # 1e-6 of each unit; D to 1e-9
#: Standard deviations of the note's Table 6 (analytic - global), same order; 0.000 read
#: as 0.0005, the rounding of the printed figure.
TABLE6_STD = np.array([0.0005, 0.001, 0.067, 0.0005, 0.0005, 0.024, 0.097, 0.420e-3, 0.131e-3])


def _data(rng, *, noise=0.0, offset_sigma=0.5):
    cam = table5_like_camera(rng)
    app = note_apparatus(tilt_mrad=rng.normal(0, 3, 3))
    meas, truth = synthetic_measurements(cam, app, seed=int(rng.integers(2**31)),
                                         spot_sigma_um=noise, block_offset_sigma_mm=offset_sigma)
    return cam, app, meas, truth


def test_projection_jacobian_matches_finite_differences(rng):
    cam, app, _, _ = _data(rng)
    x = to_internal(cam)
    s = app.sources_mount().reshape(-1, 3)
    _, J, Js = project(x, s, front=True, centre_um=(1720, 1220))
    for i in range(9):
        h = 1e-6 * max(1.0, abs(x[i])) if i not in (3, 4, 8) else 1e-8
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        num = (project(xp, s, front=True, centre_um=(1720, 1220), want_jacobian=False)[0]
               - project(xm, s, front=True, centre_um=(1720, 1220), want_jacobian=False)[0]) / (2 * h)
        assert np.allclose(J[:, :, i], num, rtol=1e-5, atol=1e-6 * np.abs(num).max()), i


def test_projection_is_the_camera_model(rng):
    for code in (1, -1, 2):
        cam = table5_like_camera(rng).with_(sensor_code=code)
        s = rng.normal(0, 50, (10, 3)) + [10, 17, 1500 * np.sign(code)]
        pred = project(to_internal(cam), s, front=code > 0, centre_um=cam.sensor.centre_um,
                       want_jacobian=False)[0]
        assert np.allclose(pred, cam.image_of(s), atol=1e-9)
        back = from_internal(to_internal(cam), sensor_code=code)
        assert np.allclose(back.constants(), cam.constants(), atol=1e-12)


@pytest.mark.parametrize("fit,tol", [(fit_joint, EXACT), (fit_global, EXACT),
                                     (fit_analytic, ANALYTIC_FLOOR)])
def test_noise_free_recovery(rng, fit, tol):
    for _ in range(10):
        cam, app, meas, _ = _data(rng)
        res = fit(app, meas)
        err = np.abs(res.constants() - cam.constants())
        assert np.all(err < tol), (fit.__name__, err)


def test_note_cameras_recovered_exactly_by_all_three():
    app = note_apparatus()
    for cam in note_cameras():
        meas = Measurements(predict_spots(cam, app, offset_xy_mm=(0.4, -0.3)))
        for fit, tol in ((fit_joint, EXACT), (fit_global, EXACT), (fit_analytic, ANALYTIC_FLOOR)):
            err = np.abs(fit(app, meas).constants() - cam.constants())
            assert np.all(err < tol), (cam.id, fit.__name__, err)


@pytest.mark.slow
def test_analytic_and_global_agree_ten_times_better_than_table6(rng):
    for _ in range(10):
        _, app, meas, _ = _data(rng)
        diff = fit_analytic(app, meas).constants() - fit_global(app, meas).constants()
        assert np.all(np.abs(diff) < TABLE6_STD / 10), diff


def test_successive_approximation_has_the_notes_floor(rng):
    cam, app, meas, _ = _data(rng)
    res = fit_analytic(app, meas, d_method="successive")
    errD = np.abs(res.camera.distortion - cam.distortion)
    # the 0.02 % step bounds the precision: errors of the step's size, not far beyond
    assert np.all(errD < 4e-4) and np.any(errD > 1e-7)


def test_appendix2_distortion_from_one_orientation(rng):
    cam, app, meas, _ = _data(rng)
    for k in range(4):
        D = distortion_appendix2(app, meas.spots_um, k)
        assert np.allclose(D, cam.distortion, atol=2e-4), (k, D, cam.distortion)


def test_global_averages_cancel_the_block_offset(rng):
    cam, app, _, _ = _data(rng)
    for offset in ([0.8, 0.0], [0.0, -0.6], [0.5, 0.5]):
        meas = Measurements(predict_spots(cam, app, offset_xy_mm=offset))
        res = fit_global(app, meas)
        rows = res.diagnostics["rows"]
        # each orientation's pivot is off by about the offset, the averages are not
        assert max(abs(np.array(rows[k][0:2]) - cam.pivot_mm[:2]).max()
                   for k in ("0", "90", "180", "270")) > 0.3
        for k in ("Vertical", "Horizontal", "Average"):
            assert np.allclose(rows[k][0:2], cam.pivot_mm[:2], atol=1e-6), k
        assert np.allclose(res.block_offset_mm, offset, atol=1e-6)


def test_global_average_of_a_d_along_y_keeps_d():
    """A D along the y axis: noise moves each orientation's Dx across 0, where the
    convention Dx >= 0 flips Dy's sign. The average (taken in the internal g, which has no
    fold) keeps Dy: over 30 seeds its error is as the stated sigma says (averaging the
    printed rows gave Dy errors of 6.8e-4 rms, std z 9)."""
    from virtual_bench.core import constants as nine
    from virtual_bench.core.camera import Camera
    rng = np.random.default_rng(11)
    app = note_apparatus()
    z = []
    for seed in range(30):
        c = table5_like_camera(rng)
        cam = Camera(c.pivot_mm, c.axis_mrad, c.ccd_to_pivot_mm, c.ccd_rotation_mrad,
                     [0.0, 1e-3], sensor_code=c.sensor_code)
        meas = synthetic_measurements(cam, app, seed=seed, spot_sigma_um=0.1)[0]
        fit = fit_global(app, meas)
        z.append(nine.difference(fit.constants(), cam.constants()) / fit.sigma)
    z = np.array(z)  # (30, 9)
    assert np.sqrt(np.mean(z[:, 8] ** 2)) < 1.4, z[:, 8]
    assert np.all(np.sqrt(np.mean(z[:, :7] ** 2, axis=0)) < 1.4), z[:, :7]


def test_joint_sigma_matches_the_scatter_over_200_trials():
    rng = np.random.default_rng(7)
    z = []
    for _ in range(200):
        noise = rng.uniform(0.1, 1.0)
        cam, app, meas, _ = _data(rng, noise=noise)
        res = fit_joint(app, meas, reject_sigma=None)
        z.append((res.constants() - cam.constants()) / res.sigma)
    z = np.array(z)  # (200, 9) errors in units of the predicted sigma
    n = len(z)
    assert np.all(np.abs(z.mean(axis=0)) < 3 / np.sqrt(n)), z.mean(axis=0)
    assert np.all(np.abs(z.std(axis=0, ddof=1) - 1) < 0.15), z.std(axis=0, ddof=1)


def test_joint_rejects_an_outlier(rng):
    cam, app, meas, _ = _data(rng, noise=0.3)
    spots = meas.spots_um.copy()
    spots[1, 2, 3] += [40.0, -25.0]
    res = fit_joint(app, Measurements(spots))
    assert len(res.rejected_spots) == 1
    assert res.rejected_spots == ["far 180 deg source index 3"]
    assert np.all(np.isnan(res.residuals_um[1, 2, 3]))
    assert np.all(np.abs(res.constants() - cam.constants()) < 5 * res.sigma)


def test_joint_block_rotation_needs_a_prior_and_is_named_weak(rng):
    cam, app, meas, _ = _data(rng, noise=0.3)
    with pytest.raises(ValueError, match="degenerate with psi"):
        fit_joint(app, meas, fit_rotation=True)
    res = fit_joint(app, meas, fit_rotation=True, rotation_prior_mrad=(0.0, 1e3))
    weakest = res.observability["weakest"][0]["combination"]
    assert "psi" in weakest and "block_rot_mrad" in weakest
    tight = fit_joint(app, meas, fit_rotation=True, rotation_prior_mrad=(0.0, 0.01))
    assert abs(tight.diagnostics["block_rotation_mrad"]) < 0.05


def test_analytic_and_global_sigma_match_their_scatter_over_100_trials():
    # 100 trials: the standard deviation of z is known to ~7 %, so 20 % is a 3-sigma bound
    rng = np.random.default_rng(11)
    z = {"analytic": [], "global": []}
    for _ in range(100):
        cam, app, meas, _ = _data(rng, noise=rng.uniform(0.1, 1.0))
        for name, fit in (("analytic", fit_analytic), ("global", fit_global)):
            res = fit(app, meas)
            z[name].append((res.constants() - cam.constants()) / res.sigma)
    for name, v in z.items():
        v = np.array(v)
        assert np.all(np.abs(v.mean(axis=0)) < 3 / np.sqrt(len(v))), (name, v.mean(axis=0))
        assert np.all(np.abs(v.std(axis=0, ddof=1) - 1) < 0.2), (name, v.std(axis=0, ddof=1))


@pytest.mark.parametrize("fit", [fit_analytic, fit_global, fit_joint])
def test_jacobian_with_respect_to_the_numbers_matches_refits(rng, fit):
    """jacobian_spots against refits with one number moved (central differences): the
    linear propagation of every covariance rests on it."""
    cam, app, meas, _ = _data(rng, noise=0.3)
    res = fit(app, meas) if fit is not fit_joint else fit(app, meas, reject_sigma=None)
    base = meas.to_numbers()
    for i in (0, 17, 38, 63):
        moved = []
        for h in (0.05, -0.05):
            n = base.copy()
            n[i] += h
            r = fit(app, Measurements.from_numbers(n)) if fit is not fit_joint else \
                fit(app, Measurements.from_numbers(n), reject_sigma=None)
            moved.append(np.concatenate([r.constants(), r.block_offset_mm]))
        num = (moved[0] - moved[1]) / 0.1
        scale = np.abs(res.jacobian_spots).max(axis=1) + 1e-12
        assert np.all(np.abs(res.jacobian_spots[:, i] - num) <= 2e-3 * scale), (i, num)


def test_global_fixed_point_is_the_notes_alternation(rng):
    """The Newton solution of each orientation is a fixed point of the note's alternation
    of its two chi-squares: one more alternation does not move it."""
    from solvers.global_fit import _seven_step, _shape_step, fit_orientation
    cam, app, meas, _ = _data(rng, noise=0.3)
    s_m = app.sources_mount()
    for k in range(4):
        x, _, _, _ = fit_orientation(app, meas.spots_um, k, to_internal(cam), sensor_code=1)
        args = (s_m[:, k].reshape(-1, 3), meas.spots_um[:, k].reshape(-1, 2), True, (1720, 1220))
        again = _seven_step(_shape_step(x, *args), *args)
        assert np.allclose(again, x, rtol=0, atol=1e-9 * np.maximum(np.abs(x), 1e-3)), k


@pytest.mark.slow
def test_errors_in_variables_joint_fit_is_honest_under_apparatus_errors():
    """Measurements made in a true apparatus that differs from the measured one by errors
    drawn at the stated specs (CMM, seating, block, rotation): the joint fit with those
    errors as nuisances states sigmas that cover its errors (z ~ N(0, 1)), where the plain
    joint fit's own residual-based sigma does not."""
    from virtual_bench.core.apparatus_errors import (N_PARAMETERS, ApparatusSpec,
                                                     parameter_sigmas, perturbed)
    rng = np.random.default_rng(21)
    spec = ApparatusSpec(rotation_mrad=0.05)
    z, z_plain = [], []
    for _ in range(60):
        cam, app = table5_like_camera(rng), note_apparatus(tilt_mrad=rng.normal(0, 3, 3))
        true_app = perturbed(app, rng.normal(0, 1, N_PARAMETERS) * parameter_sigmas(spec))
        meas, _ = synthetic_measurements(cam, true_app, seed=int(rng.integers(2**31)),
                                         spot_sigma_um=0.15, block_offset_sigma_mm=0.3)
        res = fit_joint(app, meas, apparatus_prior=spec, spot_sigma_um=0.15)
        z.append((res.constants() - cam.constants()) / res.sigma)
        plain = fit_joint(app, meas)
        z_plain.append((plain.constants() - cam.constants()) / plain.sigma)
    z = np.array(z)  # (60, 9)
    # the plain fit scales its sigma by residuals that are the CMM's systematic errors
    assert np.median(np.array(z_plain).std(axis=0, ddof=1)[[0, 1, 2, 5]]) < 0.5
    assert np.all(np.abs(z.mean(axis=0)) < 3.5 / np.sqrt(len(z))), z.mean(axis=0)
    assert np.all(np.abs(z.std(axis=0, ddof=1) - 1) < 0.3), z.std(axis=0, ddof=1)


def test_gauss_newton_settles_at_levenberg_marquardts_minimum(rng):
    """The errors-in-variables fit, whose Gauss-Newton steps end in a cost that moves by
    its rounding: it settles there (no fall back to Levenberg-Marquardt), at the minimum
    MINPACK finds from the same start to 1e-6 of each parameter's sigma."""
    from scipy.optimize import least_squares
    from solvers import fitting
    from solvers.analytic import start_camera
    from solvers.joint_apparatus import _Problem
    from virtual_bench.core.apparatus_errors import ApparatusSpec
    settled = 0
    for _ in range(6):
        cam, app, meas, _ = _data(rng, noise=0.3)
        prob = _Problem(app, meas.spots_um, 0.3, 1, ApparatusSpec(rotation_mrad=0.05))
        use = np.ones(32, bool)
        fun, jac = (lambda p: prob.residuals(p, use)), (lambda p: prob.jacobian(p, use))
        x0 = np.concatenate([to_internal(start_camera(app, meas)), np.zeros(prob.nz.n)])
        x, ok = fitting.gauss_newton(fun, jac, x0.copy())
        settled += ok
        lm = least_squares(fun, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15,
                           gtol=1e-15, max_nfev=400).x
        sigma = np.sqrt(np.diag(np.linalg.pinv(jac(lm).T @ jac(lm))))
        assert np.all(np.abs(fitting.minimise(fun, jac, x0) - lm) < 1e-6 * sigma)
    assert settled >= 3  # most settle by themselves; the rest go on from their best point


def test_an_apparatus_nuisance_is_built_once_per_apparatus_and_spec():
    """The same object for an equal apparatus and spec (fits only read it), another for
    another spec or apparatus, and what a fresh build gives."""
    from solvers.nuisance import ApparatusNuisance, apparatus_nuisance
    from virtual_bench.core.apparatus_errors import ApparatusSpec
    spec = ApparatusSpec(rotation_mrad=0.05)
    a = apparatus_nuisance(note_apparatus(), spec)
    assert apparatus_nuisance(note_apparatus(), ApparatusSpec(rotation_mrad=0.05)) is a
    assert apparatus_nuisance(note_apparatus(), ApparatusSpec()) is not a
    assert apparatus_nuisance(note_apparatus(tilt_mrad=[0.0, 1.0, 0.0]), spec) is not a
    fresh = ApparatusNuisance(note_apparatus(), spec)
    assert a.names == fresh.names and np.array_equal(a.jacobian, fresh.jacobian)
    assert np.array_equal(a.L, fresh.L)


def test_normal_inverse_is_the_inverse_and_the_pseudo_inverse_where_singular():
    """A positive definite normal matrix: its inverse (Cholesky) to rounding; a singular
    one (a column nothing determines): numpy's pseudo-inverse."""
    from solvers.fitting import normal_inverse
    rng = np.random.default_rng(4)
    J = rng.normal(size=(80, 12)) * np.logspace(0, 4, 12)
    A = J.T @ J
    np.testing.assert_allclose(normal_inverse(A) @ A, np.eye(12), atol=1e-8)
    assert np.array_equal(normal_inverse(A), normal_inverse(A).T)
    J[:, 3] = 0.0
    B = J.T @ J
    np.testing.assert_array_equal(normal_inverse(B), np.linalg.pinv(B))


def _mount_covariance_by_transforms(balls, spec):
    """The CMM's part of a mount's prior covariance, frame by frame with core.frames's
    Transforms: C = T_moved^-1 T for each ball coordinate moved, as (rotation vector mrad,
    translation mm), differenced (the batched code's independent check)."""
    from solvers.nuisance import STEP
    from virtual_bench.core.frames import mount_frame
    T = mount_frame(*balls)
    J = np.empty((6, 9))
    for i in range(9):
        moved = balls.reshape(-1).copy()
        moved[i] += STEP
        C = mount_frame(*moved.reshape(3, 3)).inverse().compose(T)
        rot = np.array([C.R[2, 1] - C.R[1, 2], C.R[0, 2] - C.R[2, 0], C.R[1, 0] - C.R[0, 1]])
        J[:, i] = np.concatenate([rot / 2 * 1e3, C.t]) / STEP
    return J @ J.T * spec.cmm_repeatability_mm ** 2


def test_mount_prior_covariance_kept_is_the_one_computed():
    """The mount prior's covariance, kept per balls and spec (a budget rebuilds the
    nuisance for every draw), equals the one computed afresh, and the caller's copy is
    its own; other balls or another spec get their own. Computed for several mounts as one
    batch, each equals the frame-by-frame computation with Transforms."""
    from dataclasses import replace

    from solvers import nuisance
    from virtual_bench.core.apparatus_errors import ApparatusSpec
    all_balls = note_apparatus().balls_global[:4]
    balls = all_balls[1]
    spec = ApparatusSpec(seating_mm=0.0, seating_mrad=0.0)  # the CMM's part alone
    first = nuisance.mount_prior_covariance(balls, spec)
    assert np.array_equal(first, nuisance._mount_prior_covariances(balls[None], spec)[0])
    first[0, 0] = -1.0
    assert nuisance.mount_prior_covariance(balls, spec)[0, 0] > 0
    wider = replace(spec, cmm_repeatability_mm=2 * spec.cmm_repeatability_mm)
    assert np.allclose(nuisance.mount_prior_covariance(balls, wider),
                       4 * nuisance._mount_prior_covariances(balls[None], spec)[0],
                       rtol=1e-12, atol=0)
    batch = nuisance.mount_prior_covariances(all_balls, spec)
    for k in range(4):
        by_hand = _mount_covariance_by_transforms(all_balls[k], spec)
        np.testing.assert_allclose(batch[k], by_hand, rtol=1e-6,
                                   atol=1e-9 * np.abs(by_hand).max())


def test_analytic_sigma_of_a_d_near_zero_is_the_joint_fits_and_predicts_freiburg():
    """A true D of 0 (the convention Dx >= 0 flips Dy's sign where Dx crosses 0): over
    100 seeds of exact model spots with white noise, the size of the analytic method's
    propagated D sigma stays within 1.5x of the joint fit's (it was 62-79x on 3 seeds,
    its Jacobian taken across the flip), and its covariance predicts the 4.4 m Freiburg sagitta it measures
    against the truth (it predicted 5x)."""
    from solvers import linear
    from virtual_bench.core.camera import Camera
    from virtual_bench.lab.accuracy import _distinct, evaluate, freiburg_setups, predicted
    app, base = note_apparatus(), note_cameras()[0]
    c = base.constants()
    c[7:9] = 0.0
    truth = Camera.from_constants(c, sensor_code=base.sensor_code)
    pts, rows = _distinct(freiburg_setups()["freiburg_4m"])
    points = truth.pivot_mm + np.array(pts)
    obs = {"points": points, "spots": truth.image_of(points), "pairs": rows}
    ratio, measured, stated = [], [], []
    for seed in range(100):
        meas, _ = synthetic_measurements(truth, app, seed=seed, spot_sigma_um=0.065)
        a = linear.set_covariance(fit_analytic(app, meas, sensor_code=truth.sensor_code),
                                  linear.diagonal(0.065))
        j = linear.set_covariance(fit_joint(app, meas, sensor_code=truth.sensor_code),
                                  linear.diagonal(0.065))
        ratio.append(np.hypot(*a.sigma[7:9]) / np.hypot(*j.sigma[7:9]))  # D's size
        measured.append(evaluate(a.camera, obs).sagitta_rms_urad)
        stated.append(predicted(a.camera, a.covariance, obs, spot_sigma_um=0.0
                                ).sagitta_rms_urad)
    assert max(ratio) < 1.5  # measured 1.14 at most
    assert 0.8 < np.sqrt(np.mean(np.square(stated)) / np.mean(np.square(measured))) < 1.25
