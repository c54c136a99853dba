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


def test_shot_noise_is_poisson_at_every_mean():
    """By inversion (exact Poisson below NORMAL_LIMIT_ELECTRONS, its Normal limit above):
    the mean and variance of 200,000 draws are the mean's within 4 standard errors, and
    at a small mean the frequencies are the Poisson law's (scipy's pmf)."""
    from scipy import stats

    from scenes.sensor_model import shot_noise
    rng = np.random.default_rng(3)
    n = 200_000
    for lam in (2.0, 300.0, 3000.0, 1.5e5):
        x = shot_noise(np.full(n, lam), rng)
        assert np.all(x == np.rint(x)) and x.min() >= 0
        assert abs(x.mean() - lam) < 4 * np.sqrt(lam / n), lam
        # the variance's standard error: sqrt(2 / n) lam for a near-Gaussian law
        assert abs(x.var() - lam) < 4 * np.sqrt(2 / n) * lam + 4 * np.sqrt(lam / n), lam
    x = shot_noise(np.full(n, 2.0), rng)
    for k in range(6):
        p = stats.poisson.pmf(k, 2.0)
        assert abs(np.mean(x == k) - p) < 4 * np.sqrt(p * (1 - p) / n), k


def test_a_small_change_of_the_light_changes_those_pixels_only():
    """The same seed with one ray (2 % of the peak) moved into the next pixel, as a CPU
    with other vector instructions bins it: every other pixel keeps its counts, in 8 and
    16 bits (one uniform per pixel, read noise on its own stream). With every pixel's
    light changed by 1e-5 (a renderer's correction), a count changes only where the
    change crosses a rounding step: about 1.5 e / 1000 e per bright pixel."""
    exp = default_bench()["exposure"]
    jj, ii = np.indices((120, 160))
    r2 = (ii - 80) ** 2 + (jj - 60) ** 2
    e = np.exp(-r2 / 200.0) + 1e-4 / (1 + r2 / 100.0)  # a spot with faint wings
    moved = e.copy()
    moved[55, 73] -= 0.02
    moved[55, 74] += 0.02
    other = np.ones(e.shape, bool)
    other[55, 73:75] = False
    for bits in (8, 16):
        ex = dict(exp, bits=bits)
        a, _ = expose(e, ex, rng=np.random.default_rng([7, 1]), scale=150000.0)
        b, _ = expose(moved, ex, rng=np.random.default_rng([7, 1]), scale=150000.0)
        assert np.array_equal(a[other], b[other]), bits
        assert not np.array_equal(a, b)
    bright = np.count_nonzero(e > 0.1)
    for seed in range(5):
        a, _ = expose(e, exp, rng=np.random.default_rng(seed), scale=150000.0)
        b, _ = expose(e * (1 + 1e-5), exp, rng=np.random.default_rng(seed), scale=150000.0)
        assert np.count_nonzero(a != b) <= max(3, 0.01 * bright), seed


def test_the_fast_poisson_inverse_is_scipys():
    """The shot noise's inverse CDF against scipy's poisson.ppf (the independent truth):
    the same integer for every pixel, over means from 1e-9 to the Normal limit, and at
    u exactly on a CDF step (where a rounding would show)."""
    from scipy import special, stats

    from scenes.sensor_model import NORMAL_LIMIT_ELECTRONS, _poisson_inverse
    rng = np.random.default_rng(3)
    for scale in (1e-6, 0.3, 3.0, 30.0, 300.0):
        m = rng.exponential(scale, 20000)
        m = m[(m > 0) & (m < NORMAL_LIMIT_ELECTRONS)]
        u = rng.random(m.size)
        assert np.array_equal(_poisson_inverse(u, m), stats.poisson.ppf(u, m)), scale
    for mu in (1e-9, 0.5, 2.999, 3.0, 37.3, 999.0):
        m = np.full(400, mu)
        u = special.pdtr(np.arange(400) % 60, m)
        u = u[u < 1]  # (random() never gives 1; u = 0, where scipy says -1, is clipped to 0)
        assert np.array_equal(np.clip(_poisson_inverse(u, m[:u.size]), 0, None),
                              np.clip(stats.poisson.ppf(u, m[:u.size]), 0, None)), mu
