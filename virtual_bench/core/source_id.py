"""Which spot is which source: assign the spots of one image to the block's sources.

Order of calls: `expected_pattern(orientation_deg, apparatus=...)` predicts where the four
sources fall on the CCD (a nominal camera in the apparatus, default the note's bench);
`identify_sources(spots_xy_um, expected_xy_um)` finds the assignment of spots to sources
that best matches that pattern up to a shift and a scale, and raises
`SourceIdentificationError` when it cannot say.
"""
from __future__ import annotations

from itertools import permutations

import numpy as np

from .apparatus import ORIENTATIONS_DEG, Apparatus
from .camera import Camera
from .note_bench import NOTE_PIVOT_MM, note_apparatus


class SourceIdentificationError(ValueError):
    """The spots cannot be assigned to sources unambiguously; the message says why."""


def expected_pattern(orientation_deg: int, *, sensor_code: int = 1, range_index: int = 0,
                     apparatus: Apparatus | None = None) -> np.ndarray:
    """(4, 2) um: images of the block's sources for a nominal camera in apparatus
    (default: the note's, the default bench's)."""
    if orientation_deg not in ORIENTATIONS_DEG:
        raise ValueError(f"orientation {orientation_deg!r}: expected one of {ORIENTATIONS_DEG}")
    cam = Camera(NOTE_PIVOT_MM, [0, 0], 154.0, 0.0, sensor_code=sensor_code)
    k = ORIENTATIONS_DEG.index(orientation_deg)
    app = note_apparatus() if apparatus is None else apparatus
    return cam.image_of(app.sources_mount()[range_index, k])


def identify_sources(spots_xy_um: np.ndarray, expected_xy_um: np.ndarray, *,
                     max_misfit: float = 0.15, min_margin: float = 3.0,
                     min_gap: float = 0.05) -> np.ndarray:
    """Indices (4,) of the spot of each source, in the order of expected_xy_um: (4, 2);
    with three spots (one source not found), -1 for the source that has none.

    Each assignment is scored by the RMS misfit, relative to the pattern's size, after the
    best shift and scale. Raises when there are not three or four spots, when the best
    misfit exceeds max_misfit, or when the second best is not min_margin times worse and
    min_gap (a fraction of the pattern's size) worse. It does not guess which of four is
    missing from fewer than three spots.
    """
    s = np.asarray(spots_xy_um, dtype=float)
    e = np.asarray(expected_xy_um, dtype=float)
    if s.ndim != 2 or s.shape[1] != 2 or len(s) not in (3, 4) or e.shape != (4, 2):
        raise SourceIdentificationError(f"need the spots of three or four sources, got "
                                        f"{len(s)}")
    size = np.sqrt(np.mean(np.sum((e - e.mean(0)) ** 2, 1)))
    scores = []
    for sources in permutations(range(4), len(s)):  # the source of each spot
        ec = e[list(sources)] - e[list(sources)].mean(0)
        sc = s - s.mean(0)
        k = np.sum(sc * ec) / np.sum(ec * ec)
        if k <= 0:  # a turned-over pattern, not a shifted and scaled one
            continue
        scores.append((np.sqrt(np.mean(np.sum((sc - k * ec) ** 2, 1))) / (k * size), sources))
    scores.sort(key=lambda t: t[0])
    (best, sources), second = scores[0], scores[1][0]
    if best > max_misfit:
        raise SourceIdentificationError(
            f"the spots do not match the expected pattern (misfit {best:.2f} of its size)")
    if second < max(min_margin * best, best + min_gap):
        raise SourceIdentificationError(
            f"ambiguous: two assignments fit almost equally ({best:.3f}, {second:.3f})")
    which = np.full(4, -1)
    which[list(sources)] = np.arange(len(s))
    return which
