"""From photo-electrons per pixel to the counts a BCAM's CCD and ADC give, seeded.

Order of calls: `expose(electrons, exposure, rng=..., scale=...)` -> (counts, info). The
model, in this order: an exposure scale (the field's cameras adjust their flash time so
the brightest pixel reaches a target: `peak_electrons`), photon shot noise (Poisson),
the full well (electrons beyond it are lost: no blooming into neighbours), gain
(electrons per count), a dark level, Gaussian read noise, rounding, and clipping to the
ADC's range (8 or 16 bits). It does not model dark current shot noise, smear, the CCD's
charge-transfer inefficiency or the pixel's quantum-efficiency map.
"""
from __future__ import annotations

import numpy as np


def expose(electrons: np.ndarray, exposure: dict, *, rng: np.random.Generator,
           scale: float | None = None) -> tuple[np.ndarray, dict]:
    """Counts (same shape, uint8 or uint16) from mean photo-electrons per pixel.

    electrons: (rows, columns) relative irradiance times pixel area (any unit) unless
    scale is given; scale multiplies it into electrons (default: so that the maximum
    becomes exposure["peak_electrons"]). exposure: the bench's [exposure] table.
    Returns (counts, info) with info = {"scale", "saturated_pixels", "peak_electrons"}.
    """
    e = np.asarray(electrons, dtype=float)
    if scale is None:
        top = e.max()
        scale = exposure["peak_electrons"] / top if top > 0 else 0.0
    mean = np.clip(e * scale, 0, None)
    shot = rng.poisson(mean).astype(float)
    full = exposure["full_well_electrons"]
    shot = np.minimum(shot, full)
    counts = exposure["dark_counts"] + (shot + rng.normal(0.0, exposure["read_noise_electrons"],
                                                          e.shape)) \
        / exposure["gain_electrons_per_count"]
    top_count = 2 ** exposure["bits"] - 1
    counts = np.clip(np.rint(counts), 0, top_count)
    dtype = np.uint8 if exposure["bits"] == 8 else np.uint16
    info = {"scale": float(scale), "saturated_pixels": int(np.sum(counts >= top_count)
                                                           + np.sum((shot >= full) & (counts < top_count))),
            "peak_electrons": float(mean.max()) if mean.size else 0.0}
    return counts.astype(dtype), info
