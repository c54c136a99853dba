"""The note's procedure as an acquisition plan, and taking it with any camera.

Order of calls: `acquisition_plan(source_ids)` -> the list of `Shot`s in the note's order:
the source block calibration (4.1.1: one source on a micrometer stage at the near range,
21 positions 0.5 mm apart at 0 and 90 degrees, then the block's four sources), the granite
bar (4.1.2: a source slid along a horizontal line at the far range), and the data (4.2:
near range 0/90/180/270, then far, four sources each, one lit source per image);
`acquire(camera, session, plan)` takes every shot not yet in the session and records it
as it comes; `measure(session, plan)` reads every image back from the session and
measures its spot with the field's analysis. The camera is any `CameraAdapter`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from .session import Session, SessionError
from .spots import find_spots

THRESHOLD = "10 #"
STAGE_STEPS, STAGE_STEP_MM = 21, 0.5
# the granite bar: the first source slid from -30 to +12 mm along global x at the far range,
# a track across most of the CCD of the default bench (its spot starts left of centre)
GRANITE_POSITIONS, GRANITE_FROM_MM, GRANITE_TO_MM = 15, -30.0, 12.0


@dataclass(frozen=True)
class Shot:
    """One planned image: which step, pose, lit source and stage position (global mm)."""

    name: str
    step: str  # "stage", "block", "granite" or "data"
    orientation_deg: int
    range_name: str
    source_id: int
    stage_mm: tuple[float, float] = (0.0, 0.0)


def acquisition_plan(source_ids=(5, 6, 7, 8)) -> list[Shot]:
    """Every image of one calibration, in the order they are taken (module docstring)."""
    ids = [int(i) for i in source_ids]
    first = ids[0]
    plan = []
    for o in (0, 90):
        for i in range(STAGE_STEPS):
            x = (i - (STAGE_STEPS - 1) / 2) * STAGE_STEP_MM
            plan.append(Shot(f"stage_o{o:03d}_i{i:02d}", "stage", o, "near", first, (x, 0.0)))
    plan += [Shot(f"block_o000_s{s}", "block", 0, "near", s) for s in ids]
    for i in range(GRANITE_POSITIONS):
        x = GRANITE_FROM_MM + i * (GRANITE_TO_MM - GRANITE_FROM_MM) / (GRANITE_POSITIONS - 1)
        plan.append(Shot(f"granite_i{i:02d}", "granite", 0, "far", first, (x, 0.0)))
    for r in RANGE_NAMES:
        for o in ORIENTATIONS_DEG:
            plan += [Shot(f"data_{r}_o{o:03d}_s{s}", "data", o, r, s) for s in ids]
    return plan


def spot_of(image, *, threshold: str = THRESHOLD) -> dict:
    """The brightest spot of image by the field's analysis, as a plain dict (x_um, y_um,
    the field's other numbers, the lab's sigma and the warnings); None fields if none."""
    a = find_spots(image, threshold, num_spots=1)
    if not a.spots:
        return {"x_um": None, "y_um": None, "warnings": a.warnings}
    s = a.spots[0]
    return {"x_um": s.x_um, "y_um": s.y_um, "num_pixels": s.num_pixels, "peak": s.peak,
            "accuracy_um": s.accuracy_um, "threshold": s.threshold, "sigma_um": s.sigma_um,
            "warnings": a.warnings}


def acquire(camera, session: Session, plan: list[Shot], *, positioner=None,
            progress=None) -> int:
    """Take every shot of plan that the session lacks; returns how many were taken.
    Each image is written (with its spot) before the next is taken. With a positioner
    (hardware.positioner), each new pose is asked for first; a skipped pose's shots are
    left for a resumed session."""
    taken = 0
    pose, skip = None, False
    for index, shot in enumerate(plan):
        here = (shot.orientation_deg, shot.range_name, shot.stage_mm)
        if positioner is not None and not session.done(shot.name) and here != pose:
            pose = here
            skip = positioner.move_to(orientation_deg=shot.orientation_deg,
                                      range_name=shot.range_name,
                                      stage_mm=shot.stage_mm) == "skip"
        if skip and here == pose:
            continue
        if not session.done(shot.name):
            img = camera.take_image(orientation_deg=shot.orientation_deg,
                                    range_name=shot.range_name, source_ids=[shot.source_id],
                                    stage_mm=shot.stage_mm)
            img.metadata["shot"] = {"name": shot.name, "index": index, "step": shot.step,
                                    "stage_mm": list(shot.stage_mm),
                                    "orientation_deg": shot.orientation_deg,
                                    "range": shot.range_name, "source_id": shot.source_id}
            session.record(shot.name, img, spot_of(img))
            taken += 1
        if progress:
            progress(shot)
    return taken


SPOT_SOURCES = ("field", "render")


def measure(session: Session, plan: list[Shot], *, threshold: str = THRESHOLD,
            source: str = "field") -> dict:
    """{shot name: (x_um, y_um)} measured again from the session's image files (source
    "field"), or the renderer's noise-free centroid of the light from each sidecar
    ("render": the simulated camera's truth, for studies with the spot noise off)."""
    if source not in SPOT_SOURCES:
        raise ValueError(f"spot source {source!r}: expected one of {', '.join(SPOT_SOURCES)}")
    out = {}
    for shot in plan:
        img, meta = session.load(shot.name)
        if source == "render":
            out[shot.name] = tuple(meta["spots"][0]["centroid_um"])
            continue
        s = spot_of(img, threshold=threshold)
        if s["x_um"] is None:
            raise SessionError(f"session image {shot.name}: no spot: {'; '.join(s['warnings'])}")
        out[shot.name] = (s["x_um"], s["y_um"])
    return out


def data_spots(spots: dict, plan: list[Shot], source_ids) -> np.ndarray:
    """The 64 numbers (2, 4, 4, 2) um of the data step, [range, orientation, source, xy]."""
    ids = [int(i) for i in source_ids]
    out = np.full((2, 4, 4, 2), np.nan)
    for shot in plan:
        if shot.step == "data":
            out[RANGE_NAMES.index(shot.range_name), ORIENTATIONS_DEG.index(shot.orientation_deg),
                ids.index(shot.source_id)] = spots[shot.name]
    return out
