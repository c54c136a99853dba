"""Image sensors of BCAM cameras (SPEC 2.2 and 4) and the pixel-centre convention.

Order of calls: `sensor_for_code(code)`, `sensor_by_name(name)` or `sensor_for_size(columns,
rows)` -> a `Sensor`; `sensor.driver_bounds` are the analysis bounds of a real acquisition.

Image positions are in um from the top-left corner of the top-left pixel, x along a row,
y down the columns; the centre of pixel (column i, row j) is ((i + 0.5) p, (j + 0.5) p).

The driver's analysis bounds (top, left, bottom, right, inclusive pixel indices) of the
TC255P are SPEC 4's: left 20, top 1, right 343, bottom 243 (columns 0-19 are never
analysed, row 0 holds the .daq header). SPEC does not give the ICX424's; this lab applies
the same rule to it (top 1, left 20, the last row and column: 1, 20, 519, 699) and says so
wherever it is used. This module knows nothing of files or spots.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sensor:
    """One CCD type. Sizes in pixels, pitch in um, centre in um (image coordinates);
    driver_bounds: (top, left, bottom, right) inclusive, the driver's analysis bounds."""

    name: str
    code: int
    columns: int
    rows: int
    pitch_um: float
    centre_um: tuple[float, float]
    driver_bounds: tuple[int, int, int, int]

    @property
    def size_um(self) -> tuple[float, float]:
        """Width and height of the active area, um."""
        return (self.columns * self.pitch_um, self.rows * self.pitch_um)

    def pixel_centre_um(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image coordinates (um) of the centres of pixels (column i, row j), any shape."""
        return ((np.asarray(i) + 0.5) * self.pitch_um, (np.asarray(j) + 0.5) * self.pitch_um)

    def contains_um(self, p_image_um: np.ndarray) -> np.ndarray:
        """True where p_image_um: (..., 2) lies on the active area. Returns (...)."""
        p = np.asarray(p_image_um, dtype=float)
        w, h = self.size_um
        return (p[..., 0] >= 0) & (p[..., 0] <= w) & (p[..., 1] >= 0) & (p[..., 1] <= h)


TC255P = Sensor("TC255P", 1, 344, 244, 10.0, (1720.0, 1220.0), (1, 20, 243, 343))
ICX424 = Sensor("ICX424", 2, 700, 520, 7.4, (2590.0, 1924.0), (1, 20, 519, 699))

SENSORS: dict[int, Sensor] = {s.code: s for s in (TC255P, ICX424)}


def _listing() -> str:
    return ", ".join(f"{s.name} ({s.columns} x {s.rows})" for s in SENSORS.values())


def sensor_for_code(code: int) -> Sensor:
    """The sensor of a signed sensor code (the sign says front or rear facing)."""
    try:
        return SENSORS[abs(int(code))]
    except (KeyError, ValueError, TypeError, OverflowError):
        valid = ", ".join(f"{c} ({s.name})" for c, s in SENSORS.items())
        raise ValueError(f"unknown sensor code {code!r}: expected +-{valid}") from None


def sensor_by_name(name: str) -> Sensor:
    """The sensor called `name` (case-insensitive)."""
    for s in SENSORS.values():
        if s.name.lower() == str(name).lower():
            return s
    raise ValueError(f"unknown sensor {name!r}: expected one of "
                     + ", ".join(s.name for s in SENSORS.values()))


def sensor_for_size(columns: int, rows: int) -> Sensor | None:
    """The sensor whose images are columns x rows pixels (SPEC 4), or None: it does not
    guess a sensor for any other size."""
    for s in SENSORS.values():
        if (s.columns, s.rows) == (int(columns), int(rows)):
            return s
    return None


def unknown_size_message(columns: int, rows: int) -> str:
    """The reason an image of this size has no sensor, listing the known ones."""
    return (f"{columns} x {rows} pixels is not the image of a sensor this lab knows "
            f"({_listing()}): say which sensor took it (--sensor)")
