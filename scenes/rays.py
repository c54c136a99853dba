"""Ray bundles from a source hole to the camera's entrance, shared by both tracers.

Order of calls: `Hole.for_source(optics, p_source_mount, R_mount_block)` places the 2 mm
exit of one source hole; `source_rays(optics, hole, radiance, n_rays=..., seed=...)` draws
scrambled Sobol points on the hole's exit disk and on an entrance disk in the lens plane
and returns rays that start just in front of the camera, in float64, with weights that
are flux (radiance x geometric factor / pdf). The rays cross the 1-3 m to the camera in
float64 here, so no tracer sees the source's large coordinates.

The radiance map is a function of hole-block coordinates (mm, along the block's x and y),
the same in every roll-cage orientation; it does not vary with direction (the camera
subtends ~3 mrad, over which the opal glass is Lambertian). Nothing here is traced.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.stats import qmc

from .optics import Optics

#: A radiance map: (x_block_mm, y_block_mm) arrays -> relative radiance, same shape.
RadianceMap = Callable[[np.ndarray, np.ndarray], np.ndarray]


def uniform_radiance(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The uniformly lit hole."""
    return np.ones_like(np.asarray(x, dtype=float))


def gradient_radiance(gx_per_mm: float, gy_per_mm: float) -> RadianceMap:
    """1 + gx x + gy y: a linear radiance gradient over the hole (fractional per mm)."""
    return lambda x, y: 1.0 + gx_per_mm * np.asarray(x) + gy_per_mm * np.asarray(y)


@dataclass(frozen=True)
class Hole:
    """The exit disk of one source hole, in the optics frame."""

    centre: np.ndarray  # (3,) optics mm
    ex: np.ndarray      # (3,) the block's x axis
    ey: np.ndarray      # (3,) the block's y axis
    n: np.ndarray       # (3,) the face normal, towards the camera
    radius_mm: float

    @classmethod
    def for_source(cls, optics: Optics, p_source_mount: np.ndarray,
                   R_mount_block: np.ndarray, radius_mm: float = 1.0) -> "Hole":
        """The hole at p_source_mount (3,); R_mount_block (3, 3) has the block's x, y and
        face normal (global -z for the default bench) as columns, in mount axes."""
        R = np.asarray(R_mount_block, dtype=float)
        return cls(optics.mount_to_optics(p_source_mount), R[:, 0], R[:, 1], R[:, 2],
                   radius_mm)


def entrance_disk_mm(optics: Optics) -> tuple[np.ndarray, float]:
    """Centre (2,) and radius of the lens-plane disk that holds every ray that can pass
    the stop: the paraxial entrance pupil (the stop seen through a lens of focal length
    f), enlarged by 10 % and 0.3 mm (the tracers check that no ray near its rim reaches
    the CCD)."""
    f = optics.lens["focal_length_mm"]
    g = -optics.stop_z_mm
    scale = f / (f - g) if g < f else 2.0
    return optics.stop_centre_mm * scale, optics.stop_radius_mm * scale * 1.1 + 0.3


def start_z_mm(optics: Optics) -> float:
    """Optics-frame z where rays start: 2 mm in front of the first surface."""
    if optics.filter is not None:
        return optics.filter["z_front_mm"] + 2.0
    front = optics.lens["centre_thickness_mm"] / 2 if optics.lens["kind"] == "thick" else 0.0
    return front + 2.0


def _disk(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shirley-Chiu concentric map of the unit square to the unit disk."""
    a, b = 2 * u - 1, 2 * v - 1
    r = np.where(np.abs(a) > np.abs(b), a, b)
    phi = np.where(np.abs(a) > np.abs(b), np.pi / 4 * b / np.where(a == 0, 1, a),
                   np.pi / 2 - np.pi / 4 * a / np.where(b == 0, 1, b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    return r * np.cos(phi), r * np.sin(phi)


SAMPLERS = ("sobol", "random")


def source_rays(optics: Optics, hole: Hole, radiance: RadianceMap = uniform_radiance, *,
                n_rays: int, seed: int, sampler: str = "sobol") -> dict:
    """n_rays rays (a power of two) from hole towards the entrance disk.

    sampler: "sobol" (scrambled Sobol, Owen-scrambled by scipy: unbiased, error ~1/N) or
    "random" (independent uniform points: error ~1/sqrt(N)); both seeded.

    Returns {"o": (N, 3), "d": (N, 3) unit, "w": (N,) W-like flux, "r_entrance": (N,)
    radius of each ray's entrance point over the disk's radius}, optics frame, float64.
    """
    if n_rays < 2 or n_rays & (n_rays - 1):
        raise ValueError(f"n_rays must be a power of two >= 2, got {n_rays}")
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler {sampler!r}: expected one of {', '.join(SAMPLERS)}")
    if sampler == "sobol":
        # scipy's scrambles of consecutive integer seeds are not independent (measured:
        # seeds 1-6 gave centroids within 0.005 um of each other, spread 0.015 um): the
        # seed goes through a SeedSequence with a salt first
        q = qmc.Sobol(d=4, scramble=True, seed=np.random.default_rng([seed, 0x5B0B])
                      ).random(n_rays)  # (N, 4)
    else:
        q = np.random.default_rng(seed).random((n_rays, 4))
    hx, hy = _disk(q[:, 0], q[:, 1])
    ex_, ey_ = _disk(q[:, 2], q[:, 3])
    ce, re = entrance_disk_mm(optics)
    xb, yb = hx * hole.radius_mm, hy * hole.radius_mm  # block-frame hole coordinates
    p_h = hole.centre + xb[:, None] * hole.ex + yb[:, None] * hole.ey  # (N, 3)
    p_e = np.stack([ce[0] + ex_ * re, ce[1] + ey_ * re, np.zeros_like(ex_)], axis=1)  # (N, 3)
    d = p_e - p_h
    r2 = np.einsum("ij,ij->i", d, d)
    d /= np.sqrt(r2)[:, None]
    cos_h = np.abs(d @ hole.n)
    cos_e = np.abs(d[:, 2])
    area = np.pi * hole.radius_mm ** 2 * np.pi * re ** 2
    w = np.asarray(radiance(xb, yb), dtype=float) * cos_h * cos_e / r2 * area / n_rays
    t = (start_z_mm(optics) - p_h[:, 2]) / d[:, 2]
    o = p_h + t[:, None] * d
    return {"o": o, "d": d, "w": w, "r_entrance": np.hypot(ex_, ey_)}
