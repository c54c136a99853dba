"""The true nine constants of figured benches (scenes.truth): route A (first-order theory)
against Optics.ideal_camera, against hand-derived paraxial formulas, against route B (the
local fit of the float64 tracer's map); and noise-free renders fitted by the joint method
against the truth. No Mitsuba needed (the reference tracer renders)."""
import numpy as np
import pytest

from conftest import ideal_bench
from scenes.first_order import first_order_camera
from scenes.optics import Optics
from scenes.render import BenchRenderer
from scenes.truth import camera_truth, truth_for_sources
from solvers.joint import fit_joint
from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES, Measurements
from virtual_bench.core.bench import default_bench

LAM_MM = 875e-6


@pytest.mark.parametrize("changes", [
    {}, {"camera__stop__distance_behind_lens_mm": 4.0, "camera__stop__offset_mm": [0.4, -0.3]},
    {"camera__fold__ccd_rotation_mrad": 30.0, "camera__fold__ccd_shift_mm": [0.3, -0.2]},
    {"camera__mirror2__decentre_mm": [1.0, -0.5]}])
def test_both_routes_reproduce_the_ideal_camera(changes):
    op = Optics.from_bench(ideal_bench(**changes))
    exact = op.ideal_camera()
    a = first_order_camera(op).camera
    assert np.allclose(a.constants(), exact.constants(), rtol=0, atol=1e-9)
    t = camera_truth(op)
    assert t.model_error_um < 1e-4  # an ideal camera is the nine-constant model
    # route B holds the light's weighting over the pupil (cos / r^2 of a point source):
    # it moves the images by ~3e-4 um, which a pivot ~1.7 um further back absorbs
    assert t.image_rms_um(exact) < 1e-3
    assert np.allclose(t.camera.constants()[[0, 1, 3, 4, 6, 7, 8]],
                       exact.constants()[[0, 1, 3, 4, 6, 7, 8]], atol=1e-5)


def _paraxial_lever(bench, mirror: int) -> float:
    """(d - g)(alpha - d) / (alpha - g): how a deflection per unit height at a mirror at
    unfolded distance d scales the image, for a thin lens with the stop g behind it and
    the CCD at alpha (the chief ray's height at the mirror over its height at the CCD,
    times the mirror-to-CCD distance)."""
    fold, g = bench["camera.fold"], bench["camera.stop"]["distance_behind_lens_mm"]
    d = fold["mirror1_distance_mm"] + (mirror - 1) * fold["mirror_separation_mm"]
    alpha = fold["ccd_path_mm"]
    return (d - g) * (alpha - d) / (alpha - g)


@pytest.mark.parametrize("mirror", [1, 2])
def test_quadratic_figures_give_the_coddington_distortion(mirror):
    """A hand-made case: a cylinder across the fold plane (curvature k = 2 lambda s / h^2)
    has power P_t = 2 k / cos(45) in the fold plane and gives D = P_t L (image y); a
    sphere gives P_t and P_s = 2 k cos(45): D = (P_t - P_s) L along image x and F scaled
    by 1 - P_t L. L: `_paraxial_lever`. Both routes within 1 % of these."""
    c45 = np.sqrt(0.5)
    base = ideal_bench()
    L = _paraxial_lever(base, mirror)
    F0 = Optics.from_bench(base).ideal_camera().ccd_to_pivot_mm
    k = 2 * LAM_MM / 5.0 ** 2  # one wave at the edge, h = 5 mm
    cases = [({f"camera__mirror{mirror}__sag_cylindrical_waves": -1.0}, [0.0, 2 * k / c45 * L],
              0.0),
             ({f"camera__mirror{mirror}__sag_spherical_waves": 1.0},
              [(2 * k / c45 - 2 * k * c45) * L, 0.0], -2 * k / c45 * L)]
    for changes, D, dF in cases:
        t = camera_truth(Optics.from_bench(ideal_bench(**changes)))
        for cam in (t.first_order.camera, t.camera):
            got = cam.distortion * np.sign(cam.distortion @ np.array(D))
            assert np.allclose(got, D, atol=0.01 * np.linalg.norm(D)), (changes, got, D)
            assert abs(cam.ccd_to_pivot_mm / F0 - 1 - dF) < 0.01 * abs(2 * k / c45 * L)


FIGURED = {
    "cylinder m1": {"camera__mirror1__sag_cylindrical_waves": 1.0},
    "cylinder m2": {"camera__mirror1__sag_cylindrical_waves": 0.0,
                    "camera__mirror2__sag_cylindrical_waves": -1.0,
                    "camera__mirror2__cylinder_axis_deg": 30.0},
    "sphere m1": {"camera__mirror1__sag_cylindrical_waves": 0.0,
                  "camera__mirror1__sag_spherical_waves": 1.0},
    "sphere m2": {"camera__mirror1__sag_cylindrical_waves": 0.0,
                  "camera__mirror2__sag_spherical_waves": -1.0},
    "astigmatism": {"camera__mirror2__zernike_waves": {"Z5": 0.5, "Z6": -0.3}},
    "coma": {"camera__mirror1__zernike_waves": {"Z8": 0.5, "Z7": 0.2}},
    "tilts": {"camera__mirror1__tilt_mrad": [1.0, 0.5], "camera__mirror2__tilt_mrad": [-0.5, 0.8],
              "camera__mirror2__decentre_mm": [0.5, 0.0]},
    "filter": {"camera__filter__wedge_mrad": 3.0,
               "camera__filter__front_zernike_waves": {"Z4": 1.0, "Z6": 0.5}},
}

