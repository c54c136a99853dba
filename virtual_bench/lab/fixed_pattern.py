"""The camera's fixed pattern (its pixels' response, PRNU) as a covariance of the 64 numbers.

A pixel whose response is off by a fraction e moves the centroid of every spot that
lights it, by the same amount in every exposure. The roll cage's orientations turn the
source block (near square, centred near the camera's axis) onto itself, so the 0 and 180
degree spots of the block's sources, and the 90 and 270 degree ones, fall within a pixel
or two of each other (on the ideal bench: each range's sixteen spots on eight places, two
by two): their pattern errors are nearly equal, and they do not average out over the
orientations as independent noise would. The straight tracks (or the residuals) measure
each spot's own share of the pattern as noise, but not these correlations, which move
the constants (Py, Pz, ty and F by 1.4x the spot-noise sigma on the ideal bench;
benchmarks/sigma_honesty.py). This module gives them.

Order of calls: `centroid_gradient(image, threshold=...)` -> the pixels of the image's
brightest spot and d(centroid)/d(each pixel's response) (first order, the field's
thresholded centroid); `pattern_covariance(load, plan, source_ids, sigma_response=...)` ->
(64, 64) um^2 = sigma_response^2 G G^T over the pixels the data spots share;
`correlated_part(C)` the part of it the measured spot noise lacks (its off-diagonal);
`pattern_sigma_um(C)` its size per range and axis, the share of the spot noise that
averaging exposures leaves (the Freiburg tests average 16).

It does not model the columns' dark offsets (a few hundredths of a count against the
thousands of a spot's pixels) or hot pixels, and it does not measure the response: its
size is the camera's stated PRNU (`[camera.ccd] pixel_response_sigma`; a flat field
would measure it on a real camera).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from virtual_bench.core.images import Image
from virtual_bench.core.spots import find_spots, parse_threshold

from .measure import data_index
from .plan import Shot


def centroid_gradient(image: Image, *, threshold: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(pixels (n,) flat indices into image.pixels, g (n, 2) um per unit of relative
    response) of the brightest spot: the field's centroid weights each pixel of its box
    above threshold T by (value - T), so a response error e_p of pixel p moves it by
    g_p e_p with g_p = (x_p - c) s_p / sum(value - T), s_p the pixel's signal above the
    image's dark level (the median of the analysis bounds); with a threshold relative to
    the brightest pixel (`%`, `#`), that pixel's response also moves the level. First
    order: the level's rounding to a count is not modelled. None without a spot."""
    a = find_spots(image, threshold, num_spots=1)
    if not a.spots:
        return None
    s = a.spots[0]
    t, l, b, r = s.bbox
    sub = image.pixels[t:b + 1, l:r + 1].astype(float)  # (rows, columns) counts
    on = sub > s.threshold
    weight = float(np.sum(sub[on] - s.threshold))
    if weight <= 0:
        return None
    signal = np.clip(sub - float(np.median(image.roi)), 0.0, None)
    rows, cols = np.mgrid[t:b + 1, l:r + 1]
    p = image.pitch_um
    dx = np.stack([(cols + 0.5) * p - s.x_um, (rows + 0.5) * p - s.y_um], axis=-1)  # um
    g = dx * (signal / weight)[..., None]  # (rows, cols, 2)
    level = parse_threshold(threshold)
    peak = np.unravel_index(np.argmax(sub), sub.shape)
    if level.symbol in "%#" and sub[peak] >= image.roi.max():
        # the level is t % of the way to the brightest pixel (this spot's peak), whose
        # response moves it: dc/dT = -sum over the spot's pixels of (x - c) / weight
        g[peak] -= level.t / 100 * signal[peak] * dx[on].sum(axis=0) / weight
    return (rows * image.pixels.shape[1] + cols)[on], g[on]


def pattern_covariance(load: Callable[[str], Image], plan: list[Shot], source_ids, *,
                       sigma_response: float, threshold: str,
                       left_out=frozenset()) -> np.ndarray:
    """(64, 64) um^2: the data spots' centroid errors from a pixel response pattern of
    sigma_response (independent pixels), sigma_response^2 G G^T with G the spots'
    `centroid_gradient`s over the pixels they light. load(shot name) gives an image;
    the shots in left_out (excluded from the fits) and those without a spot get zero rows.
    Data shots of sources flashed together (`lab.plan.camera_plan`) are not handled: they
    get zero rows."""
    if not sigma_response > 0:
        return np.zeros((64, 64))
    rows, grads = [], []
    for shot in plan:
        if shot.step != "data" or shot.sources or shot.name in left_out:
            continue
        found = centroid_gradient(load(shot.name), threshold=threshold)
        if found is not None:
            rows.append(2 * int(np.ravel_multi_index(data_index(shot, source_ids),
                                                     (2, 4, 4))))  # its x among the 64
            grads.append(found)
    if not grads:
        return np.zeros((64, 64))
    pixels = np.unique(np.concatenate([idx for idx, _ in grads]))
    G = np.zeros((64, pixels.size))  # um per unit response, the numbers' rows
    for k, (idx, g) in zip(rows, grads):
        at = np.searchsorted(pixels, idx)
        G[k, at], G[k + 1, at] = g[:, 0], g[:, 1]
    return sigma_response ** 2 * (G @ G.T)


def pattern_sigma_um(cov: np.ndarray) -> np.ndarray:
    """(2, 2) um [range, axis]: the rms over the data spots (those with a row) of the
    pattern's sigma per number in cov (64, 64)."""
    var = np.diag(cov).reshape(2, 16, 2)
    out = np.zeros((2, 2))
    for k in range(2):
        lit = np.any(var[k] > 0, axis=1)
        if np.any(lit):
            out[k] = np.sqrt(np.mean(var[k][lit], axis=0))
    return out


def correlated_part(cov: np.ndarray) -> np.ndarray:
    """cov (64, 64) less its diagonal: what the pattern adds to a spot noise measured on
    spots that moved across pixels (the tracks) or from the residuals, which already
    hold each number's own share."""
    return cov - np.diag(np.diag(cov))
