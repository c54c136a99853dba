"""Mitsuba renders of the virtual bench against the truth (skipped where Mitsuba's LLVM
variant cannot run, with the reason)."""
import os

import numpy as np
import pytest

from conftest import ideal_bench
from scenes.rays import gradient_radiance, source_rays
from scenes.reference import centroid_um, trace_reference
from virtual_bench.core.apparatus import ORIENTATIONS_DEG
from virtual_bench.core.bench import default_bench
from virtual_bench.core.spots import find_spots

SEEDS = range(1, 7)


def renderer(bench, **kw):
    from scenes.render import BenchRenderer
    return BenchRenderer(bench, **kw)


def mount_point(R, o, r, sid, shift=(0.0, 0.0, 0.0)):
    return R.optics.lens_mount_mm + R.hole(o, r, sid, shift_global_mm=shift).centre


def binned(spot, pitch):
    from scenes.render import pixel_centroid_um
    return pixel_centroid_um(spot.electrons, spot.roi, pitch)


#: What binning the light into pixels may move a centroid for a small spot, beyond the
#: rays' noise: the centroid of pixel-integrated light weights each point by its pixel's
#: centre, not by itself; for a sharp-edged spot ~5 px across this shifts it by up to
#: ~1e-3 px (measured 0.0045 um at 270 deg far, 6 seeds x 2^16 rays, 6 standard errors).
PIXELIZATION_UM = 0.01
#: What the field's threshold adds for a small spot: a centroid of (value - threshold)
#: over a pixel box is biased by the sub-pixel phase of the spot's edge where it crosses
#: the threshold. Measured 0.049 +- 0.011 um at 270 deg far (6 seeds x 2^16 rays, "10 #"
#: over the driver's bounds, 183 pixels); with the old analysis box around the spot the
#: same bias was there, hidden by its noise (-0.043 +- 0.032 um). Up to ~0.01 px.
THRESHOLDING_UM = 0.1


def within_noise(samples, exact, k=3.0, floor_um=0.0):
    """|mean - exact| <= k standard errors of the mean (the samples' spread over seeds /
    sqrt(n)) + floor_um, per coordinate; returns (ok, error of the mean, its standard
    error)."""
    s = np.asarray(samples)
    err, se = np.abs(s.mean(axis=0) - exact), s.std(axis=0, ddof=1) / np.sqrt(len(s))
    return bool(np.all(err <= k * se + floor_um)), err, se


#: A sensor without a fixed pattern: the pixels' response and the columns' offsets are the
#: same in every image of a camera, so they bias its field centroids (by ~0.05 um at 1 %
#: PRNU) in a way that no number of seeds averages out; the optics' tests leave them out.
NO_PATTERN = {"camera__ccd__pixel_response_sigma": 0.0,
              "camera__ccd__column_offset_sigma_counts": 0.0}


def test_ideal_optics_spot_matches_the_exact_constants(mitsuba_variant):
    R = renderer(ideal_bench(**NO_PATTERN), source="uniform")
    cam = R.optics.ideal_camera()
    for o, r in ((0, "near"), (270, "far")):
        exact = cam.image_of(mount_point(R, o, r, 6))
        fast, pix, field = [], [], []
        for s in SEEDS:
            img, (sp,) = R.image(o, r, [6], n_rays=2 ** 16, seed=s)
            fast.append(sp.centroid_um)
            pix.append(binned(sp, R.optics.sensor.pitch_um))
            a = find_spots(img, "10 #")
            field.append([a.spots[0].x_um, a.spots[0].y_um])
        for name, samples, floor in (("fast", fast, 0.0), ("pixels", pix, PIXELIZATION_UM),
                                     ("field", field, THRESHOLDING_UM)):
            ok, err, sig = within_noise(samples, exact, floor_um=floor)
            assert ok, f"{name} centroid at {o} deg {r}: error {err} um, noise {sig} um"
        assert np.all(np.std(fast, axis=0) < 0.05)  # the render is precise enough to test


