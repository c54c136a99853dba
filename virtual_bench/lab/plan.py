"""The note's procedure as an acquisition plan: every image of one calibration, in order.

Order of calls: `acquisition_plan(source_ids, stage_centres_mm=...)` -> the list of
`Shot`s in the note's order: the source block calibration (4.1.1: one source on a
micrometer stage at the near range, 21 positions 0.5 mm apart at 0 and 90 degrees, about
a centre per orientation that keeps every spot inside the driver's analysis bounds, as
`lab.stage_scan` finds it; then the block's four sources), the granite
bar (4.1.2: a source slid along a horizontal line at the far range), and the data (4.2:
near range 0/90/180/270, then far, four sources each, one lit source per image). The next
arrows are `lab.acquire` (take the plan with a camera) and `lab.measure` (its spots).
`camera_plan(source_ids, one_at_a_time=..., exposures=...)` is the camera's data alone, for
a calibration that takes the block from an apparatus file (`lab.camera_flow`): the 8 poses
with the four sources flashed together (8 images, as the field calibrates), or one source
at a time (32), each image repeated `exposures` times (`_e1`, `_e2`, ... in its name).
A new step of the procedure is a new kind of Shot here. Nothing is taken or measured here.
"""
from __future__ import annotations

from dataclasses import dataclass

from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES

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
    #: the sources flashed together in this image (empty: source_id alone)
    sources: tuple[int, ...] = ()

    @property
    def lit(self) -> tuple[int, ...]:
        """The sources lit for this image."""
        return self.sources or (self.source_id,)

    def to_json(self) -> dict:
        """The shot as recorded in each image's sidecar and in the session's plan (a
        flashed shot also lists its sources)."""
        out = {"name": self.name, "step": self.step, "stage_mm": list(self.stage_mm),
               "orientation_deg": self.orientation_deg, "range": self.range_name,
               "source_id": self.source_id}
        if self.sources:
            out["sources"] = list(self.sources)
        return out


def stage_positions_mm(centre_mm: float) -> list[float]:
    """The STAGE_STEPS stage positions (global x, mm) of a scan about centre_mm."""
    return [centre_mm + (i - (STAGE_STEPS - 1) / 2) * STAGE_STEP_MM for i in range(STAGE_STEPS)]


def acquisition_plan(source_ids=(5, 6, 7, 8), *,
                     stage_centres_mm: dict[int, float] | None = None) -> list[Shot]:
    """Every image of one calibration, in the order they are taken (module docstring).
    stage_centres_mm: {0: mm, 90: mm}, the centre of each orientation's stage scan
    (default 0: about the block's first source)."""
    ids = [int(i) for i in source_ids]
    first = ids[0]
    centres = {0: 0.0, 90: 0.0, **(stage_centres_mm or {})}
    if set(centres) != {0, 90}:
        raise ValueError(f"stage_centres_mm {stage_centres_mm}: expected keys 0 and 90")
    plan = []
    for o in (0, 90):
        for i, x in enumerate(stage_positions_mm(float(centres[o]))):
            plan.append(Shot(f"stage_o{o:03d}_i{i:02d}", "stage", o, "near", first, (x, 0.0)))
    plan += [Shot(f"block_o000_s{s}", "block", 0, "near", s) for s in ids]
    for i in range(GRANITE_POSITIONS):
        x = GRANITE_FROM_MM + i * (GRANITE_TO_MM - GRANITE_FROM_MM) / (GRANITE_POSITIONS - 1)
        plan.append(Shot(f"granite_i{i:02d}", "granite", 0, "far", first, (x, 0.0)))
    for r in RANGE_NAMES:
        for o in ORIENTATIONS_DEG:
            plan += [Shot(f"data_{r}_o{o:03d}_s{s}", "data", o, r, s) for s in ids]
    return plan


#: The most exposures of one image that `camera_plan` takes (they are averaged).
MAX_EXPOSURES = 100


def data_shot_name(range_name: str, orientation_deg: int, source_id: int) -> str:
    """The name of one source's data spot (and of its image when taken alone)."""
    return f"data_{range_name}_o{int(orientation_deg):03d}_s{int(source_id)}"


def camera_plan(source_ids=(5, 6, 7, 8), *, one_at_a_time: bool = False,
                exposures: int = 1) -> list[Shot]:
    """The camera's data only (module docstring): near 0/90/180/270, then far; per pose
    one image with every source flashed (`data_near_o000_all`), or one per source
    (`data_near_o000_s5`, the main plan's names), each taken `exposures` times."""
    ids = tuple(int(i) for i in source_ids)
    if not 1 <= int(exposures) <= MAX_EXPOSURES:
        raise ValueError(f"exposures {exposures}: expected 1 to {MAX_EXPOSURES}")
    tags = [""] if exposures == 1 else [f"_e{e + 1}" for e in range(int(exposures))]
    plan = []
    for r in RANGE_NAMES:
        for o in ORIENTATIONS_DEG:
            if one_at_a_time:
                plan += [Shot(data_shot_name(r, o, s) + t, "data", o, r, s)
                         for s in ids for t in tags]
            else:
                plan += [Shot(f"data_{r}_o{o:03d}_all{t}", "data", o, r, ids[0], sources=ids)
                         for t in tags]
    return plan
