"""From photo-electrons per pixel to the counts a BCAM's CCD and ADC give, seeded.

Order of calls: `FixedPattern.from_ccd(ccd, exposure, shape)` once per camera (its own
seed: the same pattern in every image); `diffuse(electrons, kernel)` with
`diffusion_kernel(...)` spreads the photo-electrons as charge diffusion does, before the
pixels collect them; `expose(electrons, exposure, rng=..., scale=..., pattern=...)` ->
(counts, info), which is `noise_streams(rng)`, `mean_electrons(...)`, `shot_noise(...)`,
`read_noise(...)` and `digitise(...)` in a row (a caller that digitises one exposure
twice, e.g. through an 8- and a 16-bit ADC, calls them itself). The exposure, in this
order: a scale (the field's cameras adjust their flash time so the brightest pixel
reaches a target: `peak_electrons`), the pixels' response (PRNU), photon shot noise
(Poisson), the full well (electrons beyond it are lost: no blooming into neighbours),
gain (electrons per count), a dark level with the columns' offsets and the hot pixels'
excess, Gaussian read noise, rounding, clipping to the ADC's range (8 or 16 bits).

The noise is robust to small changes of the light: shot noise and read noise draw from
two separate streams of the image's generator, and the shot noise is drawn by inversion,
one uniform number per pixel whatever its mean, so a change of one pixel's expected
electrons (a ray that a CPU with other vector instructions bins into the neighbouring
pixel, a renderer change of 1e-5) changes that pixel's draw only, never the rest of the
image. numpy's Poisson sampler, used before, consumes its stream by value: such a change
reshuffled the noise of every later pixel.

Charge diffusion at 875 nm (light absorbed ~30 um deep in silicon, below the depletion
layer of a front-illuminated CCD): a share `diffusion_fraction` of the electrons spreads
with the kernel exp(-r / L) / (2 pi L r) (its encircled share is 1 - exp(-r / L)), the
rest is collected where it is made. It does not model dark current's shot noise, smear,
charge-transfer inefficiency, blooming, or a wavelength dependence of the diffusion.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special
from scipy.signal import fftconvolve

#: Sub-samples per cell side when a kernel is integrated over its cells.
KERNEL_SUB = 8
#: How far the diffusion kernel reaches, in diffusion lengths (holds 1 - e^-6 of it).
KERNEL_LENGTHS = 6.0
#: Above this mean (electrons) a pixel's shot noise is drawn from the Poisson law's Normal
#: limit, N(mean, mean) rounded (its skewness 1/sqrt(mean) is below 0.032 there, its
#: excess kurtosis below 1e-3); below it from the Poisson law itself. Both by inversion.
NORMAL_LIMIT_ELECTRONS = 1000.0


def diffusion_kernel(fraction: float, length_um: float, cell_um: float) -> np.ndarray:
    """(2 h + 1, 2 h + 1), sum 1: (1 - fraction) delta + fraction exp(-r/L)/(2 pi L r),
    integrated over square cells of cell_um (module docstring); h reaches KERNEL_LENGTHS
    lengths. The central cell holds its share of the cusp exactly (the kernel's
    encircled share over the disk of the cell's area)."""
    if fraction <= 0 or length_um <= 0:
        return np.ones((1, 1))
    h = max(1, int(np.ceil(KERNEL_LENGTHS * length_um / cell_um)))
    sub = (np.arange(KERNEL_SUB) + 0.5) / KERNEL_SUB - 0.5
    c = np.arange(-h, h + 1)
    x = (c[:, None] + sub[None, :]).ravel() * cell_um
    r = np.hypot(x[None, :], x[:, None])
    k = np.exp(-r / length_um) / (2 * np.pi * length_um * r) * (cell_um / KERNEL_SUB) ** 2
    m = 2 * h + 1
    K = k.reshape(m, KERNEL_SUB, m, KERNEL_SUB).sum(axis=(1, 3))
    K[h, h] = 1 - np.exp(-cell_um / np.sqrt(np.pi) / length_um)
    K *= fraction / K.sum()
    K[h, h] += 1 - fraction
    return K


def diffuse(electrons: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """electrons (rows, columns) spread by kernel (2 h + 1, 2 h + 1): the same shape, the
    charge that diffuses beyond the edges lost (pad the region by h first to keep it)."""
    if kernel.shape == (1, 1):
        return np.asarray(electrons, float).copy()
    return fftconvolve(np.asarray(electrons, float), kernel, mode="same")


@dataclass
class FixedPattern:
    """One camera's fixed pattern over the whole sensor: offsets (rows, columns) counts
    (the columns' offsets and the hot pixels' excess) and response (rows, columns), the
    pixels' relative sensitivity (mean 1). Drawn once from its own seed."""

    offsets_counts: np.ndarray
    response: np.ndarray
    seed: int

    @classmethod
    def from_ccd(cls, ccd: dict, shape: tuple[int, int]) -> "FixedPattern":
        """The pattern of the bench's camera.ccd table on a sensor of shape (rows,
        columns): column offsets N(0, sigma), hot pixels (a share, exponential excess of
        the given mean), response 1 + N(0, sigma) (clipped at 0)."""
        rng = np.random.default_rng([int(ccd["fixed_pattern_seed"]), 0xCCD])
        rows, cols = shape
        col = rng.normal(0.0, ccd["column_offset_sigma_counts"], cols)
        hot = rng.random(shape) < ccd["hot_pixel_fraction"]
        excess = rng.exponential(max(ccd["hot_pixel_mean_counts"], 1e-12), shape)
        offsets = col[None, :] + np.where(hot, excess, 0.0)
        response = np.clip(1 + rng.normal(0.0, ccd["pixel_response_sigma"], shape), 0, None)
        return cls(offsets, response, int(ccd["fixed_pattern_seed"]))


def noise_streams(rng: np.random.Generator) -> tuple[np.random.Generator, np.random.Generator]:
    """(shot-noise generator, read-noise generator): two independent children of rng
    (`Generator.spawn`), the same two for a generator made from the same seed."""
    shot, read = rng.spawn(2)
    return shot, read


def mean_electrons(electrons: np.ndarray, exposure: dict, *, scale: float | None = None,
                   pattern: FixedPattern | None = None) -> tuple[np.ndarray, float]:
    """(mean photo-electrons per pixel (rows, columns), the scale used): electrons times
    scale (default: so that the maximum becomes exposure["peak_electrons"]), clipped at
    zero, times the pixels' response. No noise."""
    e = np.asarray(electrons, dtype=float)
    if scale is None:
        top = e.max() if e.size else 0.0
        scale = exposure["peak_electrons"] / top if top > 0 else 0.0
    mean = np.clip(e * scale, 0, None)
    if pattern is not None:
        mean = mean * pattern.response
    return mean, float(scale)


SMALL_MEAN = 3.0  # below it the counts are found by the CDF itself, from 0 up


def _step_to(k: np.ndarray, u: np.ndarray, m: np.ndarray) -> np.ndarray:
    """k moved to the smallest k' >= 0 with pdtr(k', m) >= u: up while pdtr(k) < u, then
    down while pdtr(k - 1) >= u, each pass over the pixels not yet settled. A pixel that
    went up is settled (its last step up found pdtr(k - 1) < u): only the others are
    tried downwards."""
    k = k.copy()
    idx = np.arange(k.size)
    went_up = np.zeros(k.size, bool)
    while idx.size:
        up = special.pdtr(k[idx], m[idx]) < u[idx]
        idx = idx[up]
        k[idx] += 1
        went_up[idx] = True
    idx = np.flatnonzero((k > 0) & ~went_up)
    while idx.size:
        down = special.pdtr(k[idx] - 1, m[idx]) >= u[idx]
        idx = idx[down]
        k[idx] -= 1
        idx = idx[k[idx] > 0]
    return k


def _poisson_inverse(u: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(n,) the smallest k with P(K <= k; m) >= u, as scipy's poisson.ppf gives it (which
    picks, near its own estimate, the smallest k whose pdtr(k, m) >= u), ~10x faster:
    from 0 for the faint pixels of a spot's diffracted tails (m < SMALL_MEAN), from the
    Normal limit's guess for the others, stepped by pdtr (tests/test_sensor_model.py
    checks it against scipy's ppf)."""
    with np.errstate(invalid="ignore"):
        guess = np.floor(m + np.sqrt(m) * special.ndtri(u))
    k = np.where(m < SMALL_MEAN, 0.0, np.clip(np.nan_to_num(guess, nan=0.0), 0, None))
    out = np.full(m.shape, np.inf)  # u = 1: scipy's inf (shot_noise takes it as 0)
    ok = u < 1
    out[ok] = _step_to(k[ok], u[ok], m[ok])
    return out


def shot_noise(mean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Photo-electrons (same shape, float, integer values) drawn about mean (electrons)
    by inversion of one uniform number per pixel: the Poisson law's inverse CDF (scipy)
    below NORMAL_LIMIT_ELECTRONS, its Normal limit above. Every pixel consumes one number
    whatever its mean, so a changed mean changes that pixel's draw only. It does not
    clip at the full well (`digitise` does)."""
    m = np.asarray(mean, dtype=float)
    return _shot_of_uniform(m, rng.random(m.shape)[None])[0]


def _shot_of_uniform(m: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(k, *m.shape) `shot_noise` of mean m for each of k exposures' uniform numbers u
    (k, *m.shape): pixel by pixel, so the same numbers whatever k."""
    out = np.zeros(u.shape)
    low = (m > 0) & (m < NORMAL_LIMIT_ELECTRONS)
    m_low = np.broadcast_to(m[low], (u.shape[0], int(low.sum())))
    out[:, low] = _poisson_inverse(u[:, low].ravel(), m_low.ravel()).reshape(m_low.shape)
    high = m >= NORMAL_LIMIT_ELECTRONS
    out[:, high] = np.rint(m[high] + np.sqrt(m[high]) * special.ndtri(u[:, high]))
    return np.clip(np.nan_to_num(out, nan=0.0, posinf=0.0), 0, None)  # u = 0 gives -1


def read_noise(exposure: dict, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Read noise (shape) electrons: Gaussian, exposure["read_noise_electrons"] sigma."""
    return rng.normal(0.0, exposure["read_noise_electrons"], shape)


def digitise(shot: np.ndarray, read_e: np.ndarray, exposure: dict, *,
             pattern: FixedPattern | None = None,
             counts_scale: float = 1.0) -> tuple[np.ndarray, int]:
    """(counts (same shape, uint8 or uint16), saturated pixels): the photo-electrons shot
    clipped at the full well, plus the read noise read_e (electrons), through the gain,
    on the dark level with the pattern's offsets (scaled by counts_scale), rounded and
    clipped to the ADC's range. It draws nothing."""
    full = exposure["full_well_electrons"]
    kept = np.minimum(shot, full)
    dark = exposure["dark_counts"]
    if pattern is not None:
        dark = dark + counts_scale * pattern.offsets_counts
    counts = dark + (kept + read_e) / exposure["gain_electrons_per_count"]
    top_count = 2 ** exposure["bits"] - 1
    counts = np.clip(np.rint(counts), 0, top_count)
    dtype = np.uint8 if exposure["bits"] == 8 else np.uint16
    saturated = int(np.sum(counts >= top_count) + np.sum((shot >= full) & (counts < top_count)))
    return counts.astype(dtype), saturated


def expose(electrons: np.ndarray, exposure: dict, *, rng: np.random.Generator,
           scale: float | None = None, pattern: FixedPattern | None = None,
           counts_scale: float = 1.0) -> tuple[np.ndarray, dict]:
    """Counts (same shape, uint8 or uint16) from mean photo-electrons per pixel.

    electrons: (rows, columns) relative irradiance times pixel area (any unit) unless
    scale is given; scale multiplies it into electrons (default: so that the maximum
    becomes exposure["peak_electrons"]). exposure: the bench's [exposure] table.
    rng: the image's generator; its two streams (`noise_streams`) draw the shot and the
    read noise. pattern: the camera's fixed pattern over the same (whole-sensor) shape,
    or None; counts_scale: its offsets' scale (an ADC of another range sees them scaled).
    Returns (counts, info) with info = {"scale", "saturated_pixels", "peak_electrons"}.
    """
    return expose_many(electrons, exposure, rngs=[rng], scale=scale, pattern=pattern,
                       counts_scale=counts_scale)[0]


def expose_many(electrons: np.ndarray, exposure: dict, *, rngs, scale: float | None = None,
                pattern: FixedPattern | None = None, counts_scale: float = 1.0) -> list:
    """[`expose` with each generator of rngs]: exposures of the same light, their shot
    noise inverted together (the same counts as one `expose` each)."""
    streams = [noise_streams(rng) for rng in rngs]
    mean, scale = mean_electrons(electrons, exposure, scale=scale, pattern=pattern)
    shots = _shot_of_uniform(mean, np.stack([shot.random(mean.shape) for shot, _ in streams]))
    out = []
    for shot, (_, read_rng) in zip(shots, streams):
        counts, saturated = digitise(shot, read_noise(exposure, mean.shape, read_rng),
                                     exposure, pattern=pattern, counts_scale=counts_scale)
        out.append((counts, {"scale": scale, "saturated_pixels": saturated,
                             "peak_electrons": float(mean.max()) if mean.size else 0.0}))
    return out
