"""The default apparatus: a roll cage and source block like those of the 2000 note.

`note_apparatus()` builds the exact geometry; `note_cameras()` gives the eight cameras of
the note's Table 5 (global-fit constants) as `Camera` objects. The roll cage turns the
camera right-handed about a line parallel to global +z through the block's centre; the
0-degree mount is tilted by small fixed angles so that no axis is exactly aligned.
Numbers here are a plausible reconstruction of the note's bench, not CMM data.
"""
from __future__ import annotations

import numpy as np

from .apparatus import ORIENTATIONS_DEG, Apparatus, roll_rotation
from .camera import Camera
from .frames import Transform, balls_for_frame, small_rotation

#: Table 2 of the note, global x, y mm of sources 5, 6, 7, 8.
NOTE_SOURCES_XY_MM = np.array([[54.568, 72.920], [46.550, 72.880],
                               [46.589, 66.889], [54.616, 66.909]])  # (4, 2)
#: Nominal pivot of the note's cameras, mount mm.
NOTE_PIVOT_MM = np.array([10.0, 17.0, -16.0])
#: Global z of the pivot in the 0-degree orientation and of the two source ranges, mm.
PIVOT_Z_MM = -60.0
NOTE_RANGES_Z_MM = np.array([1140.0, 2540.0])

#: Table 5 of the note: camera, Px Py Pz mm, tx ty mrad, F mm, psi mrad, Dx Dy x 1e3.
NOTE_TABLE5 = [
    ("41", 10.024, 17.014, -16.003, -0.750, -0.299, 153.879, -18.450, 2.249, -0.714),
    ("42", 9.980, 17.016, -15.604, 1.771, -0.947, 153.556, 0.591, 7.791, 0.234),
    ("44", 10.006, 17.040, -14.832, -0.874, -0.742, 153.800, 4.160, 3.427, 0.492),
    ("45", 9.967, 17.037, -14.041, -1.027, 1.483, 153.548, -0.132, 8.942, 3.741),
    ("46", 10.023, 16.991, -16.299, -1.047, 0.306, 153.369, 2.005, 9.358, 1.158),
    ("49", 9.943, 16.987, -16.340, -1.228, 0.340, 153.159, 41.271, 4.996, 2.618),
    ("50", 10.018, 17.026, -15.046, -0.416, 0.862, 153.859, -1.134, 8.621, 1.578),
    ("51", 10.025, 17.042, -15.678, 1.264, -0.532, 151.840, -1.313, 10.608, -5.964),
]


def note_cameras() -> list[Camera]:
    """The eight cameras of the note's Table 5, front-facing TC255P."""
    return [Camera(pivot_mm=r[1:4], axis_mrad=r[4:6], ccd_to_pivot_mm=r[6],
                   ccd_rotation_mrad=r[7], distortion=np.array(r[8:10]) * 1e-3,
                   sensor_code=1, id=f"BCAM{r[0]}") for r in NOTE_TABLE5]


def note_apparatus(*, tilt_mrad=(3.0, -2.0, 1.5), ball_distance_mm: float = 40.0,
                   rng: np.random.Generator | None = None,
                   placement_sigma_mm: float = 0.0, pivot_mount_mm=NOTE_PIVOT_MM,
                   pivot_z_global_mm: float = PIVOT_Z_MM,
                   sources_xy_mm=NOTE_SOURCES_XY_MM) -> Apparatus:
    """The default roll cage, ranges and source block.

    tilt_mrad: fixed rotation (about x, y, z) of the 0-degree mount relative to the table.
    With rng, each of the four mounts is displaced by placement_sigma_mm (1 sigma, per
    coordinate) and turned by placement_sigma_mm / ball_distance_mm rad: a remounted cage.
    The point pivot_mount_mm of the 0-degree camera sits at global z pivot_z_global_mm on
    the roll axis, which runs parallel to global z through the sources' centroid.
    """
    sources_xy_mm = np.asarray(sources_xy_mm, dtype=float)
    roll_axis_xy = sources_xy_mm.mean(axis=0)
    R0 = small_rotation(*(np.asarray(tilt_mrad) * 1e-3))
    pivot_global = np.array([roll_axis_xy[0], roll_axis_xy[1], pivot_z_global_mm])
    t0 = pivot_global - R0 @ np.asarray(pivot_mount_mm, dtype=float)
    axis_point = np.array([roll_axis_xy[0], roll_axis_xy[1], 0.0])
    balls = np.empty((4, 3, 3))
    for k, deg in enumerate(ORIENTATIONS_DEG):
        Rr = roll_rotation(deg)
        R, t = Rr @ R0, Rr @ (t0 - axis_point) + axis_point
        if rng is not None and placement_sigma_mm > 0:
            da = rng.normal(0, placement_sigma_mm / ball_distance_mm, 3)
            R = small_rotation(*da) @ R
            t = t + rng.normal(0, placement_sigma_mm, 3)
        balls[k] = balls_for_frame(Transform(R, t), ball_distance_mm=ball_distance_mm)
    return Apparatus(balls_global=balls, ranges_z_mm=NOTE_RANGES_Z_MM.copy(),
                     sources_xy_mm=sources_xy_mm.copy())
