"""The camera's fixed pattern as a covariance of the 64 numbers (lab.fixed_pattern), against
the field's own centroid of hand-made spots whose pixels' responses are drawn."""
import numpy as np
import pytest

from virtual_bench.core.images import Image
from virtual_bench.core.spots import find_spots
from virtual_bench.lab.fixed_pattern import (centroid_gradient, correlated_part,
                                             pattern_covariance, pattern_sigma_um)
from virtual_bench.lab.plan import acquisition_plan

ROWS, COLS = 120, 160
DARK = 100.0


def _light(cx_px: float, cy_px: float, width_px: float = 2.5) -> np.ndarray:
    """A Gaussian spot's light (rows, columns) counts above the dark level, peak 40000."""
    yy, xx = np.mgrid[0:ROWS, 0:COLS] + 0.5
    return 40000.0 * np.exp(-((xx - cx_px) ** 2 + (yy - cy_px) ** 2) / (2 * width_px ** 2))


def _image(light: np.ndarray, response=None) -> Image:
    """16-bit counts of light times response on the dark level (no noise: the counts'
    rounding is 1e-4 of a pixel's change)."""
    r = 1.0 if response is None else response
    px = np.rint(DARK + light * r).astype(np.uint16)
    return Image(px, pitch_um=10.0, bounds=(1, 0, ROWS - 1, COLS - 1))


def _centroid(img: Image, threshold: str) -> np.ndarray:
    s = find_spots(img, threshold, num_spots=1).spots[0]
    return np.array([s.x_um, s.y_um])


@pytest.mark.parametrize("threshold", ["2000 *", "10 #", "20 %"])
def test_gradient_is_the_fields_centroid_shift_to_first_order(threshold):
    """A 0.3 % response pattern (small enough that the brightest pixel stays the same one)
    moves the field's centroid by g . e: checked against find_spots on the pattern's
    image, for an absolute threshold and for two that follow the brightest pixel (whose
    response moves the level). The level's rounding to a count (up to 1e-3 um here) is
    what first order leaves."""
    rng = np.random.default_rng(5)
    light = _light(70.3, 40.8) + 0.3 * _light(73.1, 42.0)  # an asymmetric spot
    base = _image(light)
    idx, g = centroid_gradient(base, threshold=threshold)
    for _ in range(3):
        e = rng.normal(0.0, 3e-3, (ROWS, COLS))
        moved = _centroid(_image(light, 1 + e), threshold) - _centroid(base, threshold)
        predicted = g.T @ e.reshape(-1)[idx]
        rounding = 0.0 if threshold.endswith("*") else 1.2e-3
        assert np.linalg.norm(moved) > 3e-3
        assert np.linalg.norm(predicted - moved) < 0.05 * np.linalg.norm(moved) + 2e-4 + rounding


def _data_plan():
    return [s for s in acquisition_plan() if s.step == "data"]


def test_spots_on_the_same_pixels_are_correlated_and_apart_are_not():
    """Two data spots on the same pixels: correlation ~1; a third far away: 0; the
    size scales as sigma^2; a shot left out has zero rows; the off-diagonal part and the
    sizes per range and axis come out of the same matrix."""
    plan = _data_plan()
    a, b, c = plan[0].name, plan[1].name, plan[2].name
    images = {a: _image(_light(60.2, 50.4)), b: _image(_light(60.35, 50.3)),
              c: _image(_light(130.0, 90.0))}
    load = images.__getitem__
    few = [s for s in plan if s.name in images]
    C = pattern_covariance(load, few, (5, 6, 7, 8), sigma_response=0.01, threshold="10 #")
    sd = np.sqrt(np.diag(C))
    i = {s.name: 2 * ((["near", "far"].index(s.range_name) * 4 + s.orientation_deg // 90) * 4
                      + [5, 6, 7, 8].index(s.source_id)) for s in few}
    assert sd[i[a]] > 0 and sd[i[b]] > 0 and sd[i[c]] > 0
    assert C[i[a], i[b]] / (sd[i[a]] * sd[i[b]]) > 0.9
    assert C[i[a], i[c]] == 0
    C2 = pattern_covariance(load, few, (5, 6, 7, 8), sigma_response=0.02, threshold="10 #")
    np.testing.assert_allclose(C2, 4 * C)
    out = pattern_covariance(load, few, (5, 6, 7, 8), sigma_response=0.01, threshold="10 #",
                             left_out={b})
    assert not np.any(out[i[b]]) and not np.any(out[:, i[b]])
    assert not np.any(np.diag(correlated_part(C)))
    assert np.all(pattern_sigma_um(C) > 0) or np.all(pattern_sigma_um(C)[1] == 0)
    assert not np.any(pattern_covariance(load, few, (5, 6, 7, 8), sigma_response=0.0,
                                         threshold="10 #"))


def test_covariance_matches_drawn_patterns():
    """Independent truth: 400 drawn 1 % response patterns over two overlapping spots (3 px
    apart) and the field's centroids of their images; the covariance of the centroid shifts
    against pattern_covariance's (sampling error of a variance from 400 draws: ~7 %)."""
    plan = _data_plan()
    names = [plan[0].name, plan[1].name]
    lights = [_light(60.2, 50.4), _light(63.2, 51.4)]
    clean = [_centroid(_image(light), "10 #") for light in lights]
    rng = np.random.default_rng(11)
    shifts = []
    for _ in range(400):
        r = 1 + rng.normal(0.0, 0.01, (ROWS, COLS))
        shifts.append(np.concatenate([_centroid(_image(light, r), "10 #") - c0
                                      for light, c0 in zip(lights, clean)]))
    measured = np.cov(np.array(shifts).T)  # (4, 4) [spot a x, y, spot b x, y]
    images = dict(zip(names, (_image(light) for light in lights)))
    C = pattern_covariance(images.__getitem__, plan[:2], (5, 6, 7, 8), sigma_response=0.01,
                           threshold="10 #")
    rows = [j for j in range(64) if C[j, j] > 0]
    assert len(rows) == 4
    pred = C[np.ix_(rows, rows)]
    np.testing.assert_allclose(np.diag(pred), np.diag(measured), rtol=0.2)
    corr = lambda M: M / np.sqrt(np.outer(np.diag(M), np.diag(M)))  # noqa: E731
    np.testing.assert_allclose(corr(pred), corr(measured), atol=0.12)  # y-y: 0.5 here
