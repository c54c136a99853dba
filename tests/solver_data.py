"""Cameras like those of the note's Table 5 and model data for the solver tests."""
import numpy as np

from virtual_bench.core.camera import Camera
from virtual_bench.core.note_bench import note_cameras


def table5_like_camera(rng) -> Camera:
    """A random camera within the spread of the note's Table 5."""
    base = note_cameras()[rng.integers(8)]
    return Camera(pivot_mm=base.pivot_mm + rng.normal(0, [0.03, 0.03, 1.0]),
                  axis_mrad=rng.uniform(-1.5, 1.5, 2),
                  ccd_to_pivot_mm=rng.uniform(151.5, 154.0),
                  ccd_rotation_mrad=rng.uniform(-20, 42),
                  distortion=np.array([rng.uniform(1.5e-3, 1.1e-2), rng.uniform(-6e-3, 4e-3)]),
                  sensor_code=1, id="T5")