#: What first-order theory leaves out of the thick lens: the third-order aberrations
#: that move a defocused spot's centroid (coma, pupil aberration); measured 0.034 um RMS
#: over the field on the default bench with flat mirrors (the reference row of
#: benchmarks/figure_terms.py, "routes").
LENS_THIRD_ORDER_UM = 0.04


@pytest.mark.parametrize("name", sorted(FIGURED))
def test_the_two_routes_agree_within_the_model_error(name):
    t = camera_truth(Optics.from_bench(default_bench().with_values(**FIGURED[name])))
    # the theory is the tangent of the map at the field's centre, the fit its best line
    # over the field: they part by about what the map holds beyond a line
    assert t.routes_rms_um <= 2 * t.model_error_um + LENS_THIRD_ORDER_UM, \
        (t.routes_rms_um, t.model_error_um)
    a, b = t.first_order.camera.distortion, t.camera.distortion
    if t.model_error_um < 0.05:  # a near-linear map: D itself agrees to 1 % (or 2e-5)
        assert np.linalg.norm(np.abs(a) - np.abs(b)) <= 0.01 * np.linalg.norm(b) + 2e-5


def noise_free_spots(R, n_rays):
    """The 64 numbers (2, 4, 4, 2) um: each data source's fast light centroid."""
    out = np.zeros((2, 4, 4, 2))
    for i, r in enumerate(RANGE_NAMES):
        for k, o in enumerate(ORIENTATIONS_DEG):
            for j, sid in enumerate(R.source_ids):
                out[i, k, j] = R.spot(o, r, sid, n_rays=n_rays, seed=1 + k + 4 * j + 16 * i,
                                      pixels=False).centroid_um
    return out


def joint_fit_within_model_error(bench, n_rays, tracer="reference"):
    """Noise-free renders fitted by the joint method: the fitted camera's images differ
    from the truth's, over the truth's grid, by no more than twice the model error plus
    3 times what the fit's own residuals imply for nine constants from 64 numbers."""
    R = BenchRenderer(bench, tracer=tracer, source="uniform")
    fit = fit_joint(R.apparatus, Measurements(noise_free_spots(R, n_rays)), reject_sigma=None)
    t = truth_for_sources(R.optics, R.data_sources_mount())
    noise = 3 * fit.rms_residual_um * np.sqrt(9 / 64)
    d = nine.difference(fit.constants(), t.camera.constants())
    assert t.image_rms_um(fit.camera) <= 2 * t.model_error_um + noise, \
        (t.image_rms_um(fit.camera), t.model_error_um, fit.rms_residual_um, nine.printed(d))
    return t, fit, d


FAST = ("cylinder m1", "coma")


@pytest.mark.parametrize("name", [n if n in FAST else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(set(FIGURED) - {"tilts", "filter"})])
def test_noise_free_renders_fitted_by_the_joint_method_agree_with_the_truth(name):
    bench = default_bench().with_values(**FIGURED[name])
    t, fit, d = joint_fit_within_model_error(bench, 2 ** 14 if name in FAST else 2 ** 15)
    assert abs(d[5]) < 0.05 and np.abs(d[7:9]).max() < 1e-4  # F to 50 um, D to 1e-4


@pytest.mark.slow
def test_noise_free_renders_of_a_height_map_agree_with_the_truth(tmp_path):
    a = np.linspace(-6, 6, 121)
    heights_nm = 150 * np.sin(0.8 * a)[None, :] * np.cos(0.5 * a)[:, None] + 40 * a[None, :] ** 2 / 36
    np.save(tmp_path / "m2.npy", heights_nm)
    bench = default_bench().with_values(camera__mirror2__height_map_file=str(tmp_path / "m2.npy"))
    t, fit, d = joint_fit_within_model_error(bench, 2 ** 13)
    assert t.model_error_um > 0  # the map is not a quadratic: the truth says so


@pytest.mark.slow
@pytest.mark.parametrize("name", ["coma", "astigmatism", "sphere m2"])
def test_mitsuba_renders_fitted_by_the_joint_method_agree_with_the_truth(name, mitsuba_variant):
    """The same with Mitsuba's forward tracer rendering the light centroids."""
    t, fit, d = joint_fit_within_model_error(default_bench().with_values(**FIGURED[name]),
                                             2 ** 16, tracer="mitsuba")
    assert abs(d[5]) < 0.05 and np.abs(d[7:9]).max() < 1e-4
