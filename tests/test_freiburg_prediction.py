"""What the Freiburg prediction adds beyond the constants' covariance: the averaged spot
noise with the fixed pattern's share left whole, and the renders' own noise, measured."""
import numpy as np

from conftest import ideal_bench
from virtual_bench.core.camera import Camera
from virtual_bench.lab.accuracy import (FreiburgErrors, _distinct, distinct_sources,
                                        freiburg_setups, observe_sources, predicted,
                                        render_noise_um)


def _obs(camera: Camera) -> dict:
    """The 4.4 m setup's sources seen by camera without any error."""
    pts, rows = _distinct(freiburg_setups()["freiburg_4m"])
    points = camera.pivot_mm + np.array(pts)
    return {"spots": camera.image_of(points), "pairs": rows, "points": points}


def test_averaging_leaves_the_pattern_and_the_render_noise():
    """No covariance and no Freiburg errors: the absolute figure is the averaged spot
    noise alone, sqrt((s^2 - p^2) / n + p^2 + r^2) / F, and the sagitta sqrt(2) times it
    (first-order theory by hand)."""
    cam = Camera([10.0, 17.0, -16.0], [0.0, 0.0], 153.0, 0.0)
    s, p, r, n = 0.06, 0.03, 0.02, 16
    got = predicted(cam, np.zeros((9, 9)), _obs(cam), spot_sigma_um=s, pattern_sigma_um=p,
                    render_sigma_um=r, errors=FreiburgErrors(images_averaged=n))
    want = np.sqrt((s ** 2 - p ** 2) / n + p ** 2 + r ** 2) * 1e-3 / 153.0 * 1e6  # urad
    np.testing.assert_allclose(got.absolute_rms_urad, want, rtol=1e-12)
    np.testing.assert_allclose(got.sagitta_rms_urad, np.sqrt(2) * want, rtol=1e-12)
    plain = predicted(cam, np.zeros((9, 9)), _obs(cam), spot_sigma_um=s,
                      errors=FreiburgErrors(images_averaged=n))
    np.testing.assert_allclose(plain.absolute_rms_urad, s / 4 * 1e-3 / 153.0 * 1e6, rtol=1e-12)


def test_render_noise_is_the_scatter_of_the_light_over_seeds(mitsuba_variant):
    """render_noise_um against an independent measure: the light centroids of two other
    sources of the setup over 8 seeds each (their pooled scatter, 16 degrees of freedom
    against its 18: the two agree within a factor 1.6)."""
    from scenes.render import BenchRenderer
    R = BenchRenderer(ideal_bench(), tracer="mitsuba", source="uniform")
    pts = distinct_sources(freiburg_setups()["freiburg_4m"])
    pivot = np.array([10.0, 17.0, -16.0])
    noise = render_noise_um(R, pts, pivot_mount_mm=pivot, spp=4, seed=3)
    lights = np.array([[observe_sources(R, [0], [p], pivot_mount_mm=pivot, spp=4, seed=s,
                                        noisy=False)[0][1] for s in range(100, 108)]
                       for p in (pts[5], pts[20])])  # (2, 8, 2) um
    other = float(np.sqrt(np.mean(np.var(lights, axis=1, ddof=1))))
    assert noise > 0 and other > 0
    assert 1 / 1.6 < noise / other < 1.6, (noise, other)
