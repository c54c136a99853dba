"""The sensor model (scenes.sensor_model): charge diffusion, the fixed pattern, and a
rendered dark background against the field's real images."""
import os

import numpy as np
import pytest

from scenes.sensor_model import FixedPattern, diffuse, diffusion_kernel, expose
from virtual_bench.core.bench import default_bench
from virtual_bench.core.images import read_image


def test_diffusion_kernel_encircles_as_its_law_says():
    """(1 - f) delta + f exp(-r/L) / (2 pi L r): within radius r it holds
    (1 - f) + f (1 - exp(-r / L)) (integrated by hand)."""
    f, L, cell = 0.3, 20.0, 1.0
    K = diffusion_kernel(f, L, cell)
    assert np.isclose(K.sum(), 1.0)
    h = (K.shape[0] - 1) // 2
    jj, ii = np.indices(K.shape)
    r = np.hypot(ii - h, jj - h) * cell
    for radius in (5.0, 20.0, 60.0):
        want = (1 - f) + f * (1 - np.exp(-radius / L))
        assert abs(K[r <= radius].sum() - want) < 0.01, radius
    assert np.allclose(K, K.T) and np.allclose(K, K[::-1])  # symmetric: no centroid move
    assert diffusion_kernel(0.0, L, cell).shape == (1, 1)


def test_diffusion_keeps_charge_and_centroid():
    e = np.zeros((81, 81))
    e[35:45, 38:44] = np.arange(60).reshape(10, 6)
    d = diffuse(e, diffusion_kernel(0.2, 20.0, 10.0))
    assert np.isclose(d.sum(), e.sum())
    jj, ii = np.indices(e.shape)
    for a in (ii, jj):
        assert np.isclose((a * d).sum() / d.sum(), (a * e).sum() / e.sum())
    assert d.max() < e.max()


def test_fixed_pattern_is_the_cameras_own_and_seeded():
    ccd = dict(default_bench()["camera.ccd"], column_offset_sigma_counts=0.3,
               hot_pixel_fraction=0.01, hot_pixel_mean_counts=5.0, pixel_response_sigma=0.02)
    a, b = FixedPattern.from_ccd(ccd, (244, 344)), FixedPattern.from_ccd(ccd, (244, 344))
    assert np.array_equal(a.offsets_counts, b.offsets_counts)  # one camera, one pattern
    c = FixedPattern.from_ccd(dict(ccd, fixed_pattern_seed=2), (244, 344))
    assert not np.array_equal(a.offsets_counts, c.offsets_counts)
    hot = a.offsets_counts - np.median(a.offsets_counts, axis=0) > 1.0
    assert 0.007 < hot.mean() < 0.013
    cols = np.median(a.offsets_counts, axis=0)
    assert 0.25 < cols.std() < 0.35
    assert 0.018 < a.response.std() < 0.022


@pytest.mark.parametrize("name", ["BCAM_50cm", "BCAM_250cm"])
def test_a_rendered_dark_background_is_the_real_cameras(name, samples):
    """The default bench's exposure of a dark sensor against a real image's background
    (columns 20 on, spots left out): the same level and spread, to a tenth of a count."""
    bench = default_bench()
    exp, ccd = bench["exposure"], bench["camera.ccd"]
    pattern = FixedPattern.from_ccd(ccd, (244, 344))
    counts, _ = expose(np.zeros((244, 344)), exp, rng=np.random.default_rng(5), scale=1.0,
                       pattern=pattern)
    rendered = counts[1:, 20:].astype(float)
    real = read_image(os.path.join(samples, name + ".daq")).pixels[1:, 20:].astype(float)
    med = np.median(real)
    real = real[np.abs(real - med) <= 3]  # the spot's light left out
    assert np.median(rendered) == med
    assert abs(rendered.mean() - real.mean()) < 0.1
    assert abs(rendered.std() - real.std()) < 0.1
