"""The apparatus as a lab keeps it between calibrations: one apparatus measurement in the
field's database format (SPEC 4), written once by `bcam-lab calibrate-block` and read by
every camera calibration after it (`calibrate --apparatus FILE`).

Order of calls: `block_entry_text(apparatus, calibration_type=..., time_s=...,
operator_name=..., rotation_sigma_mrad=..., provenance=...)` -> the apparatus entry alone,
as the field writes it (its labels and order, `measurement_time`, the 48 numbers: the
CMM's balls, the ranges, the block's calibrated sources and its rotation), with the lab's
stated 1-sigma of the rotation in the comment before it (`rotation_mrad X`; the field's
format has no field for it and its software skips comments);
`read_apparatus_file(path, calibration_type=..., source_ids=...)` -> `ApparatusFile`:
the latest apparatus_measurement (of that type, when given), its 48 numbers checked (the
block's rotation among them), the stated rotation sigma where the comment gives one;
`camera_database_text(app_file, measurements, resolved, time_s=..., provenance=...)` ->
a camera's calibration.txt: that apparatus entry as it is in the file (its type, version,
time, operator and numbers) and the camera's device entry paired with it. Every error is
a ValueError (`core.database.CalibrationFileError` among them) naming the file, the entry
and the field: bad input.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core.apparatus import DEFAULT_SOURCE_IDS, Apparatus, Measurements
from virtual_bench.core.database import (APPARATUS, DEVICE, CalibrationFileError, Entry,
                                         apparatus_from_entry, format_entry, read_database)
from virtual_bench.core.reading import open_regular

#: What the comment of an entry written by calibrate-block says about the rotation.
ROTATION_SIGMA = re.compile(r"\brotation_mrad\s+([-+]?[0-9.]+(?:[eE][-+]?\d+)?)")
APPARATUS_NOTE = ("cone slot flat x y z per mount 0 90 180 270; ranges z; sources x y; axis "
                  "direction; source rotation mrad")


@dataclass(frozen=True)
class ApparatusFile:
    """An apparatus measurement read from a database file: the entry, its Apparatus, the
    rotation's stated 1-sigma (None where the file states none) and the warnings."""

    path: str
    entry: Entry
    apparatus: Apparatus
    rotation_sigma_mrad: float | None
    warnings: list[str] = field(default_factory=list)

    @property
    def calibration_type(self) -> str:
        return self.entry.fields["calibration_type"]


def block_entry_text(apparatus: Apparatus, *, calibration_type: str, time_s: int,
                     operator_name: str, rotation_sigma_mrad: float, provenance: str,
                     apparatus_version: str = "1") -> str:
    """The block's apparatus measurement alone, as the field writes it (module docstring)."""
    comment = (f"{provenance}; stated 1-sigma: rotation_mrad {rotation_sigma_mrad:.6f}; "
               f"{APPARATUS_NOTE}")
    return format_entry(APPARATUS, {"calibration_type": calibration_type,
                                    "apparatus_version": apparatus_version,
                                    "measurement_time": str(int(time_s)),
                                    "operator_name": operator_name},
                        apparatus.to_numbers(), per_line=9, comment=comment)


def _comment_before(text: str, line: int) -> str:
    """The brace comment that ends just before line `line` (1-based) of text, '' if none."""
    head = "\n".join(text.split("\n")[: max(line - 1, 0)]).rstrip()
    if not head.endswith("}"):
        return ""
    depth = 0
    for i in range(len(head) - 1, -1, -1):
        depth += {"}": 1, "{": -1}.get(head[i], 0)
        if depth == 0:
            return head[i + 1:-1]
    return ""


def _latest(entries: list[Entry]) -> Entry:
    """The entry with the latest numeric time (no number, or a tie: the last in the file)."""
    timed = [e for e in entries if e.time_s is not None]
    return max(reversed(timed), key=lambda e: e.time_s) if timed else entries[-1]


