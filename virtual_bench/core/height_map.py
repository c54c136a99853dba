"""A measured surface figure: a grid of heights in nm from a file (e.g. an interferometer
export), the format a bench's `height_map_file` field names.

Order of calls: `read_height_map(path, where=...)` -> heights (rows, columns) nm, checked;
`check_covers(heights, spacing_mm, half_size_mm, ...)` checks that the grid covers the
surface it is laid on. It interpolates nothing (see `scenes.figure.HeightMap`).

The format (two encodings of the same grid):
- `.npy`: a 2-D float array (numpy's own file format, `numpy.save`);
- `.csv` / `.txt`: one grid row per line, values separated by commas or whitespace; lines
  that start with `#` are comments (an export's header goes there).
Heights are in nm along the surface's normal, positive towards the light (the sign of the
bench's sag fields). Rows run along the surface's v axis (row 0 at the most negative v),
columns along its u axis (column 0 at the most negative u); the grid is centred on the
surface's centre and its spacing is the bench field `height_map_spacing_mm`, the same
along u and v. Every value must be a finite number: fill an export's dropouts before use.
Piston and tilt in the file are applied as they are (a typical export has them removed).
"""
from __future__ import annotations

import os

import numpy as np

from .reading import open_regular

#: File name endings read as .npy and as text.
NPY_ENDINGS, TEXT_ENDINGS = (".npy",), (".csv", ".txt")
#: The fewest grid points along each axis (a bicubic spline needs 4).
MIN_POINTS = 4


class HeightMapError(ValueError):
    """A height map file that cannot be used; the message names file, field, expectation."""


def read_height_map(path: str, *, where: str) -> np.ndarray:
    """The heights (rows, columns) nm of the file at path. where: the bench field that
    names it, for the messages. Raises HeightMapError naming the file and the field."""
    ending = os.path.splitext(path)[1].lower()
    if ending not in NPY_ENDINGS + TEXT_ENDINGS:
        raise HeightMapError(f"{path}: {where}: expected a .npy, .csv or .txt height map "
                             "(heights in nm, see virtual_bench/core/height_map.py)")
    try:
        if ending in NPY_ENDINGS:
            with open_regular(path, "rb") as f:
                heights = np.load(f, allow_pickle=False)
        else:
            delimiter = _delimiter(path)
            with open_regular(path, "r", encoding="utf-8", errors="replace") as f:
                heights = np.loadtxt(f, delimiter=delimiter, comments="#", ndmin=2)
    except OSError as e:
        raise HeightMapError(f"{path}: {where}: cannot read: {e.strerror or e}") from None
    except ValueError as e:
        raise HeightMapError(f"{path}: {where}: not a grid of numbers ({e})") from None
    heights = np.asarray(heights)
    if heights.ndim != 2 or min(heights.shape) < MIN_POINTS:
        raise HeightMapError(f"{path}: {where}: expected a 2-D grid of at least "
                             f"{MIN_POINTS} x {MIN_POINTS} heights, got shape "
                             f"{list(heights.shape)}")
    if not np.issubdtype(heights.dtype, np.number) or not np.all(np.isfinite(heights)):
        raise HeightMapError(f"{path}: {where}: every height must be a finite number (nm)")
    return heights.astype(float)


def _delimiter(path: str) -> str | None:
    """',' when the file's first data line holds a comma, else None (whitespace)."""
    with open_regular(path, "r", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.strip() and not line.lstrip().startswith("#"):
                return "," if "," in line else None
    return None


def check_covers(heights: np.ndarray, spacing_mm: float, half_u_mm: float, half_v_mm: float,
                 *, path: str, where: str) -> None:
    """HeightMapError unless the grid (centred) reaches +-half_u_mm along u (columns) and
    +-half_v_mm along v (rows)."""
    rows, cols = heights.shape
    span_u, span_v = (cols - 1) * spacing_mm / 2, (rows - 1) * spacing_mm / 2
    if span_u + 1e-9 < half_u_mm or span_v + 1e-9 < half_v_mm:
        raise HeightMapError(
            f"{path}: {where}: the grid ({cols} x {rows} at {spacing_mm} mm) spans "
            f"+-{span_u:.3f} x +-{span_v:.3f} mm: expected at least +-{half_u_mm:.3f} x "
            f"+-{half_v_mm:.3f} mm (the surface it is laid on)")
