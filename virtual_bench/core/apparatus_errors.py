"""The apparatus's own errors, as stated specs, and draws of an apparatus at those specs.

Order of calls: `ApparatusSpec(...)` (the lab's stated CMM accuracy and repeatability,
the mount's seating repeatability, the block calibration's and the rotation bias's
uncertainty) -> `cmm_measured(balls, spec, rng)` (the balls as a CMM reports them),
`seated(balls, spec, rng)` (the frames a seated camera truly has) and
`draw_apparatus(apparatus, spec, rng)` (one apparatus measurement drawn about the one
used: the Monte Carlo of `virtual_bench.lab.uncertainty`). The simulation and the sigma
Monte Carlo use the same draws in the same order. This module fits nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .apparatus import Apparatus
from .frames import Transform, mount_frame, small_rotation


@dataclass(frozen=True)
class ApparatusSpec:
    """1-sigma specs, per coordinate. The note's CMM: 7.6 um accuracy (one offset of a
    whole measurement) and 2.2 um repeatability (each ball), read as 3-D RMS."""

    cmm_accuracy_mm: float = 7.6e-3 / np.sqrt(3)
    cmm_repeatability_mm: float = 2.2e-3 / np.sqrt(3)
    seating_mm: float = 1e-4
    seating_mrad: float = 3e-3
    block_position_mm: float = 1e-3    # each source, from the block calibration
    block_scale: float = 2e-4          # the stage's scale, common to the block
    rotation_mrad: float = 0.0         # the rotation bias's sigma

    @classmethod
    def none(cls) -> "ApparatusSpec":
        """A perfect apparatus (no term)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def is_zero(self) -> bool:
        return not any(vars(self).values())


def cmm_measured(balls_global: np.ndarray, spec: ApparatusSpec, rng) -> np.ndarray:
    """Balls (4, 3, 3) as the CMM reports them: accuracy, one offset of the whole
    measurement (it moves every ball alike); repeatability, each coordinate on its own."""
    return balls_global + rng.normal(0, spec.cmm_accuracy_mm, 3) \
        + rng.normal(0, spec.cmm_repeatability_mm, balls_global.shape)


def seated(balls_global: np.ndarray, spec: ApparatusSpec, rng) -> np.ndarray:
    """Balls (4, 3, 3) re-expressed so that each mount's frame is the camera's: the balls'
    frame moved by the seating error (a rotation, then a translation, per mount)."""
    balls = np.array(balls_global, dtype=float)
    for k in range(4):
        T = mount_frame(*balls[k])
        seat = Transform(small_rotation(*rng.normal(0, spec.seating_mrad * 1e-3, 3)),
                         rng.normal(0, spec.seating_mm, 3))
        balls[k] = T.compose(seat).apply(T.inverse().apply(balls[k]))
    return balls


def draw_apparatus(app: Apparatus, spec: ApparatusSpec, rng) -> Apparatus:
    """One apparatus drawn about `app` at `spec`: CMM, seating, block positions and scale,
    rotation bias (in that order of draws)."""
    balls = seated(cmm_measured(app.balls_global, spec, rng), spec, rng)
    xy = app.sources_xy_mm
    c = xy.mean(axis=0)
    xy = c + (xy - c) * (1 + rng.normal(0, spec.block_scale)) \
        + rng.normal(0, spec.block_position_mm, xy.shape)
    return Apparatus(balls_global=balls, ranges_z_mm=app.ranges_z_mm, sources_xy_mm=xy,
                     source_rotation_mrad=app.source_rotation_mrad
                     + rng.normal(0, spec.rotation_mrad), source_ids=app.source_ids)


#: The apparatus's error parameters in the order of `perturbed`'s vector: (name, the spec
#: field of its 1-sigma, how many). Units: mm, mrad, and the block scale as a fraction.
PARAMETERS = (("cmm_offset_mm", "cmm_accuracy_mm", 3),
              ("cmm_ball_mm", "cmm_repeatability_mm", 36),
              ("seating_rotation_mrad", "seating_mrad", 12),
              ("seating_translation_mm", "seating_mm", 12),
              ("block_source_mm", "block_position_mm", 8),
              ("block_scale", "block_scale", 1),
              ("block_rotation_mrad", "rotation_mrad", 1))
N_PARAMETERS = sum(n for _, _, n in PARAMETERS)


def parameter_sigmas(spec: ApparatusSpec) -> np.ndarray:
    """(N_PARAMETERS,) the 1-sigma of each error parameter under spec."""
    return np.concatenate([np.full(n, getattr(spec, field)) for _, field, n in PARAMETERS])


def perturbed(app: Apparatus, p: np.ndarray) -> Apparatus:
    """The apparatus as it truly is when its measurement is off by the error parameters p
    (N_PARAMETERS,) (`PARAMETERS`): the balls moved by the CMM's offset and each ball's own
    error, each mount's frame by the camera's seating (a rotation, then a translation, in
    the mount frame), the block's sources moved, scaled about their centroid and turned.
    It is `draw_apparatus` with given values instead of drawn ones, for linear
    propagation."""
    p = np.asarray(p, dtype=float).reshape(N_PARAMETERS)
    balls = app.balls_global + p[0:3] + p[3:39].reshape(4, 3, 3)
    rot, trans = p[39:51].reshape(4, 3) * 1e-3, p[51:63].reshape(4, 3)
    for k in range(4):
        T = mount_frame(*balls[k])
        balls[k] = T.compose(Transform(small_rotation(*rot[k]), trans[k])).apply(
            T.inverse().apply(balls[k]))
    xy = app.sources_xy_mm
    c = xy.mean(axis=0)
    xy = c + (xy - c) * (1 + p[71]) + p[63:71].reshape(4, 2)
    return Apparatus(balls_global=balls, ranges_z_mm=app.ranges_z_mm, sources_xy_mm=xy,
                     axis_direction=app.axis_direction,
                     source_rotation_mrad=app.source_rotation_mrad + p[72],
                     source_ids=app.source_ids)
