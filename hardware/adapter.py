"""The camera adapter interface: what every camera offers the calibration procedure.

Order of calls: `camera.describe()` once (what it is), then `camera.take_image(
orientation_deg=..., range_name=..., source_ids=...)` for each image of the procedure.
The simulated camera (`hardware.simulated`) and the real one (through the field's
acquisition software) implement the same two methods; the procedure receives a camera
as an object and never imports an implementation. Moving the camera between roll-cage
mounts and the block between ranges is the operator's (or a positioner's) job, not the
camera's: `take_image` says where the camera is so that the simulation can place it.
"""
from __future__ import annotations

import abc
from collections.abc import Sequence

from virtual_bench.images import Image


class CameraAdapter(abc.ABC):
    """A BCAM that takes images of the source block."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """What the camera is: at least {"kind", "id", "sensor", "pitch_um"}."""

    @abc.abstractmethod
    def take_image(self, *, orientation_deg: int, range_name: str,
                   source_ids: Sequence[int], stage_mm=(0.0, 0.0)) -> Image:
        """One image with source_ids lit, the camera in roll-cage orientation
        orientation_deg and the block at range_name ("near" or "far"); stage_mm is where
        the operator has moved the source's micrometer stage (global x, y mm; the source
        block calibration). The Image's metadata holds whatever the camera knows about
        how it was taken."""
