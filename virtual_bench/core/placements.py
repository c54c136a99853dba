"""Where the set-up truly was for each image set: the camera's seating, the roll cage's
placement per orientation and range, the source block's placement per range.

Order of calls: `Placements.draw(model, rng)` (an `core.error_model.ErrorModel`; every
term that is off draws zeros, so the streams of the others do not change) or
`Placements.none()`; then `placements.T_global_mount(apparatus, k, r)` (the camera's true
frame in orientation k at range r) and `placements.sources_global(p_global, r)` (the
block's sources as placed at range r). `source_shift_mount(...)` is the same, to first
order, as each of the 32 data sources' move in its mount frame per unit of each error
(the Jacobian `lab.uncertainty` carries to the constants).

The note (5.1.2): the camera is placed in the roll cage once per calibration, the roll
cage on its brass base for each of the 8 image sets (4 orientations x 2 ranges), the
block twice (near, far). The lab's block calibration and granite bar share the near and
far placements of the 0-degree orientation (they are taken in the same sittings). This
module draws and applies; it fits nothing and measures nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .apparatus import Apparatus
from .error_model import ErrorModel
from .frames import Transform, small_rotation

#: The per-placement error parameters (name, count), in the order of `Placements.vector`.
VECTOR = (("seating_rotation_mrad", 3), ("seating_translation_mm", 3),
          ("cage_rotation_mrad", 24), ("cage_translation_mm", 24),
          ("block_range_mm", 2), ("block_rotation_mrad", 2), ("block_transverse_mm", 4))
N_VECTOR = sum(n for _, n in VECTOR)


def _identity() -> Transform:
    return Transform(np.eye(3), np.zeros(3))


@dataclass(frozen=True)
class Placements:
    """The rigid errors of one calibration's set-up. seating: (6,) the camera on its balls,
    rotation (mrad) then translation (mm), in the mount frame, shared by every image set;
    cage: (2, 4, 6) [range, orientation] the same for the roll cage's placement; block:
    (2, 4) [range] the block's (dx, dy, dz) mm and rotation about z (mrad) at its placement.
    """

    seating: np.ndarray
    cage: np.ndarray
    block: np.ndarray

    @classmethod
    def none(cls) -> "Placements":
        """A perfect set-up."""
        return cls(np.zeros(6), np.zeros((2, 4, 6)), np.zeros((2, 4)))

    @classmethod
    def draw(cls, model: ErrorModel, rng: np.random.Generator) -> "Placements":
        """One set-up at the model's sizes (terms that are off draw zeros, the draws
        themselves are always made: switching one term leaves the others' values)."""
        def d(shape, sigma):
            return rng.normal(0.0, 1.0, shape) * sigma
        seat = np.concatenate([d(3, model.size("camera_seating", "rotation_mrad")),
                               d(3, model.size("camera_seating", "translation_mm"))])
        cage = np.concatenate([d((2, 4, 3), model.size("cage_placement", "rotation_mrad")),
                               d((2, 4, 3), model.size("cage_placement", "translation_mm"))],
                              axis=2)
        block = np.zeros((2, 4))
        block[:, :2] = d((2, 2), model.size("block_transverse", "sigma_mm"))
        block[:, 2] = d(2, 1.0) * range_sigmas_mm(model)  # near, far
        block[:, 3] = d(2, model.size("block_rotation", "sigma_mrad"))
        return cls(seat, cage, block)

    @classmethod
    def from_vector(cls, v: np.ndarray) -> "Placements":
        """From the (N_VECTOR,) parameters in VECTOR's order."""
        v = np.asarray(v, float).reshape(N_VECTOR)
        cage = np.concatenate([v[6:30].reshape(2, 4, 3), v[30:54].reshape(2, 4, 3)], axis=2)
        block = np.column_stack([v[58:62].reshape(2, 2), v[54:56], v[56:58]])
        return cls(np.concatenate([v[0:3], v[3:6]]), cage, block)

    def vector(self) -> np.ndarray:
        """(N_VECTOR,) the parameters in VECTOR's order."""
        return np.concatenate([self.seating[:3], self.seating[3:],
                               self.cage[..., :3].ravel(), self.cage[..., 3:].ravel(),
                               self.block[:, 2], self.block[:, 3], self.block[:, :2].ravel()])

    def is_zero(self) -> bool:
        return not (np.any(self.seating) or np.any(self.cage) or np.any(self.block))

    def T_global_mount(self, apparatus: Apparatus, k: int, r: int) -> Transform:
        """The camera's true frame in orientation k (0..3) at range r (0 near, 1 far): the
        measured mount frame, moved by the cage's placement, then by the seating."""
        def rigid(e):
            return Transform(small_rotation(*(np.asarray(e[:3]) * 1e-3)), np.asarray(e[3:]))
        T = apparatus.T_global_mount(k)
        if not np.any(self.cage[r, k]) and not np.any(self.seating):
            return T
        return T.compose(rigid(self.cage[r, k])).compose(rigid(self.seating))

    def sources_global(self, p_global: np.ndarray, r: int) -> np.ndarray:
        """The block's sources (4, 3) global mm as placed at range r: turned about their
        centroid by the placement's rotation, then moved by its (dx, dy, dz)."""
        dx, dy, dz, rot = self.block[r]
        c = p_global.mean(axis=0)
        th = rot * 1e-3
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        out = np.array(p_global, float)
        out[:, :2] = (out[:, :2] - c[:2]) @ R.T + c[:2] + [dx, dy]
        out[:, 2] += dz
        return out

    def block_rotation_mrad(self, r: int) -> float:
        """The block's extra rotation about z at range r (mrad)."""
        return float(self.block[r, 3])

    def to_json(self) -> dict:
        return {"seating": self.seating.tolist(), "cage": self.cage.tolist(),
                "block": self.block.tolist(),
                "layout": "seating (rot mrad x3, trans mm x3); cage [range][orientation] the "
                          "same; block [range] (dx, dy, dz mm, rotation mrad)"}


