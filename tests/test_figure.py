"""Surface figures (scenes.figure) and the figured surfaces both tracers trace."""
import numpy as np
import pytest

from scenes.figure import HeightMap, Zernike, noll_nm
from scenes.optics import Optics
from scenes.rays import Hole, source_rays
from scenes.reference import _figured, trace_reference
from virtual_bench.core.bench import default_bench


def test_noll_indices_and_zernike_forms():
    assert [noll_nm(j) for j in range(1, 12)] == [
        (0, 0), (1, 1), (1, -1), (2, 0), (2, -2), (2, 2), (3, -1), (3, 1), (3, -3), (3, 3),
        (4, 0)]
    a, b = np.array([0.3, -0.7, 0.1]), np.array([0.4, 0.2, -0.9])
    r, th = np.hypot(a, b), np.arctan2(b, a)
    forms = {4: np.sqrt(3) * (2 * r ** 2 - 1), 6: np.sqrt(6) * r ** 2 * np.cos(2 * th),
             7: np.sqrt(8) * (3 * r ** 3 - 2 * r) * np.sin(th),
             11: np.sqrt(5) * (6 * r ** 4 - 6 * r ** 2 + 1),
             12: np.sqrt(10) * (4 * r ** 4 - 3 * r ** 2) * np.cos(2 * th)}
    for j, want in forms.items():  # Noll (1976), Table 1
        assert np.allclose(Zernike({j: 1.0}, 1.0).sag(a, b)[0], want)


def test_zernike_terms_are_orthonormal_on_the_unit_disk():
    n = 150  # a midpoint rule in r^2 and theta
    r = np.sqrt((np.arange(n) + 0.5) / n)
    th = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    R, T = np.meshgrid(r, th)
    x, y = (R * np.cos(T)).ravel(), (R * np.sin(T)).ravel()
    G = np.array([Zernike({j: 1.0}, 1.0).sag(x, y)[0] for j in range(1, 22)])  # (21, K)
    assert np.abs(G @ G.T / G.shape[1] - np.eye(21)).max() < 2e-3


@pytest.mark.parametrize("figure", ["zernike", "height map"])
def test_derivatives_are_the_sags_own(figure):
    rng = np.random.default_rng(3)
    if figure == "zernike":
        f = Zernike({4: 0.3, 8: -0.2, 11: 0.1, 14: 0.05}, 5.0)
    else:
        f = HeightMap(rng.normal(0, 1e-4, (41, 41)), 0.25)
    a, b = rng.uniform(-4, 4, 50), rng.uniform(-4, 4, 50)
    z, za, zb = f.sag(a, b)
    h = 1e-5
    assert np.allclose(za, (f.sag(a + h, b)[0] - f.sag(a - h, b)[0]) / (2 * h), atol=1e-7)
    assert np.allclose(zb, (f.sag(a, b + h)[0] - f.sag(a, b - h)[0]) / (2 * h), atol=1e-7)
    haa, hab, hbb = f.hessian(a, b)
    assert np.allclose(haa, (f.sag(a + h, b)[1] - f.sag(a - h, b)[1]) / (2 * h), atol=1e-5)
    assert np.allclose(hab, (f.sag(a, b + h)[1] - f.sag(a, b - h)[1]) / (2 * h), atol=1e-5)
    assert np.allclose(hbb, (f.sag(a, b + h)[2] - f.sag(a, b - h)[2]) / (2 * h), atol=1e-5)


def test_height_map_passes_through_its_grid():
    heights = np.arange(30.0).reshape(5, 6) ** 1.5 * 1e-6
    f = HeightMap(heights, 0.5)
    ab = np.meshgrid((np.arange(6) - 2.5) * 0.5, (np.arange(5) - 2) * 0.5)
    assert np.allclose(f.sag(ab[0], ab[1])[0], heights, atol=1e-15)


def test_figured_surfaces_are_hit_exactly_with_their_own_normals(tmp_path):
    np.save(tmp_path / "m.npy", 300 * np.random.default_rng(1).normal(size=(21, 21)))
    bench = default_bench().with_values(
        camera__mirror1__zernike_waves={"Z8": 2.0, "Z11": -1.0},
        camera__mirror1__tilt_mrad=[2.0, -1.0], camera__mirror1__decentre_mm=[0.3, 0.2],
        camera__mirror2__height_map_file=str(tmp_path / "m.npy"),
        camera__mirror2__height_map_spacing_mm=0.5,
        camera__filter__front_zernike_waves={"Z4": 3.0, "Z9": 1.0}, camera__filter__wedge_mrad=5.0)
    op = Optics.from_bench(bench)
    rng = np.random.default_rng(2)
    for plane in (op.mirrors[0].plane, op.mirrors[1].plane, op.filter["front"]):
        o = plane.centre + 20 * plane.n + rng.normal(0, 1.0, (200, 3))
        d = plane.centre + rng.normal(0, 1.0, (200, 3)) - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p, nrm, _ = _figured(o, d, plane)
        a, b = plane.local(p)
        on, n_exact = plane.surface(a, b)
        assert np.abs(p - on).max() < 1e-12  # on the surface (Newton converged)
        assert np.allclose(nrm, n_exact)
        assert abs(np.linalg.norm(nrm, axis=1) - 1).max() < 1e-12
    # the built mirror 1 is turned: its normal is the nominal one tilted by 2 and -1 mrad
    m = op.mirrors[0]
    assert np.isclose(np.arccos(m.plane.n @ m.n), np.hypot(2e-3, 1e-3), rtol=1e-6)
    assert np.allclose(m.plane.centre - m.centre, 0.3 * m.u + 0.2 * m.v)


def test_a_mirror_tilt_moves_the_image_by_twice_its_angle():
    """A hand-made case: mirror 1 turned by t about its u axis (mount x, perpendicular to
    the fold plane) turns the reflected beam by 2 t in the fold plane: the spot moves by
    2 t times the mirror-to-CCD path along image y."""
    base = default_bench().with_ideal_optics()
    fold = base["camera.fold"]
    L = fold["ccd_path_mm"] - fold["mirror1_distance_mm"]
    c = []
    for t in (0.0, 0.5):
        op = Optics.from_bench(base.with_values(camera__mirror1__tilt_mrad=[t, 0.0]))
        app = base.apparatus()
        h = Hole.for_source(op, app.sources_mount()[0, 0, 0],
                            app.T_global_mount(0).R.T @ np.diag([1.0, 1.0, -1.0]))
        res = trace_reference(op, source_rays(op, h, n_rays=2 ** 12, seed=1))
        c.append((res["image_um"] * res["w"][:, None]).sum(0) / res["w"].sum())
    move = c[1] - c[0]
    assert abs(abs(move[1]) - 2 * 0.5e-3 * L * 1000) < 0.01 * 2 * 0.5e-3 * L * 1000
    assert abs(move[0]) < 0.02 * abs(move[1])
