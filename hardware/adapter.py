"""The two interfaces of the hardware: the camera adapter and the positioner.

Order of calls: `camera.describe()` once (what it is); then, for each new pose of the
procedure, `positioner.move_to(orientation_deg=..., range_name=..., stage_mm=...)` (the
operator or a motorised stage sets it: "confirm", "skip" or `OperatorAbort`), and for each
image `camera.take_image(orientation_deg=..., range_name=..., source_ids=...)`.
The simulated camera (`hardware.simulated`) and the real one (through the field's
acquisition software) implement the same two methods; the procedure receives a camera
as an object and never imports an implementation. Moving the camera between roll-cage
mounts and the block between ranges is the operator's (or a positioner's) job, not the
camera's: `take_image` says where the camera is so that the simulation can place it.
Implementations: `hardware.simulated`, `hardware.lwdaq`, `hardware.replay` (cameras);
`hardware.positioner` (the operator), `hardware.standin_server` (the stand-in's own).
"""
from __future__ import annotations

import abc
from collections.abc import Sequence

from virtual_bench.core.images import Image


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


class OperatorAbort(RuntimeError):
    """The operator stopped the session; everything taken so far is kept."""


class Positioner(abc.ABC):
    """Whoever sets the pose: mounts the camera in the roll cage, moves the block and the
    source's micrometer stage."""

    @abc.abstractmethod
    def move_to(self, *, orientation_deg: int, range_name: str, stage_mm) -> str:
        """Set the pose; returns "confirm" (take its images) or "skip" (leave them for a
        resumed session), or raises OperatorAbort."""
