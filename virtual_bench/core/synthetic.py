"""Synthetic calibration data from the nine-constant model (no rendering), seeded.

Order of calls: `synthetic_measurements(camera, apparatus, seed=...)` -> (Measurements,
truth dict). The truth records the seed, the noise and the block offset drawn, so every
result made from it can be reproduced. This is the model checking itself: it is the
right data for testing the solvers, not for testing the model (the Mitsuba renders of
the virtual bench are).
"""
from __future__ import annotations

import numpy as np

from .apparatus import Apparatus, Measurements, predict_spots
from .camera import Camera


def synthetic_measurements(camera: Camera, apparatus: Apparatus, *, seed: int,
                           spot_sigma_um: float = 0.0, block_offset_sigma_mm: float = 0.0,
                           block_offset_mm=None) -> tuple[Measurements, dict]:
    """The 64 numbers `camera` would measure in `apparatus`, with Gaussian spot noise.

    spot_sigma_um: 1-sigma per coordinate. The block offset is block_offset_mm when
    given, else drawn with block_offset_sigma_mm per axis. Returns (measurements, truth)
    with truth = {seed, spot_sigma_um, block_offset_mm, camera (constants), camera_id,
    camera_lab_string: the 11-field string with Dx Dy, this lab's form, not a camera
    string for the field}.
    """
    rng = np.random.default_rng(seed)
    if block_offset_mm is None:
        block_offset_mm = rng.normal(0.0, block_offset_sigma_mm, 2)
    offset = np.asarray(block_offset_mm, dtype=float).reshape(2)
    spots = predict_spots(camera, apparatus, offset_xy_mm=offset)
    spots = spots + rng.normal(0.0, spot_sigma_um, spots.shape)
    truth = {"seed": int(seed), "spot_sigma_um": float(spot_sigma_um),
             "block_offset_mm": offset.tolist(), "camera": camera.constants_json(),
             "camera_id": camera.id,
             "camera_lab_string": camera.to_string(with_distortion=True)}
    return Measurements(spots), truth