def test_mitsuba_agrees_with_the_reference_tracer_on_real_optics(mitsuba_variant):
    R = renderer(default_bench(), source="uniform")
    for o in (0, 90):
        for r in ("near", "far"):
            for sid in (5, 7):
                rays = source_rays(R.optics, R.hole(o, r, sid), n_rays=2 ** 15, seed=o + sid)
                m, ref = R._optics_scene().trace(rays), trace_reference(R.optics, rays)
                assert np.abs(centroid_um(m) - centroid_um(ref)).max() < 0.02
                assert abs(m["w"].sum() / ref["w"].sum() - 1) < 2e-3  # flux, Fresnel included


FIGURED = {  # every kind of figure, on both mirrors and the filter plate
    "zernike": {"camera__mirror1__zernike_waves": {"Z8": 1.0, "Z5": 0.5},
                "camera__mirror2__zernike_waves": {"Z11": 1.0}},
    "tilt and decentre": {"camera__mirror1__tilt_mrad": [1.0, -0.5],
                          "camera__mirror2__decentre_mm": [0.3, -0.2],
                          "camera__mirror2__sag_spherical_waves": 1.0},
    "filter": {"camera__filter__front_zernike_waves": {"Z4": 2.0, "Z6": 1.0},
               "camera__filter__back_zernike_waves": {"Z7": 1.0},
               "camera__filter__wedge_mrad": 2.0}}


@pytest.mark.parametrize("name", [*FIGURED, "height map"])
def test_mitsuba_traces_the_same_figured_surfaces_as_the_reference(name, mitsuba_variant,
                                                                   tmp_path):
    """Same rays through both tracers: the meshes (vertices on the surface, exact vertex
    normals) against the exact Newton intersection; what is left is Mitsuba's linear
    interpolation of the normals (~0.005 um for a wave of coma on a 401 grid)."""
    if name == "height map":
        a = np.linspace(0, 1, 121)
        np.save(tmp_path / "h.npy", 500 * np.sin(3 * a)[None, :] * np.cos(2 * a)[:, None])
        changes = {"camera__mirror2__height_map_file": str(tmp_path / "h.npy")}
    else:
        changes = FIGURED[name]
    R = renderer(default_bench().with_values(**changes), source="uniform")
    for o, r, sid in ((0, "near", 5), (90, "far", 7)):
        rays = source_rays(R.optics, R.hole(o, r, sid), n_rays=2 ** 14, seed=3)
        m, ref = R._optics_scene().trace(rays), trace_reference(R.optics, rays)
        both = m["ok"] & ref["ok"]  # a ray at the stop's rim may pass in one (float32)
        assert np.mean(m["ok"] != ref["ok"]) < 1e-3
        for out in (m, ref):
            out["w"] = np.where(both, out["w"], 0.0)
        assert np.abs(centroid_um(m) - centroid_um(ref)).max() < 0.01, name
        assert abs(m["w"].sum() / ref["w"].sum() - 1) < 1e-5


def test_signs_and_parity_in_every_orientation(mitsuba_variant):
    R = renderer(ideal_bench(), source="uniform")
    cam = R.optics.ideal_camera()
    for o in ORIENTATIONS_DEG:
        c0 = R.spot(o, "near", 5, n_rays=2 ** 15, seed=3, pixels=False).centroid_um
        for shift in ((0.5, 0.0, 0.0), (0.0, 0.5, 0.0)):
            c1 = R.spot(o, "near", 5, n_rays=2 ** 15, seed=3, pixels=False,
                        shift_global_mm=shift).centroid_um
            model = cam.image_of(mount_point(R, o, "near", 5, shift)) - \
                cam.image_of(mount_point(R, o, "near", 5))
            assert np.linalg.norm(model) > 50  # um: 0.5 mm at 1.2 m
            assert np.linalg.norm((c1 - c0) - model) < 0.002 * np.linalg.norm(model)


