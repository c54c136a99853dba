"""The field's calibration database files (SPEC 4): read, select, write.

Order of calls: `read_database(path)` -> list of `Entry`; `select_calibration(entries,
device_id=...)` -> (apparatus entry, device entry); `apparatus_from_entry` and
`measurements_from_entry` turn them into model objects; `load_calibration(path)` does all
of it. `format_entry` and `calibration_text` format entries; `write_atomic` writes them.

An entry: its title (`device_calibration:` or `apparatus_measurement:`), then fields
`name: value` in a fixed order, `data:`, whitespace-separated numbers, `end.` on a line of
its own. Comments in curly brackets anywhere (nested brackets allowed). Every error is a
`CalibrationFileError` naming the file, the entry, and the field or number that is wrong.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from .apparatus import Apparatus, Measurements
from .atomic import write_text_atomic

DEVICE = "device_calibration"
APPARATUS = "apparatus_measurement"
FIELDS = {
    DEVICE: ("device_id", "calibration_type", "apparatus_version", "calibration_time",
             "operator_name"),
    APPARATUS: ("calibration_type", "apparatus_version", "calibration_time", "operator_name"),
}
COUNTS = {DEVICE: 64, APPARATUS: 48}


class CalibrationFileError(ValueError):
    """A database file that does not follow the format; the message says where and why."""


@dataclass
class Entry:
    """One database entry: title, fields in file order, data numbers, where it was."""

    title: str
    fields: dict[str, str]
    data: np.ndarray
    line: int = 0
    index: int = 0
    path: str = "<memory>"

    def where(self) -> str:
        name = self.fields.get("device_id")
        label = f"{self.title} {name!r}" if name else self.title
        return f"{self.path}: entry {self.index + 1} ({label}, line {self.line})"


def _strip_comments(text: str, path: str) -> str:
    """Text with brace comments replaced by spaces (newlines kept for line numbers)."""
    out, depth, start_line, line = [], 0, 0, 1
    for ch in text:
        if ch == "\n":
            line += 1
        if ch == "{":
            if depth == 0:
                start_line = line
            depth += 1
            out.append(" ")
        elif ch == "}":
            if depth == 0:
                raise CalibrationFileError(f"{path}: line {line}: '}}' without an opening '{{'")
            depth -= 1
            out.append(" ")
        else:
            out.append(ch if depth == 0 or ch == "\n" else " ")
    if depth:
        raise CalibrationFileError(f"{path}: line {start_line}: comment '{{' is never closed")
    return "".join(out)


_TITLE = re.compile(r"^(device_calibration|apparatus_measurement):$")


def parse_database(text: str, path: str = "<memory>") -> list[Entry]:
    """Parse the text of a database file into its entries (data counts not checked)."""
    lines = _strip_comments(text, path).split("\n")
    entries: list[Entry] = []
    i, n = 0, len(lines)
    while i < n:
        s = lines[i].strip()
        i += 1
        if not s:
            continue
        m = _TITLE.match(s)
        if not m:
            raise CalibrationFileError(
                f"{path}: line {i}: expected an entry title 'device_calibration:' or "
                f"'apparatus_measurement:', got {s[:40]!r}")
        entry = Entry(m.group(1), {}, np.empty(0), line=i, index=len(entries), path=path)
        i = _parse_body(entry, lines, i)
        entries.append(entry)
    return entries


def _parse_body(entry: Entry, lines: list[str], i: int) -> int:
    """Fill entry's fields and data from lines[i:]; return the index after `end.`."""
    expected = list(FIELDS[entry.title]) + ["data"]
    numbers: list[float] = []
    in_data = False
    while i < len(lines):
        s = lines[i].strip()
        i += 1
        if not s:
            continue
        if s == "end.":
            if not in_data:
                raise CalibrationFileError(
                    f"{entry.where()}: line {i}: 'end.' before field {expected[0]!r}")
            entry.data = np.array(numbers, dtype=float)
            return i
        if not in_data:
            name, sep, value = s.partition(":")
            if not sep or name.strip() != expected[0]:
                raise CalibrationFileError(
                    f"{entry.where()}: line {i}: expected field {expected[0]!r}, got {s[:40]!r}")
            expected.pop(0)
            if name.strip() == "data":
                in_data = True
                s = value
            else:
                entry.fields[name.strip()] = value.strip()
                continue
        for tok in s.split():
            try:
                numbers.append(float(tok))
            except ValueError:
                raise CalibrationFileError(
                    f"{entry.where()}: line {i}: data number {len(numbers) + 1} is {tok!r}, "
                    "expected a number") from None
    raise CalibrationFileError(f"{entry.where()}: no 'end.' before the end of the file")


