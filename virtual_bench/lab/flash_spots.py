"""The spots of one camera-data image, each assigned to its source: one lit source, or the
block's sources flashed together and identified.

Order of calls: `expected_xy_um(apparatus, shot, sensor_code)` -> where a nominal camera
sees the shot's sources (`core.source_id.expected_pattern`, in the apparatus the lab was
given); `image_spots(image, shot, threshold=..., expected_xy_um=...)` -> `ImageSpots`: the
field's analysis of the image (`core.spots`, as many spots as sources lit), the spots
assigned to the sources (`core.source_id.identify_sources`: the assignment that best
matches the expected pattern up to a shift and a scale, refused when ambiguous), and the
warnings an operator must see: a missing spot, a saturated one, one touching the analysis
bounds, spots that cannot be told apart (three of four found are identified, the fourth
named missing). `ImageSpots.feedback(k, n)` is the text of those
for the operator; `to_json()` what the image's sidecar records. It fits nothing.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core.apparatus import RANGE_NAMES, Apparatus
from virtual_bench.core.source_id import (SourceIdentificationError, expected_pattern,
                                          identify_sources)
from virtual_bench.core.spots import Spot, find_spots

from .plan import Shot


@dataclass
class ImageSpots:
    """One image's spots by source: spots {source id: Spot or None (not found or not
    identified)}; warnings: what the operator must see (missing, saturated, bounds,
    identification, the camera's own); notes: the analysis's other remarks, recorded."""

    shot: Shot
    spots: dict[int, Spot | None]
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def position(self, source_id: int) -> tuple[float, float]:
        """(x_um, y_um) of a source's spot, NaN when it has none."""
        s = self.spots.get(source_id)
        return (np.nan, np.nan) if s is None else (s.x_um, s.y_um)

    def touching(self) -> list[int]:
        """The sources whose spot touches the analysis bounds (left out of the fits)."""
        return [i for i, s in self.spots.items() if s is not None and s.touches_bounds]

    def lines(self) -> list[str]:
        """One line per source: its spot's position, peak and pixel count."""
        out = []
        for sid, s in self.spots.items():
            if s is None:
                out.append(f"  source {sid}: no spot")
            else:
                out.append(f"  source {sid}: x {s.x_um:9.2f} um  y {s.y_um:9.2f} um  peak "
                           f"{s.peak:4d}  {s.num_pixels:5d} pixels")
        return out

    def feedback(self, k: int, n: int) -> list[str]:
        """The operator's lines for image k of n: what was taken, its spots, its warnings."""
        sh = self.shot
        head = (f"image {k} of {n}: {sh.name} ({sh.range_name} range, {sh.orientation_deg} "
                f"deg, source{'s' if len(sh.lit) > 1 else ''} "
                f"{' '.join(map(str, sh.lit))})")
        return [head] + self.lines() + [f"  warning: {w}" for w in self.warnings]

    def to_json(self) -> dict:
        """What the sidecar records: each source's spot (the field's six numbers and the
        lab's flags), the warnings and the notes."""
        out = []
        for sid, s in self.spots.items():
            if s is None:
                out.append({"source_id": sid, "x_um": None, "y_um": None})
            else:
                out.append({"source_id": sid, "x_um": s.x_um, "y_um": s.y_um,
                            "num_pixels": s.num_pixels, "peak": s.peak,
                            "accuracy_um": s.accuracy_um, "threshold": s.threshold,
                            "sigma_um": s.sigma_um, "saturated_pixels": s.saturated_pixels,
                            "touches_bounds": s.touches_bounds})
        return {"spots": out, "warnings": self.warnings + self.notes}


def expected_xy_um(apparatus: Apparatus, shot: Shot, sensor_code: int) -> np.ndarray:
    """(4, 2) um: where a nominal camera sees the apparatus's sources in shot's pose."""
    return expected_pattern(shot.orientation_deg, sensor_code=sensor_code,
                            range_index=RANGE_NAMES.index(shot.range_name),
                            apparatus=apparatus)


def _flags(sid: int, s: Spot) -> list[str]:
    out = []
    if s.saturated_pixels:
        out.append(f"source {sid}: {s.saturated_pixels} saturated pixels (peak {s.peak}): "
                   "shorten the flash")
    if s.touches_bounds:
        out.append(f"source {sid}: its spot touches the analysis bounds: it is left out of "
                   "the fits")
    return out


def image_spots(image, shot: Shot, *, threshold: str, expected: np.ndarray | None = None,
                source_ids=None) -> ImageSpots:
    """The spots of image by source (module docstring). expected: (len(source_ids), 2) um,
    the nominal pattern of the apparatus's sources (needed when several are lit);
    source_ids: the apparatus's order of the sources (default shot.lit)."""
    lit = tuple(shot.lit)
    a = find_spots(image, threshold, num_spots=len(lit))
    camera = [str(w) for w in image.metadata.get("warnings", [])]
    missing = [w for w in a.warnings if w.startswith(("no spot", "found ", "noise-only"))]
    notes = [w for w in a.warnings if w not in missing]
    out = ImageSpots(shot, {sid: None for sid in lit}, missing + camera, notes)
    if len(lit) == 1:
        if a.spots:
            out.spots[lit[0]] = a.spots[0]
    elif len(a.spots) == len(lit) or (len(lit) == 4 and len(a.spots) == 3):
        ids = list(source_ids if source_ids is not None else lit)
        try:
            if len(lit) != 4 or sorted(ids) != sorted(lit) or expected is None:
                raise SourceIdentificationError(f"identification needs the block's four "
                                                f"sources lit, not {len(lit)}")
            which = identify_sources(np.array([[s.x_um, s.y_um] for s in a.spots]),
                                     np.asarray(expected, float))
            out.spots = {sid: None if which[ids.index(sid)] < 0
                         else a.spots[which[ids.index(sid)]] for sid in lit}
            out.warnings += [f"missing spot: source {sid} not found (the other three "
                             "identified and used)" for sid in lit if out.spots[sid] is None]
        except SourceIdentificationError as e:
            out.warnings.append(f"the spots cannot be told apart: {e}: none is used; "
                                "retake it, or take one source at a time")
    else:
        out.warnings.append(f"missing spot: {len(a.spots)} of {len(lit)} found, too few to "
                            "tell which is which: none is used; retake it, or take one source "
                            "at a time")
    for sid, s in out.spots.items():
        if s is not None:
            out.warnings += _flags(sid, s)
    return out