def test_offset_aperture_gives_appendix_one_constants(mitsuba_variant):
    bench = ideal_bench(camera__stop__distance_behind_lens_mm=4.0,
                        camera__stop__offset_mm=[0.4, -0.3])
    R = renderer(bench, source="uniform")
    primed = R.optics.ideal_camera()
    naive = ideal_bench().with_values(camera__stop__distance_behind_lens_mm=0.0)
    from scenes.optics import Optics
    unprimed = Optics.from_bench(naive).ideal_camera()
    for o, r, sid in ((90, "near", 8), (180, "far", 5)):
        exact = primed.image_of(mount_point(R, o, r, sid))
        fast = [R.spot(o, r, sid, n_rays=2 ** 16, seed=s, pixels=False).centroid_um
                for s in SEEDS]
        ok, err, sig = within_noise(fast, exact)
        assert ok, f"{o} deg {r}: error {err} um, noise {sig} um"
        # and the offset matters: the unprimed constants miss by far more than the noise
        miss = np.abs(np.mean(fast, axis=0) - unprimed.image_of(mount_point(R, o, r, sid)))
        assert miss.max() > 30 * sig.max()


def test_cylindrical_mirror_gives_the_distortion_its_sag_predicts(mitsuba_variant):
    """A convex cylinder (sag -1 wave at the edge, axis along u = mount x) on mirror 1
    expands the image in the fold plane (image y) by phi (d1 - g)(alpha - d1) / (alpha - g)
    (the chief ray's height at the mirror over its height at the CCD, times the mirror's
    distance to the CCD; the stop g behind the lens): phi = 2 / (R cos 45) is the mirror's
    power in the plane of incidence, R = h^2 / (2 |s|) its radius of curvature. (Without
    the stop's distance the formula is 6 % high.) Mitsuba's renders give it to 1 %."""
    flat = renderer(ideal_bench(), source="uniform")
    warped = renderer(ideal_bench(camera__mirror1__sag_cylindrical_waves=-1.0), source="uniform")

    def spots(R):
        return np.array([R.spot(0, "near", sid, n_rays=2 ** 15, seed=2, pixels=False).centroid_um
                         for sid in R.source_ids])  # (4, 2) um
    a, b = spots(flat), spots(warped)
    # sources 5-6 and 7-8 are separated along global x, 5-8 and 6-7 along global y
    sep = lambda s: (np.linalg.norm(s[0] - s[1]), np.linalg.norm(s[0] - s[3]))  # noqa: E731
    (ax, ay), (bx, by) = sep(a), sep(b)
    m = warped.optics.mirrors[0]
    fold, g = warped.bench["camera.fold"], warped.bench["camera.stop"]["distance_behind_lens_mm"]
    phi = 2 / (m.half_mm ** 2 / (2 * abs(m.cyl_mm)) * np.sqrt(0.5))
    d1, alpha = fold["mirror1_distance_mm"], fold["ccd_path_mm"]
    expected = phi * (d1 - g) * (alpha - d1) / (alpha - g)  # the fractional expansion
    # image y lies along mount y, in the fold plane; image x along the cylinder's axis
    assert by / ay - 1 > 0 and abs((by / ay - 1) / expected - 1) < 0.01
    assert abs(bx / ax - 1) < 0.01 * expected


@pytest.mark.slow
def test_source_model_led_offset_moves_the_spot(mitsuba_variant):
    base = default_bench()
    centred = renderer(base)
    offset = renderer(base.with_values(source_block__led__offset_mm=[0.3, 0.0]))
    uniform = renderer(base, source="uniform")
    c = {k: np.mean([R.spot(0, "near", 5, n_rays=2 ** 15, seed=s, pixels=False).centroid_um
                     for s in (1, 2, 3)], axis=0)
         for k, R in (("centred", centred), ("offset", offset), ("uniform", uniform))}
    # the full model of a centred LED sees a symmetric hole: the uniform map stands for it
    assert np.abs(c["centred"] - c["uniform"]).max() < 0.05
    # an LED 0.3 mm off the hole's axis along block x moves the light, and so the spot, the
    # way a source moved along global x would (the magnification is ~0.13)
    cam_dir = R_dir = (renderer(ideal_bench(), source="uniform"))
    ideal = cam_dir.optics.ideal_camera()
    dx = ideal.image_of(mount_point(R_dir, 0, "near", 5, (0.05, 0.0, 0.0))) - \
        ideal.image_of(mount_point(R_dir, 0, "near", 5))
    shift = c["offset"] - c["centred"]
    assert np.linalg.norm(shift) > 1.0  # um
    cos = shift @ dx / (np.linalg.norm(shift) * np.linalg.norm(dx))
    assert cos > 0.99