def read_database(path: str | os.PathLike) -> list[Entry]:
    """Read and parse a database file. Raises CalibrationFileError (also for I/O)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise CalibrationFileError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise CalibrationFileError(f"{path}: not a text file (expected UTF-8 or ASCII)") from None
    return parse_database(text, path)


def _check_count(entry: Entry) -> None:
    want = COUNTS[entry.title]
    if entry.data.size != want:
        raise CalibrationFileError(
            f"{entry.where()}: field 'data' has {entry.data.size} numbers, expected {want}")
    bad = np.flatnonzero(~np.isfinite(entry.data))
    if bad.size:
        raise CalibrationFileError(
            f"{entry.where()}: data number {bad[0] + 1} is {entry.data[bad[0]]}, "
            "expected a finite number")


def apparatus_from_entry(entry: Entry) -> Apparatus:
    """The Apparatus of an apparatus_measurement entry (48 numbers)."""
    _check_count(entry)
    try:
        return Apparatus.from_numbers(entry.data)
    except ValueError as e:  # e.g. collinear balls
        raise CalibrationFileError(f"{entry.where()}: {e}") from None


def measurements_from_entry(entry: Entry) -> Measurements:
    """The Measurements of a device_calibration entry (64 numbers)."""
    _check_count(entry)
    return Measurements.from_numbers(entry.data)


def select_calibration(entries: list[Entry], *, device_id: str | None = None,
                       path: str = "<memory>") -> tuple[Entry, Entry]:
    """The (apparatus, device) entries for device_id.

    Without device_id the file must hold exactly one device calibration. The apparatus
    is the last apparatus_measurement with the device's calibration_type and
    apparatus_version. It does not compare calibration times.
    """
    devices = [e for e in entries if e.title == DEVICE]
    if device_id is not None:
        devices = [e for e in devices if e.fields.get("device_id") == device_id]
    if not devices:
        ids = sorted({e.fields.get("device_id", "") for e in entries if e.title == DEVICE})
        what = f"device_id {device_id!r}" if device_id else "any device_calibration"
        raise CalibrationFileError(f"{path}: no entry for {what}; device ids here: "
                                   + (", ".join(ids) or "none"))
    if len(devices) > 1 and device_id is None:
        ids = ", ".join(e.fields["device_id"] for e in devices)
        raise CalibrationFileError(f"{path}: several device calibrations ({ids}): "
                                   "choose one with --device-id")
    dev = devices[-1]
    key = (dev.fields["calibration_type"], dev.fields["apparatus_version"])
    apps = [e for e in entries if e.title == APPARATUS
            and (e.fields["calibration_type"], e.fields["apparatus_version"]) == key]
    if not apps:
        raise CalibrationFileError(
            f"{dev.where()}: no apparatus_measurement with calibration_type {key[0]!r} "
            f"and apparatus_version {key[1]!r}")
    return apps[-1], dev


def load_calibration(path: str | os.PathLike, *, device_id: str | None = None
                     ) -> tuple[Apparatus, Measurements, Entry, Entry]:
    """Read a file and return (apparatus, measurements, apparatus entry, device entry)."""
    entries = read_database(path)
    app_e, dev_e = select_calibration(entries, device_id=device_id, path=os.fspath(path))
    return apparatus_from_entry(app_e), measurements_from_entry(dev_e), app_e, dev_e


def format_entry(title: str, fields: dict[str, str], data, *, per_line: int = 8,
                 fmt: str = "{:.6f}", comment: str | None = None) -> str:
    """One entry as text; fields must hold the title's fields (extra ones are refused)."""
    if title not in FIELDS:
        raise ValueError(f"unknown entry title {title!r}: expected one of {', '.join(FIELDS)}")
    missing = [f for f in FIELDS[title] if f not in fields]
    extra = [f for f in fields if f not in FIELDS[title]]
    if missing or extra:
        raise ValueError(f"{title}: missing fields {missing}, unknown fields {extra}")
    for k, v in fields.items():
        if "\n" in str(v) or "{" in str(v) or "}" in str(v):
            raise ValueError(f"{title}: field {k} must be one line without braces: {v!r}")
    out = [f"{title}:"]
    if comment:
        out[0] += " {" + comment.replace("{", "(").replace("}", ")") + "}"
    out += [f"{k}: {fields[k]}" for k in FIELDS[title]]
    out.append("data:")
    vals = [fmt.format(float(x)) for x in np.asarray(data, dtype=float).reshape(-1)]
    out += [" ".join(vals[j:j + per_line]) for j in range(0, len(vals), per_line)]
    out.append("end.")
    return "\n".join(out) + "\n"


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Write text to path atomically (see virtual_bench.core.atomic)."""
    write_text_atomic(path, text)


def calibration_text(apparatus: Apparatus, measurements: Measurements, *, device_id: str,
                     calibration_type: str = "bcam_camera", apparatus_version: str = "1",
                     calibration_time: str = "0", operator_name: str = "bcam-lab") -> str:
    """An apparatus_measurement and a device_calibration entry for one camera, as text."""
    common = {"calibration_type": calibration_type, "apparatus_version": apparatus_version,
              "calibration_time": calibration_time, "operator_name": operator_name}
    app = format_entry(APPARATUS, common, apparatus.to_numbers(), per_line=9,
                       comment="cone slot flat x y z per mount; ranges z; sources x y; "
                               "axis direction; source rotation mrad")
    dev = format_entry(DEVICE, {"device_id": device_id, **common},
                       measurements.to_numbers(), fmt="{:.4f}",
                       comment="um; near then far; 0 90 180 270; four sources x y")
    return app + "\n" + dev
