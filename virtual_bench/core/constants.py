"""The nine calibration constants (SPEC 2.3): the one definition of their order, names,
units, JSON keys and printed scale.

Order of calls: a camera or a solver holds the constants as a vector `v` (9,) in `NAMES`
order and in the lab's units (pivot mm, axis mrad, F mm, psi mrad, D dimensionless);
`to_json(v)` gives the dict every JSON file of the lab uses (`pivot_mm`, `axis_mrad`,
`ccd_to_pivot_mm`, `ccd_rotation_mrad`, `distortion`) and `from_json(d)` reads it back,
checked; `difference(v, truth)` is v - truth with D's sign ambiguity resolved;
`printed(v)` scales a vector as the note prints it (D x 10^3) and
`table_header()` / `table_row(label, v)` lay it out as the note's tables do.

This module holds no camera model (see `core.camera`) and fits nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Constant:
    """One of the nine: its short name, unit, JSON key (with the index inside a JSON list,
    or None for a scalar), the factor it is printed with and the printed column label."""

    name: str
    unit: str
    json_key: str
    json_index: int | None
    print_scale: float
    label: str


CONSTANTS: tuple[Constant, ...] = (
    Constant("Px", "mm", "pivot_mm", 0, 1.0, "Px mm"),
    Constant("Py", "mm", "pivot_mm", 1, 1.0, "Py mm"),
    Constant("Pz", "mm", "pivot_mm", 2, 1.0, "Pz mm"),
    Constant("tx", "mrad", "axis_mrad", 0, 1.0, "tx mrad"),
    Constant("ty", "mrad", "axis_mrad", 1, 1.0, "ty mrad"),
    Constant("F", "mm", "ccd_to_pivot_mm", None, 1.0, "F mm"),
    Constant("psi", "mrad", "ccd_rotation_mrad", None, 1.0, "psi mrad"),
    Constant("Dx", "", "distortion", 0, 1e3, "Dx e-3"),
    Constant("Dy", "", "distortion", 1, 1e3, "Dy e-3"),
)
#: Short names in vector order.
NAMES: tuple[str, ...] = tuple(c.name for c in CONSTANTS)
#: Printed column labels ("Px mm", ..., "Dx e-3").
LABELS: tuple[str, ...] = tuple(c.label for c in CONSTANTS)
#: (9,) factors of `printed`: 1 for all but D, printed x 10^3 as the note does.
PRINT_SCALE = np.array([c.print_scale for c in CONSTANTS])
#: The JSON keys in the order they are written, with the length of each (1: a scalar).
JSON_KEYS: dict[str, int] = {"pivot_mm": 3, "axis_mrad": 2, "ccd_to_pivot_mm": 1,
                             "ccd_rotation_mrad": 1, "distortion": 2}


def as_vector(v) -> np.ndarray:
    """v as a float (9,) array; ValueError for any other shape."""
    a = np.asarray(v, dtype=float)
    if a.shape != (9,):
        raise ValueError(f"the nine constants: got shape {a.shape}, expected (9,)")
    return a


def to_json(v) -> dict:
    """The JSON dict of a constants vector (or of its sigmas: same units, same keys)."""
    a = as_vector(v)
    out, i = {}, 0
    for key, n in JSON_KEYS.items():
        out[key] = [float(x) for x in a[i:i + n]] if n > 1 else float(a[i])
        i += n
    return out


def from_json(d, *, where: str = "constants") -> np.ndarray:
    """The (9,) vector of a JSON dict written by `to_json`. A missing key, a wrong length
    or a value that is not a finite number raises ValueError naming `where` and the key.
    Keys other than the five are ignored (a result dict holds more)."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object with {', '.join(JSON_KEYS)}, got "
                         f"{type(d).__name__}")
    out = []
    for key, n in JSON_KEYS.items():
        if key not in d:
            raise ValueError(f"{where}: field {key!r} is missing")
        val = d[key]
        vals = val if n > 1 else [val]
        if not isinstance(vals, (list, tuple)) or len(vals) != n or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
            want = f"a list of {n} numbers" if n > 1 else "a number"
            raise ValueError(f"{where}: field {key!r} is {val!r}, expected {want}")
        out += [float(x) for x in vals]
    a = np.array(out)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: the constants must be finite numbers, got {a.tolist()}")
    return a


def difference(v, truth) -> np.ndarray:
    """(9,) v - truth, with truth's D turned to the sign nearer v's: D and -D are the same
    distortion (SPEC 2.3: V = T + (T . D) D_hat), and the convention Dx >= 0 picks
    either sign when Dx is near 0."""
    a, t = as_vector(v), as_vector(truth).copy()
    if a[7:9] @ t[7:9] < 0:
        t[7:9] = -t[7:9]
    return a - t


def printed(v) -> np.ndarray:
    """(..., 9) scaled as the note prints the constants (D x 10^3)."""
    return np.asarray(v, dtype=float) * PRINT_SCALE


def table_header(*, label_width: int = 12, width: int = 10) -> str:
    """The header line of a note-style table of constants."""
    return f"{'':<{label_width}}" + "".join(f"{n:>{width}}" for n in LABELS)


def table_row(label: str, v, *, label_width: int = 12, width: int = 10,
              decimals: int = 4) -> str:
    """One row of a note-style table: the nine constants printed (D x 10^3)."""
    return f"{label:<{label_width}}" + "".join(f"{x:{width}.{decimals}f}"
                                               for x in printed(as_vector(v)))
