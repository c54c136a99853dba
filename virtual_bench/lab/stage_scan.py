"""Where the source block calibration's stage scan runs: inside the driver's bounds.

Order of calls: `stage_centres_mm(bench)` -> {0: mm, 90: mm}, the centre of each
orientation's 21-position scan (`lab.plan.acquisition_plan(stage_centres_mm=...)`).

A real acquisition analyses the driver's bounds (`core.sensors`: TC255P columns 20-343,
rows 1-243); a spot that reaches past them is cut and its centroid biased. The operator
plans the scan from the bench's nominal geometry, as this does: the light of the scanned
source is traced (the numpy reference tracer, a uniformly lit hole, 2048 rays) at every
stage position of a 0.5 mm grid within +-REACH_MM, and the scan is the window of 21
positions whose spots all stay MARGIN_PX inside the bounds, nearest to the note's (centred
on the block's source, 0 mm). It uses the nominal apparatus, never a camera's truth, and
does not check the granite bar or the data (their spots are checked when measured).
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.bench import Bench

from scenes.render import BenchRenderer

from .plan import STAGE_STEP_MM, STAGE_STEPS

REACH_MM = 15.0  # the stage's travel searched, each way
MARGIN_PX = 3  # the light's extent must stay this far inside the bounds


class StageScanError(ValueError):
    """No scan of the stage keeps the spot inside the driver's bounds."""


def _inside(renderer: BenchRenderer, orientation_deg: int, source_id: int, x_mm: float) -> bool:
    """True when all the light of the source at stage x_mm lands MARGIN_PX inside the
    driver's bounds (and on the CCD)."""
    sensor = renderer.optics.sensor
    top, left, bottom, right = sensor.driver_bounds
    hole = renderer.hole(orientation_deg, "near", source_id, shift_global_mm=(x_mm, 0.0, 0.0))
    out = renderer.trace(hole, n_rays=2048, seed=1)
    ij = np.floor(out["image_um"][out["ok"]] / sensor.pitch_um)  # (n, 2) column, row
    if ij.size == 0:
        return False
    lo, hi = ij.min(axis=0) - MARGIN_PX, ij.max(axis=0) + MARGIN_PX
    return bool(lo[0] >= left and hi[0] <= right and lo[1] >= top and hi[1] <= bottom)


def stage_centres_mm(bench: Bench) -> dict[int, float]:
    """{0: mm, 90: mm}: the scan centres (module docstring); StageScanError if none fits."""
    renderer = BenchRenderer(bench, tracer="reference", source="uniform")
    source = int(bench["source_block"]["source_ids"][0])
    n = int(round(REACH_MM / STAGE_STEP_MM))
    grid = np.arange(-n, n + 1) * STAGE_STEP_MM  # (2 n + 1,) mm
    half = (STAGE_STEPS - 1) // 2
    out = {}
    for o in (0, 90):
        ok = np.array([_inside(renderer, o, source, float(x)) for x in grid])
        centres = [grid[k] for k in range(half, len(grid) - half)
                   if ok[k - half:k + half + 1].all()]
        if not centres:
            raise StageScanError(f"orientation {o}: no scan of {STAGE_STEPS} positions "
                                 f"{STAGE_STEP_MM} mm apart within +-{REACH_MM} mm keeps "
                                 f"source {source}'s spot inside the driver's bounds "
                                 f"{renderer.optics.sensor.driver_bounds}")
        out[o] = float(min(centres, key=lambda c: (abs(c), c)))
    return out