def placement_sigmas(model: ErrorModel) -> np.ndarray:
    """(N_VECTOR,) the 1-sigma of each placement parameter under model."""
    sizes = {"seating_rotation_mrad": model.size("camera_seating", "rotation_mrad"),
             "seating_translation_mm": model.size("camera_seating", "translation_mm"),
             "cage_rotation_mrad": model.size("cage_placement", "rotation_mrad"),
             "cage_translation_mm": model.size("cage_placement", "translation_mm"),
             "block_range_mm": range_sigmas_mm(model),
             "block_rotation_mrad": model.size("block_rotation", "sigma_mrad"),
             "block_transverse_mm": model.size("block_transverse", "sigma_mm")}
    return np.concatenate([np.broadcast_to(np.asarray(sizes[name], float), (n,))
                           for name, n in VECTOR])


def range_sigmas_mm(model: ErrorModel) -> np.ndarray:
    """(2,) the block range's 1-sigma at its near and far placements (0 when off)."""
    return np.array([model.size("block_range", "sigma_mm"),
                     model.size("block_range", "sigma_far_mm")])


def source_shift_mount(apparatus: Apparatus, p_sources_global: np.ndarray,
                       step: float = 1e-6) -> np.ndarray:
    """(2, 4, 4, 3, N_VECTOR) d(each data source's position in its true mount frame)
    / d(placement parameter), [range, orientation, source, xyz], by central differences
    (the placements act linearly to first order). p_sources_global: (2, 4, 3) as placed
    without error."""
    out = np.empty((2, 4, 4, 3, N_VECTOR))
    for i in range(N_VECTOR):
        moved = []
        for s in (step, -step):
            v = np.zeros(N_VECTOR)
            v[i] = s
            pl = Placements.from_vector(v)
            moved.append(np.array([[pl.T_global_mount(apparatus, k, r).inverse().apply(
                pl.sources_global(p_sources_global[r], r)) for k in range(4)]
                for r in range(2)]))
        out[..., i] = (moved[0] - moved[1]) / (2 * step)
    return out
