"""The two interfaces of the hardware: the camera adapter and the positioner.

Order of calls: `camera.describe()` once (what it is); then, for each new pose of the
procedure, `positioner.move_to(orientation_deg=..., range_name=..., stage_mm=...)` (the
operator or a motorised stage sets it: "confirm", "skip" or `OperatorAbort`), and for each
image `positioner.announce(shot)` (nothing, but for the stand-in's positioners) and
`camera.take_image(shot=..., orientation_deg=..., range_name=..., source_ids=...)`.
The simulated camera (`hardware.simulated`) and the real one (through the field's
acquisition software) implement the same two methods; the procedure receives a camera
as an object and never imports an implementation. Moving the camera between roll-cage
mounts and the block between ranges is the operator's (or a positioner's) job, not the
camera's: `take_image` says where the camera is so that the simulation can place it.

Every image has an identity, `shot`: the name of its shot in the acquisition plan (e.g.
`data_near_o000_s5`), unique in a session. It is what makes a resumed session the session
it resumes: the simulated camera seeds the image's noise from it (never from a count of
the images it has taken), a replay serves the image recorded under it, a real camera
records it. Implementations: `hardware.simulated`, `hardware.lwdaq`, `hardware.replay`
(cameras); `hardware.positioner` (the operator), `hardware.standin_server` (the
stand-in's own).
"""
from __future__ import annotations

import abc
import re
from collections.abc import Sequence

from virtual_bench.core.images import Image

#: What a shot's name may be: one word of letters, digits, '_', '.' and '-'.
SHOT_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def check_shot(shot) -> str:
    """shot as a shot name (SHOT_NAME), or ValueError saying what was expected."""
    if not isinstance(shot, str) or not SHOT_NAME.fullmatch(shot):
        raise ValueError(f"shot {shot!r}: expected the shot's name in the plan, one word of "
                         "letters, digits, '_', '.' or '-' (e.g. data_near_o000_s5)")
    return shot


class CameraAdapter(abc.ABC):
    """A BCAM that takes images of the source block."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """What the camera is: at least {"kind", "id", "sensor", "pitch_um"}."""

    @abc.abstractmethod
    def take_image(self, *, shot: str, orientation_deg: int, range_name: str,
                   source_ids: Sequence[int], stage_mm=(0.0, 0.0)) -> Image:
        """The image of shot `shot` (its name in the plan: the image's identity, see the
        module docstring) with source_ids lit, the camera in roll-cage orientation
        orientation_deg and the block at range_name ("near" or "far"); stage_mm is where
        the operator has moved the source's micrometer stage (global x, y mm; the source
        block calibration). The Image's metadata holds whatever the camera knows about
        how it was taken. Taking the same shot twice gives the same image where the
        camera can (simulated, replay), never another shot's."""


class OperatorAbort(RuntimeError):
    """The operator stopped the session; everything taken so far is kept."""


class Positioner(abc.ABC):
    """Whoever sets the pose: mounts the camera in the roll cage, moves the block and the
    source's micrometer stage."""

    @abc.abstractmethod
    def move_to(self, *, orientation_deg: int, range_name: str, stage_mm) -> str:
        """Set the pose; returns "confirm" (take its images) or "skip" (leave them for a
        resumed session), or raises OperatorAbort."""

    def announce(self, shot: str) -> None:
        """Called before each image with its shot's name. A person or a stage has nothing
        to do with it (this default does nothing); the stand-in's positioners pass it to
        the stand-in server, whose simulated camera renders that shot."""

    def review(self, lines: list[str]) -> str:
        """Called after an image whose spots have warnings (lines: what the operator was
        shown): "keep" it or "retake" it (the same shot again; the image kept is the last
        one), or raises OperatorAbort. Nobody reviews by default: "keep"."""
        return "keep"
