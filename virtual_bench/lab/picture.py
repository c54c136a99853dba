"""A small picture of an image for a terminal: the analysis area in characters, each
the brightest pixel of its block above the background, so the operator sees at once
where the spots are (and a stray light or a saturated blob) without opening a file.

Order of calls: `picture_lines(image)` -> lines of text (no colour, no escape codes).
It analyses nothing; the spots' numbers are `lab.flash_spots`'.
"""
from __future__ import annotations

import numpy as np

RAMP = " .:-=+*#%@"  # dark to bright
WIDTH, HEIGHT = 64, 16  # characters; a TC255P's area is ~5 pixels a character


def picture_lines(image, *, width: int = WIDTH, height: int = HEIGHT) -> list[str]:
    """The image's analysis area (image.roi: (rows, columns)) as height lines of width
    characters framed by '|'; each character the brightest pixel of its block, scaled
    from the area's median (the background) to its maximum."""
    roi = np.asarray(image.roi, float)
    rows, cols = roi.shape
    r_edges = np.linspace(0, rows, min(height, rows) + 1).astype(int)
    c_edges = np.linspace(0, cols, min(width, cols) + 1).astype(int)
    block = np.array([[roi[r0:r1, c0:c1].max() for c0, c1 in zip(c_edges, c_edges[1:])]
                      for r0, r1 in zip(r_edges, r_edges[1:])])  # (h, w)
    low, high = float(np.median(roi)), float(roi.max())
    level = np.zeros(block.shape) if high <= low else (block - low) / (high - low)
    idx = np.clip(np.rint(level * (len(RAMP) - 1)), 0, len(RAMP) - 1).astype(int)
    edge = "+" + "-" * idx.shape[1] + "+"
    return [edge, *("|" + "".join(RAMP[k] for k in row) + "|" for row in idx), edge]
