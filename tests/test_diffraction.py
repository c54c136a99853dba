"""Scalar diffraction from the exit pupil (scenes.diffraction) against theory: the Airy
pattern in focus, the defocus of a thin lens, rays as the wavefront's normals, the
centroid theorem; and the diffracted render's flux and light centroid."""
import numpy as np
import pytest
from scipy.special import j1

import scenes.diffraction as D
from conftest import ideal_bench
from scenes.render import BenchRenderer
from virtual_bench.core.bench import default_bench

LAM_NM = 875.0


def _source_on_axis(op, distance_mm):
    """A point source on the optical axis at distance_mm in front of the lens (optics
    frame)."""
    return np.array([*op.stop_centre_mm * 0, distance_mm])


def test_in_focus_pupil_gives_the_airy_pattern():
    """A thin lens focused exactly on the CCD (source at 1/(1/f - 1/alpha)): the pattern
    is (2 J1(v) / v)^2 with v = pi D r / (lambda R), D the stop's diameter, R the stop's
    distance to the CCD (theory, not the code's scaling)."""
    R = BenchRenderer(ideal_bench(), tracer="reference", source="uniform")
    op = R.optics
    f, alpha = op.lens["focal_length_mm"], -op.ccd_virtual_mm[2]
    wf = D.wavefront(op, _source_on_axis(op, 1 / (1 / f - 1 / alpha)))
    assert np.ptp(wf.opd_mm[wf.amplitude > 0]) < 0.01 * LAM_NM * 1e-6  # a flat wavefront
    Pd, _, off, info = D.psf_pair(wf, [LAM_NM], [1.0], 1.0)
    v = np.pi * 2 * op.stop_radius_mm * np.abs(off) * 1e-3 / (LAM_NM * 1e-6 * wf.radius_mm)
    airy = np.where(v > 0, (2 * j1(v) / np.where(v > 0, v, 1)) ** 2, 1.0)
    cut = Pd[len(off) // 2] / Pd.max()  # the row through the centre
    assert np.abs(cut - airy).max() < 0.01
    first_zero = 1.22 * LAM_NM * 1e-3 * wf.radius_mm / (2 * op.stop_radius_mm)  # um
    inner = np.abs(off) < first_zero * 1.3
    assert abs(np.abs(off[inner][np.argmin(cut[inner])]) - first_zero) <= 1.0


def test_a_thin_lens_out_of_focus_has_the_defocus_of_its_conjugates():
    """W(xi) = xi^2 / 2 (1 / R - 1 / z) for an image at z behind the stop and the
    reference sphere of radius R (thin lens, source on the axis at 1.2 m)."""
    R = BenchRenderer(ideal_bench(), tracer="reference", source="uniform")
    op = R.optics
    f, s = op.lens["focal_length_mm"], 1200.0
    z = 1 / (1 / f - 1 / s) + op.stop_z_mm  # image distance from the stop
    wf = D.wavefront(op, _source_on_axis(op, s))
    X, Y = np.meshgrid(wf.xi_mm, wf.xi_mm)
    want = (X ** 2 + Y ** 2) / 2 * (1 / wf.radius_mm - 1 / z)
    inside = wf.amplitude > 0
    err = (wf.opd_mm - want)[inside] / (LAM_NM * 1e-6)  # waves
    assert np.abs(want[inside]).max() / (LAM_NM * 1e-6) > 0.3  # the test sees defocus
    assert np.abs(err - err.mean()).max() < 2e-3


@pytest.mark.parametrize("changes", [{}, {"camera__mirror1__zernike_waves": {"Z8": 1.0}}])
def test_the_rays_are_the_wavefronts_normals(changes):
    """Landing = R grad W (the rays from the float64 tracer, W from its optical paths):
    the two descriptions of the pupil agree (default bench: thick lens, filter, figure)."""
    R = BenchRenderer(default_bench().with_values(**changes), tracer="reference",
                      source="uniform")
    wf = D.wavefront(R.optics, R.hole(0, "far", 6).centre)
    g = np.gradient(wf.opd_mm, wf.xi_mm[1] - wf.xi_mm[0])  # [d/dy, d/dx]
    a = wf.amplitude > 0.9 * np.median(wf.amplitude[wf.amplitude > 0])
    inner = a & np.roll(a, 1, 0) & np.roll(a, -1, 0) & np.roll(a, 1, 1) & np.roll(a, -1, 1)
    land = (wf.landing_um - wf.chief_um)[inner]
    pred = np.stack([g[1], g[0]], -1)[inner] * wf.radius_mm * 1000
    assert np.sqrt(np.mean((pred - land) ** 2)) < 0.005 * np.sqrt(np.mean(land ** 2))


def test_the_pattern_centroid_is_the_mean_ray_and_the_window_is_all_that_moves_it():
    """In paraxial optics the centroid of |FT(pupil)|^2 is the mean ray: the raw shift of
    P_d from P_g shrinks as the window grows (coma: asymmetric wings), and after
    centring it is gone."""
    R = BenchRenderer(default_bench().with_values(camera__mirror1__zernike_waves={"Z8": 1.0}),
                      tracer="reference", source="uniform")
    wf = D.wavefront(R.optics, R.hole(0, "near", 5).centre)
    shifts = []
    for wing in (12, 48, 96):
        old, D.WING_PX = D.WING_PX, wing
        try:
            Pd, Pg, off, info = D.psf_pair(wf, [LAM_NM], [1.0], 2.5)
        finally:
            D.WING_PX = old
        shifts.append(np.hypot(*info["raw_centroid_shift_um"]))
        assert np.hypot(*info["left_shift_um"]) < 1e-3
        assert info["window_share"] > 0.95
    assert shifts[0] > shifts[1] > shifts[2] and shifts[2] < 0.1 * shifts[0]


def _first_moment_um(corr_px, roi):
    """The first moment of a per-pixel image (pixel centres), um."""
    t, l, b, r = roi
    jj, ii = np.mgrid[t:b + 1, l:r + 1]
    return np.array([((ii + 0.5) * corr_px).sum(), ((jj + 0.5) * corr_px).sum()]) * 10.0


@pytest.mark.parametrize("changes", [{}, {"camera__mirror1__zernike_waves": {"Z8": 1.0}},
                                     {"source_block__led__bandwidth_nm": 37.0}])
def test_diffraction_keeps_the_spots_flux_and_light_centroid(changes):
    bench = default_bench().with_values(**changes)
    geo = BenchRenderer(bench, tracer="reference", source="uniform", diffraction=False)
    wave = BenchRenderer(bench, tracer="reference", source="uniform")
    a = geo.spot(90, "far", 7, n_rays=2 ** 14, seed=2)
    b = wave.spot(90, "far", 7, n_rays=2 ** 14, seed=2)
    assert np.allclose(a.centroid_um, b.centroid_um)  # the fast path is the rays'
    assert abs(b.electrons.sum() / a.electrons.sum() - 1) < 1e-6
    # the correction's own first moment, per unit flux: the light centroid's move
    corr = wave.diffraction.correction(wave.hole(90, "far", 7), wave.radiance, b.roi)
    moment = _first_moment_um(corr, b.roi)
    assert np.abs(moment).max() < 0.002, moment
    assert abs(corr.sum()) < 1e-6  # the kernel is kept in float32
    # and it changes the spot: a lower, wider peak
    assert b.electrons.max() < 0.95 * a.electrons.max()


def test_the_warm_aim_reaches_what_a_full_one_does(monkeypatch):
    """The wavefront's second aim starts from the first's rays (`WARM`, two steps): its
    pupil (optical paths, amplitudes, landings) against the same aim run to convergence
    from there (eight steps), default bench with a figured mirror: the same to rounding
    (1e-6 waves of path)."""
    R = BenchRenderer(default_bench().with_values(camera__mirror1__zernike_waves={"Z8": 1.0}),
                      tracer="reference", source="uniform")
    p = R.hole(90, "near", 7).centre
    warm = D.wavefront(R.optics, p)
    monkeypatch.setattr(D, "WARM", {"iterations": 8})
    full = D.wavefront(R.optics, p)
    assert np.abs(warm.opd_mm - full.opd_mm).max() < 1e-6 * LAM_NM * 1e-6
    assert np.abs(warm.amplitude - full.amplitude).max() < 1e-8
    assert np.abs(warm.landing_um - full.landing_um).max() < 1e-6
