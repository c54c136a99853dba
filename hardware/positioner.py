"""Who moves the camera and the block: the operator at a terminal.

The interface is `hardware.adapter.Positioner`. Order of calls: the procedure calls
`positioner.move_to(orientation_deg=..., range_name=..., stage_mm=...)` before the first
image of each new pose; the answer is "confirm" (the pose is set: take the images), "skip"
(leave this pose's images for a later, resumed session) or raises `OperatorAbort`. After an
image whose spots have warnings, the camera calibration (`lab.camera_acquire`) asks
`positioner.review(lines)`: "keep" or "retake".
`ManualPositioner` asks a person, step by step; a motorised stage would implement the same
method (a serial-port stage can come later).
"""
from __future__ import annotations

import sys

from .adapter import OperatorAbort, Positioner


class ManualPositioner(Positioner):
    """Asks the operator to set each pose (confirm, skip, redo the prompt, abort).

    ask: a function that shows a prompt and returns the answer (default: input())."""

    CHOICES = {"": "confirm", "c": "confirm", "s": "skip", "r": "redo", "a": "abort"}

    def __init__(self, ask=None, out=None):
        self.ask = ask or input
        self.out = out or sys.stderr

    def move_to(self, *, orientation_deg: int, range_name: str, stage_mm) -> str:
        stage = "" if not any(stage_mm) else f", source stage at x {stage_mm[0]:+.3f} mm"
        prompt = (f"Mount the camera in the {orientation_deg}-degree position of the roll "
                  f"cage, the source block at the {range_name} range{stage}. "
                  "[Enter/c] confirm, [s] skip, [r] repeat this, [a] abort: ")
        while True:
            try:
                answer = self.ask(prompt)
            except (EOFError, OSError):  # stdin closed or unreadable: nobody can answer
                raise OperatorAbort("no operator to answer (standard input is closed); the "
                                    "images taken so far are kept: resume with --resume "
                                    "from a terminal, or choose --positioner none") from None
            choice = self.CHOICES.get(str(answer).strip().lower())
            if choice == "abort":
                raise OperatorAbort("the operator aborted the session; resume it with --resume")
            if choice in ("confirm", "skip"):
                return choice
            if choice is None:
                print("please answer c, s, r or a", file=self.out)

    def review(self, lines: list[str]) -> str:
        """After an image with warnings: keep it, retake it, or abort."""
        prompt = ("The image has warnings (above). [Enter/k] keep it, [t] take it again, "
                  "[a] abort: ")
        while True:
            try:
                answer = str(self.ask(prompt)).strip().lower()
            except (EOFError, OSError):
                return "keep"  # nobody to ask: the image is kept with its warnings recorded
            if answer in ("", "k"):
                return "keep"
            if answer == "t":
                return "retake"
            if answer == "a":
                raise OperatorAbort("the operator aborted the session; resume it with --resume")
            print("please answer k, t or a", file=self.out)