def test_gradient_radiance_map_moves_the_spot_as_predicted(mitsuba_variant):
    R = renderer(ideal_bench(), source="uniform")
    g = 0.2  # per mm: over the 1 mm radius hole, the light centroid moves by g r^2 / 4
    base = R.spot(90, "near", 6, n_rays=2 ** 16, seed=4, pixels=False).centroid_um
    grad = R.spot(90, "near", 6, n_rays=2 ** 16, seed=4, pixels=False,
                  radiance=gradient_radiance(0.0, g)).centroid_um
    cam = R.optics.ideal_camera()
    dy = g * 1.0 ** 2 / 4
    expected = cam.image_of(mount_point(R, 90, "near", 6, (0.0, dy, 0.0))) - \
        cam.image_of(mount_point(R, 90, "near", 6))
    assert np.linalg.norm((grad - base) - expected) < 0.03 * np.linalg.norm(expected)


def test_backward_ccd_sensor_matches_the_exact_constants_and_the_forward_flux(mitsuba_variant):
    R = renderer(ideal_bench(), source="uniform", tracer="mitsuba-ccd")
    cam = R.optics.ideal_camera()
    exact = cam.image_of(mount_point(R, 90, "far", 8))
    spots = [R.spot(90, "far", 8, n_rays=2 ** 16 * 4, seed=s) for s in range(1, 5)]
    ok, err, sig = within_noise([s.centroid_um for s in spots], exact,
                                floor_um=PIXELIZATION_UM)  # a pixel centroid
    assert ok and np.all(sig < 0.15), (err, sig)
    fwd = R.trace(R.hole(90, "far", 8), n_rays=2 ** 15, seed=1)
    assert abs(np.mean([s.flux for s in spots]) / fwd["w"].sum() - 1) < 5e-3


def test_icx424_camera_renders_on_its_own_pixel_grid(mitsuba_variant):
    R = renderer(ideal_bench(camera__sensor="ICX424"), source="uniform")
    assert R.optics.sensor.name == "ICX424"
    cam = R.optics.ideal_camera()
    assert cam.sensor_code == 2
    img, (sp,) = R.image(0, "far", [7], n_rays=2 ** 16, seed=1)
    assert img.pixels.shape == (520, 700) and img.pitch_um == 7.4
    exact = cam.image_of(mount_point(R, 0, "far", 7))
    assert np.abs(sp.centroid_um - exact).max() < 0.05
    a = find_spots(img, "10 #")
    assert np.hypot(a.spots[0].x_um - exact[0], a.spots[0].y_um - exact[1]) < 1.0


@pytest.mark.slow
def test_scalar_variant_fallback_traces_like_the_reference(mitsuba_variant, tmp_path):
    """Without libLLVM the forward tracer runs Mitsuba's scalar_rgb variant, a ray at a
    time (a variant is set once per process, so this runs in a child process)."""
    import json
    import subprocess
    import sys
    code = (
        "import json, numpy as np\n"
        "from scenes.render import BenchRenderer\n"
        "from scenes.rays import source_rays\n"
        "from scenes.reference import centroid_um, trace_reference\n"
        "from virtual_bench.core.bench import default_bench\n"
        "R = BenchRenderer(default_bench(), source='uniform')\n"
        "rays = source_rays(R.optics, R.hole(90, 'far', 7), n_rays=2 ** 12, seed=4)\n"
        "m, ref = R._optics_scene().trace(rays), trace_reference(R.optics, rays)\n"
        "print(json.dumps({'variant': R.variant, 'd': (centroid_um(m) - centroid_um(ref))"
        ".tolist(), 'ok': [int(m['ok'].sum()), int(ref['ok'].sum())]}))\n")
    env = dict(os.environ, BCAM_LAB_VARIANT="scalar_rgb")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["variant"] == "scalar_rgb" and r["ok"][0] == r["ok"][1] > 1000
    assert np.all(np.abs(r["d"]) < 0.01), r  # float32 against float64: same rays, same hits
