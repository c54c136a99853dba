"""The float64 reference tracer against exact optics (no Mitsuba needed)."""
import numpy as np
import pytest

from conftest import ideal_bench
from scenes.optics import Optics
from scenes.rays import Hole, source_rays
from scenes.reference import _refract, centroid_um, trace_reference
from virtual_bench.core.bench import default_bench
from virtual_bench.core.frames import Transform


def hole_for(bench, optics, k, r, s):
    app = bench.apparatus()
    T: Transform = app.T_global_mount(k)
    p = app.sources_mount()[r, k, s]
    return Hole.for_source(optics, p, T.R.T @ np.diag([1.0, 1.0, -1.0]))


def test_fresnel_and_snell():
    d = np.array([[0.0, 0.0, -1.0], [0.0, np.sin(0.5), -np.cos(0.5)]])
    n = np.array([[0.0, 0.0, 1.0]] * 2)
    t, T, ok = _refract(d, n, 1.0, 1.5)
    assert ok.all() and np.isclose(T[0], 1 - (0.5 / 2.5) ** 2)
    assert np.isclose(np.hypot(t[1, 0], t[1, 1]), np.sin(0.5) / 1.5)
    _, _, ok = _refract(np.array([[0.0, np.sin(1.2), -np.cos(1.2)]]), n[:1], 1.5, 1.0)
    assert not ok[0]  # total internal reflection


@pytest.mark.parametrize("gamma,b", [(0.0, [0.0, 0.0]), (3.0, [0.3, -0.2]), (6.0, [-0.5, 0.4])])
def test_ideal_camera_is_exact_and_appendix_one_holds(gamma, b):
    bench = ideal_bench(camera__stop__distance_behind_lens_mm=gamma, camera__stop__offset_mm=b)
    op = Optics.from_bench(bench)
    cam = op.ideal_camera()
    sm = bench.apparatus().sources_mount()
    for k, r in ((1, 0), (3, 1)):
        h = hole_for(bench, op, k, r, 2)
        c = np.array([centroid_um(trace_reference(op, source_rays(op, h, n_rays=2 ** 18, seed=s)))
                      for s in range(4)])  # (4, 2) um
        err = np.abs(c.mean(axis=0) - cam.image_of(sm[r, k, 2]))
        sem = c.std(axis=0, ddof=1) / 2  # standard error of the mean of 4
        assert np.all(err < 4 * sem), (err, sem)
        assert np.all(sem < 0.01)  # and the sampling is fine enough to mean something
    if gamma:  # Appendix I: the pivot moves back by gamma / (1 - gamma / f)
        f = bench["camera.lens"]["focal_length_mm"]
        L = np.array(bench["camera.lens"]["centre_mount_mm"])
        assert np.isclose(L[2] - cam.pivot_mm[2], gamma / (1 - gamma / f))
        assert np.allclose(cam.pivot_mm[:2] - L[:2], np.array(b) * f / (f - gamma))


def test_ideal_camera_refuses_real_optics():
    with pytest.raises(ValueError, match="thick"):
        Optics.from_bench(default_bench()).ideal_camera()


def test_warped_mirror_surface_and_its_normal():
    op = Optics.from_bench(default_bench().with_values(camera__mirror1__sag_spherical_waves=2.0))
    m = op.mirrors[0]
    p, n = m.surface(np.array([m.half_mm, 0.0]), np.array([0.0, 0.0]))
    lam_mm = default_bench().wavelength_nm * 1e-6
    sag = (p[0] - m.centre) @ m.n
    assert np.isclose(sag, 2.0 * lam_mm + 1.0 * lam_mm * 0)  # cylinder axis 0: no sag along u
    assert np.isclose((p[1] - m.centre) @ m.n, 0.0)
    # the normal tilts by the slope 2 s / h at the edge
    assert np.isclose(n[0] @ m.u, -2 * sag / m.half_mm, rtol=1e-6)


def test_default_bench_spots_land_where_a_camera_of_the_note_would_see_them():
    bench = default_bench()
    op = Optics.from_bench(bench)
    res = trace_reference(op, source_rays(op, hole_for(bench, op, 0, 0, 0), n_rays=2 ** 14, seed=1))
    assert res["ok"].mean() > 0.3
    c = centroid_um(res)
    assert op.sensor.contains_um(c) and 300 < np.ptp(res["image_um"][res["ok"]][:, 0]) < 600