def read_apparatus_file(path: str, *, calibration_type: str | None = None,
                        source_ids=DEFAULT_SOURCE_IDS) -> ApparatusFile:
    """The apparatus a camera calibration takes from path (module docstring)."""
    entries = read_database(path)
    apps = [e for e in entries if e.title == APPARATUS]
    if not apps:
        raise CalibrationFileError(
            f"{path}: no apparatus_measurement entry: a camera calibration takes the balls, "
            "ranges, sources and block rotation from one (bcam-lab calibrate-block writes it)")
    if calibration_type is not None:
        of_type = [e for e in apps if e.fields["calibration_type"] == calibration_type]
        if not of_type:
            here = sorted({e.fields["calibration_type"] for e in apps})
            raise CalibrationFileError(
                f"{path}: no apparatus_measurement with calibration_type "
                f"{calibration_type!r} (here: {', '.join(here)}): a camera is calibrated "
                "with the apparatus of its own type")
        apps = of_type
    entry = _latest(apps)
    warnings = list(entry.warnings)
    if len(apps) > 1:
        warnings.append(f"{path}: {len(apps)} apparatus measurements: using the latest, "
                        f"{entry.where()}")
    if entry.data.size in (46, 47):
        raise CalibrationFileError(
            f"{entry.where()}: field 'data' has {entry.data.size} numbers, expected 48: the "
            "block's rotation (the 48th, mrad, after the axis direction) is missing; "
            "bcam-lab calibrate-block measures it")
    app = apparatus_from_entry(entry)
    if not np.isfinite(app.source_rotation_mrad):
        raise CalibrationFileError(f"{entry.where()}: the block's rotation is not a number")
    app = Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                    sources_xy_mm=app.sources_xy_mm, axis_direction=app.axis_direction,
                    source_rotation_mrad=app.source_rotation_mrad,
                    source_ids=tuple(int(i) for i in source_ids))
    with open_regular(path, "r", encoding="utf-8") as f:
        comment = _comment_before(f.read(), entry.line)
    m = ROTATION_SIGMA.search(comment)
    sigma = float(m.group(1)) if m else None
    if sigma is not None and not (np.isfinite(sigma) and 0 <= sigma <= 100):
        raise CalibrationFileError(f"{entry.where()}: its comment states the rotation's "
                                   f"1-sigma as {m.group(1)} mrad: expected 0 to 100")
    if sigma is None:
        warnings.append(f"{entry.where()}: states no 1-sigma of the block's rotation (a "
                        "comment 'rotation_mrad S', as calibrate-block writes): taken as 0, "
                        "so psi's sigma leaves the rotation's own error out")
    return ApparatusFile(os.fspath(path), entry, app, sigma, warnings)


def camera_database_text(app_file: ApparatusFile, measurements: Measurements, *,
                         device_id: str, operator_name: str, time_s: int,
                         provenance: str) -> str:
    """calibration.txt of a camera calibrated with the file's apparatus (module
    docstring): the apparatus entry as the file has it, then the device entry of the same
    calibration_type and apparatus_version (what pairs them)."""
    e = app_file.entry
    fields = {k: e.fields.get(k, "") for k in ("calibration_type", "apparatus_version",
                                                "operator_name")}
    fields["operator_name"] = fields["operator_name"] or "unknown"
    numbers = app_file.apparatus.to_numbers()
    exact = all(float(f"{x:.6f}") == x for x in numbers)  # as the file has them, digit for digit
    app = format_entry(APPARATUS, {**fields, "measurement_time": e.time or str(int(time_s))},
                       numbers, per_line=9, fmt="{:.6f}" if exact else "{:.10f}",
                       comment=f"the apparatus of {e.where()}; {APPARATUS_NOTE}")
    note = "um; near then far; 0 90 180 270; four sources x y"
    dev = format_entry(DEVICE, {"device_id": device_id,
                                "calibration_type": fields["calibration_type"],
                                "apparatus_version": fields["apparatus_version"],
                                "calibration_time": str(int(time_s)),
                                "operator_name": operator_name},
                       measurements.to_numbers(), fmt="{:.4f}", comment=f"{provenance}; {note}")
    return app + "\n" + dev
