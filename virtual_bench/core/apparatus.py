"""The calibration apparatus (roll cage, ranges, source block) and the 64 measurements.

Order of calls: an `Apparatus` (from a database file or `note_bench.note_apparatus()`)
gives `T_global_mount(k)` for each roll-cage orientation k and `sources_mount(...)`, the
source positions in each orientation's mount frame; `predict_spots(camera, apparatus)`
gives the 64 numbers a camera would measure; `Measurements` holds measured ones.

Array layout everywhere: [range (near, far), orientation (0, 90, 180, 270), source, xyz].
The source block's rotation `source_rotation_mrad` turns the listed source positions
about their centroid, right-handed about global +z. This module does not fit anything.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .frames import Transform, mount_frame, mount_frames_batch, rotation_about

ORIENTATIONS_DEG = (0, 90, 180, 270)
RANGE_NAMES = ("near", "far")
DEFAULT_SOURCE_IDS = (5, 6, 7, 8)
_FRAMES: dict = {}  # mount_frames' results: balls' bytes -> four Transforms, read-only
_KEEP_FRAMES = 64  # ball sets kept (a fit's or a budget's apparatus share their balls)


def mount_frames(balls_global: np.ndarray) -> tuple[Transform, ...]:
    """The four T_global_mount of balls_global (4, 3, 3) mm (`frames.mount_frame` of
    each), kept for the last _KEEP_FRAMES ball sets: many apparatus share their balls
    (the block moved or turned, the balls not), and each is built often. The Transforms'
    arrays are read-only, as they are shared. Raises ValueError naming the mount."""
    key = balls_global.tobytes()
    if key not in _FRAMES:
        try:  # the four at once (the same floats as one by one)
            R, t = mount_frames_batch(*np.moveaxis(balls_global, 1, 0))
        except ValueError:
            for k, deg in enumerate(ORIENTATIONS_DEG):  # which mount, and why
                try:
                    mount_frame(*balls_global[k])
                except ValueError as e:
                    raise ValueError(f"mount {deg} deg: {e}") from None
            raise
        R.setflags(write=False)
        t.setflags(write=False)
        frames = [Transform(R[k], t[k]) for k in range(len(ORIENTATIONS_DEG))]
        if len(_FRAMES) >= _KEEP_FRAMES:
            _FRAMES.pop(next(iter(_FRAMES)))
        _FRAMES[key] = tuple(frames)
    return _FRAMES[key]


@dataclass(frozen=True)
class Apparatus:
    """An apparatus measurement (SPEC 4): what the CMM and the block calibration give.

    balls_global: (4, 3, 3) mm, [orientation, cone/slot/flat, xyz].
    ranges_z_mm: (2,) global z of the source block face at the near and far range.
    sources_xy_mm: (4, 2) global x, y of the four sources, up to the block's offset.
    """

    balls_global: np.ndarray
    ranges_z_mm: np.ndarray
    sources_xy_mm: np.ndarray
    axis_direction: float = 0.0
    source_rotation_mrad: float = 0.0
    source_ids: tuple[int, ...] = DEFAULT_SOURCE_IDS
    frames: tuple[Transform, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        b = np.asarray(self.balls_global, dtype=float)
        if b.shape != (4, 3, 3):
            raise ValueError(f"balls_global has shape {b.shape}, expected (4, 3, 3)")
        z = np.asarray(self.ranges_z_mm, dtype=float).reshape(2)
        s = np.asarray(self.sources_xy_mm, dtype=float)
        if s.shape != (4, 2):
            raise ValueError(f"sources_xy_mm has shape {s.shape}, expected (4, 2)")
        object.__setattr__(self, "balls_global", b)
        object.__setattr__(self, "ranges_z_mm", z)
        object.__setattr__(self, "sources_xy_mm", s)
        object.__setattr__(self, "frames", mount_frames(b))

    def T_global_mount(self, k: int) -> Transform:
        """Mount -> global transform of roll-cage orientation index k (0..3)."""
        return self.frames[k]

    def sources_global(self, *, offset_xy_mm=(0.0, 0.0), rotation_mrad: float = 0.0
                       ) -> np.ndarray:
        """Global source positions (2, 4, 3) mm: [range, source, xyz].

        The listed x, y turned by source_rotation_mrad + rotation_mrad about their centroid,
        then shifted by offset_xy_mm (the block's unknown transverse offset).
        """
        xy = self.sources_xy_mm
        c = xy.mean(axis=0)
        th = (self.source_rotation_mrad + rotation_mrad) * 1e-3
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        xy = (xy - c) @ R.T + c + np.asarray(offset_xy_mm, dtype=float)
        out = np.empty((2, 4, 3))
        out[:, :, :2] = xy
        out[:, :, 2] = self.ranges_z_mm[:, None]
        return out

    def sources_mount(self, **kw) -> np.ndarray:
        """Source positions in each orientation's mount frame, (2, 4, 4, 3) mm:
        [range, orientation, source, xyz]. Keywords as for `sources_global`."""
        g = self.sources_global(**kw)  # (2, 4, 3)
        out = np.empty((2, 4, 4, 3))
        for k in range(4):
            out[:, k] = self.frames[k].inverse().apply(g)
        return out

    def to_numbers(self) -> np.ndarray:
        """The 48 numbers of the field's apparatus measurement data (SPEC 4)."""
        return np.concatenate([self.balls_global.reshape(-1), self.ranges_z_mm,
                               self.sources_xy_mm.reshape(-1),
                               [self.axis_direction, self.source_rotation_mrad]])

    @classmethod
    def from_numbers(cls, numbers) -> "Apparatus":
        """Inverse of `to_numbers`; numbers: (48,)."""
        n = np.asarray(numbers, dtype=float)
        if n.shape != (48,):
            raise ValueError(f"apparatus data has {n.size} numbers, expected 48")
        return cls(balls_global=n[:36].reshape(4, 3, 3), ranges_z_mm=n[36:38],
                   sources_xy_mm=n[38:46].reshape(4, 2), axis_direction=float(n[46]),
                   source_rotation_mrad=float(n[47]))


@dataclass(frozen=True)
class Measurements:
    """Spot positions of one roll-cage calibration: spots_um (2, 4, 4, 2) um,
    [range, orientation, source, xy], sources in the apparatus's order."""

    spots_um: np.ndarray

    def __post_init__(self):
        s = np.asarray(self.spots_um, dtype=float)
        if s.shape != (2, 4, 4, 2):
            raise ValueError(f"spots_um has shape {s.shape}, expected (2, 4, 4, 2)")
        object.__setattr__(self, "spots_um", s)

    def to_numbers(self) -> np.ndarray:
        """The 64 numbers of a device calibration entry, in the field's order."""
        return self.spots_um.reshape(-1).copy()

    def missing(self) -> list[str]:
        """Names of the spots that are not finite (left out of the fits), e.g.
        "near 0 deg source index 2"."""
        bad = ~np.isfinite(self.spots_um).all(axis=-1)  # (2, 4, 4)
        return [f"{RANGE_NAMES[r]} {ORIENTATIONS_DEG[k]} deg source index {s}"
                for r, k, s in zip(*np.nonzero(bad))]

    @classmethod
    def from_numbers(cls, numbers) -> "Measurements":
        n = np.asarray(numbers, dtype=float)
        if n.shape != (64,):
            raise ValueError(f"device calibration data has {n.size} numbers, expected 64")
        return cls(n.reshape(2, 4, 4, 2))


def predict_spots(camera: Camera, apparatus: Apparatus, *, offset_xy_mm=(0.0, 0.0),
                  rotation_mrad: float = 0.0) -> np.ndarray:
    """Spots (2, 4, 4, 2) um that `camera` sees in `apparatus`, by the nine-constant model.

    The block is offset by offset_xy_mm and turned by rotation_mrad beyond what the
    apparatus lists. No noise is added.
    """
    return camera.image_of(apparatus.sources_mount(offset_xy_mm=offset_xy_mm,
                                                   rotation_mrad=rotation_mrad))


def roll_rotation(angle_deg: float) -> np.ndarray:
    """(3, 3) rotation of the roll cage by angle_deg, right-handed about global +z."""
    return rotation_about([0.0, 0.0, 1.0], np.radians(angle_deg))
