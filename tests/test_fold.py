"""D's fold's bias of F (solvers.fold), against truths computed without it: the Rice
distribution's mean (scipy), and seeded Monte Carlo draws through the nonlinear map of
solvers.projection.from_internal."""
import numpy as np
import pytest
import scipy.stats

from virtual_bench.core.camera import Camera

from solvers.fold import f_bias_at, fold_bias, g_covariance, norm_bias
from solvers.projection import from_internal, to_internal


def _camera(distortion=(2e-3, -1e-3)) -> Camera:
    return Camera(pivot_mm=[1.0, -2.0, -10.0], axis_mrad=[3.0, -4.0], ccd_to_pivot_mm=75.0,
                  ccd_rotation_mrad=1.5, distortion=list(distortion), sensor_code=1)


@pytest.mark.parametrize("mean_sigmas", [0.0, 0.5, 2.0, 6.0])
def test_norm_bias_is_the_rice_mean_for_an_isotropic_covariance(mean_sigmas):
    s = 0.03  # mm
    expected = scipy.stats.rice(mean_sigmas, scale=s).mean() - mean_sigmas * s
    got = norm_bias(np.array([0.6, 0.8]) * mean_sigmas * s, np.eye(2) * s**2)
    assert got == pytest.approx(expected, rel=1e-3, abs=1e-7)


def test_norm_bias_of_an_anisotropic_covariance_matches_seeded_draws():
    rng = np.random.default_rng(7)  # seeded: the draws are the test's truth
    C = np.array([[4e-4, 1.5e-4], [1.5e-4, 1e-4]])  # (2, 2) mm^2
    g = np.array([0.005, -0.01])  # (2,) mm
    e = rng.multivariate_normal(np.zeros(2), C, size=400_000)  # (n, 2)
    norms = np.hypot(*(g + e).T)
    se = norms.std() / np.sqrt(len(norms))
    assert abs(norm_bias(g, C) - (norms.mean() - np.hypot(*g))) < 4 * se


def test_g_covariance_inverts_the_constants_map():
    """Draw internal parameters about a camera, map each to constants (nonlinear), and
    recover the draws' g covariance from the constants' sample covariance."""
    rng = np.random.default_rng(11)
    cam = _camera()
    theta = to_internal(cam)  # (9,)
    sig = np.array([1e-3, 1e-3, 1e-2, 1e-6, 1e-6, 2e-3, 1e-4, 2e-4, 1e-6])  # (9,)
    draws = theta + rng.normal(size=(20_000, 9)) * sig  # (n, 9)
    consts = np.array([from_internal(t, sensor_code=1).constants() for t in draws])  # (n, 9)
    C_g = g_covariance(cam, np.cov(consts, rowvar=False))
    np.testing.assert_allclose(np.sqrt(np.diag(C_g)), sig[6:8], rtol=0.03)
    assert abs(C_g[0, 1]) < 0.05 * sig[6] * sig[7]


def test_fold_bias_is_the_mean_shift_of_F_at_a_true_D_of_zero():
    """F = G - |g| of draws of g about 0 (through from_internal) is lower than the true F by
    what fold_bias states were the true D 0; F's bias at a large fitted D is near 0."""
    rng = np.random.default_rng(3)
    zero = _camera((0.0, 0.0))
    theta = to_internal(zero)
    C = np.zeros((9, 9))
    C[7, 7] = C[8, 8] = (2 * 0.02 / theta[5]) ** 2  # var(D) of a 0.02 mm sigma of g
    fb = fold_bias(zero, C)
    draws = np.tile(theta, (100_000, 1))
    draws[:, 6:8] += rng.normal(size=(100_000, 2)) * 0.02
    F = np.array([from_internal(t, sensor_code=1).ccd_to_pivot_mm for t in draws[:20_000]])
    shift, se = F.mean() - zero.ccd_to_pivot_mm, F.std() / np.sqrt(len(F))
    assert fb["F_mm_at_zero_D"] < 0
    assert abs(fb["F_mm_at_zero_D"] - shift) < 4 * se
    assert fb["F_mm_at_zero_D"] == pytest.approx(-0.02 * np.sqrt(np.pi / 2), rel=1e-3)
    far = _camera((0.02, 0.0))  # |g| = 0.75 mm, far beyond a 0.02 mm sigma
    b = f_bias_at(far.distortion, far, np.diag([0, 0, 0, 0, 0, 0, 0, 1e-7, 1e-7]))
    assert -1e-3 < b < 0


def test_fold_bias_is_none_for_a_fit_with_d_fixed():
    C = np.diag([1e-2, 1e-2, 1.0, 1e-2, 1e-2, 1e-2, 1e-2, 0.0, 0.0])
    assert fold_bias(_camera((0.0, 0.0)), C) is None


def test_fold_bias_is_none_for_a_covariance_that_holds_nan():
    """A covariance with NaN (a method that stated none) gives no figure, not NaN."""
    assert fold_bias(_camera(), np.full((9, 9), np.nan)) is None
