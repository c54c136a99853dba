"""Where a camera's bearings start: the entrance pupil, found from the geometry.

Order of calls: `entrance_pupil_mount(optics)` -> the centre (3,) mm, mount frame, of the
paraxial entrance pupil: the point that the object-space chief rays (the rays through the
stop's centre) pass through, found with the float64 reference tracer; for an ideal
camera it is the exact pivot (Appendix I). `radiance_centroid_mm(radiance, radius_mm)` ->
the light's centroid (2,) over a hole, block x, y: the effective source position's offset
from the hole's centre. Neither fits the nine-constant model.
"""
from __future__ import annotations

import numpy as np

from .optics import Optics
from .rays import RadianceMap, start_z_mm
from .reference import trace_reference


def _chief_ray(optics: Optics, d: np.ndarray) -> np.ndarray:
    """The start point (3,) on the start plane of the ray of direction d through the
    stop's centre (solved with a linear model of the stop crossing, then refined)."""
    z = start_z_mm(optics)
    target = optics.stop_centre_mm
    uv = np.zeros(2)
    for _ in range(4):
        pts = uv + np.array([[0.0, 0.0], [1e-3, 0.0], [0.0, 1e-3]])
        o = np.column_stack([pts, np.full(3, z)])
        res = trace_reference(optics, {"o": o, "d": np.tile(d, (3, 1)), "w": np.ones(3)})
        s = res["p_stop"][:, :2]
        J = np.column_stack([(s[1] - s[0]) / 1e-3, (s[2] - s[0]) / 1e-3])
        uv = uv + np.linalg.solve(J, target - s[0])
    return np.array([uv[0], uv[1], z])


def entrance_pupil_mount(optics: Optics, *, angle_mrad: float = 5.0) -> np.ndarray:
    """The point (3,) mm, mount frame, nearest to the chief rays of four directions
    angle_mrad off the axis (the paraxial entrance pupil's centre)."""
    a = angle_mrad * 1e-3
    dirs = [np.array([sx * a, sy * a, -1.0]) for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1))]
    A, b = np.zeros((3, 3)), np.zeros(3)
    for d in dirs:
        d = d / np.linalg.norm(d)
        p = _chief_ray(optics, d)
        P = np.eye(3) - np.outer(d, d)  # the closest point to every line
        A += P
        b += P @ p
    return np.linalg.solve(A, b) + optics.lens_mount_mm


def radiance_centroid_mm(radiance: RadianceMap, radius_mm: float, n: int = 257) -> np.ndarray:
    """Centroid (2,) mm, block x, y, of the radiance over the disk of radius_mm."""
    c = np.linspace(-radius_mm, radius_mm, n)
    xx, yy = np.meshgrid(c, c)
    w = np.where(np.hypot(xx, yy) <= radius_mm, radiance(xx, yy), 0.0)
    return np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
