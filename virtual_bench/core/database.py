"""The field's calibration database files (SPEC 4): read, select, write, append.

Order of calls: `read_database(path)` -> list of `Entry`; `select_calibration(entries,
device_id=..., calibration_type=..., time=...)` -> (apparatus entry, device entry);
`apparatus_from_entry` and `measurements_from_entry` turn them into model objects;
`load_calibration(path, ...)` does all of it. `calibration_text(...)` formats the two
entries of one calibration as the field writes them; `append_entries(path, text)` adds them
to a database file (created if absent) without touching its other entries, atomically.

Reading, as the field's Tcl tools do: an entry is its title (`device_calibration:` or
`apparatus_measurement:`), then fields `label: value` found by label in any order, `data:`,
whitespace-separated numbers, `end.` on a line of its own; comments in curly brackets
anywhere (nested allowed). An apparatus entry's time is `measurement_time` (what the field
writes) or `calibration_time` (an older form). A field this lab does not know, a value of
more than one word and a missing time or operator are warnings (`entry.warnings`); a
missing device_id, calibration_type or apparatus_version is an error.

Writing, as the field's writer does: exactly its labels in its order (device calibration
`device_id calibration_type apparatus_version calibration_time operator_name`; apparatus
measurement `calibration_type apparatus_version measurement_time operator_name`), every
value one word (the field's compiled reader takes word pairs in that order and ignores the
labels). Times are UNIX seconds, an integer (one word, what Tcl's `clock seconds` gives,
and ordered as numbers); provenance goes in a `{comment}` line before the entry. Every error
is a `CalibrationFileError` naming the file, the entry, and the field or number that is
wrong. It fits nothing.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from .apparatus import Apparatus, Measurements
from .atomic import write_text_atomic
from .reading import open_regular

DEVICE = "device_calibration"
APPARATUS = "apparatus_measurement"
#: The field's labels, in the order its writer writes them.
FIELDS = {
    DEVICE: ("device_id", "calibration_type", "apparatus_version", "calibration_time",
             "operator_name"),
    APPARATUS: ("calibration_type", "apparatus_version", "measurement_time", "operator_name"),
}
REQUIRED = {DEVICE: ("device_id", "calibration_type", "apparatus_version"),
            APPARATUS: ("calibration_type", "apparatus_version")}
TIME_LABELS = {DEVICE: ("calibration_time",), APPARATUS: ("measurement_time", "calibration_time")}
COUNTS = {DEVICE: 64, APPARATUS: 48}
#: The largest database file read (the field's files hold thousands of entries of ~1 kB).
MAX_FILE_BYTES = 64 << 20


class CalibrationFileError(ValueError):
    """A database file that does not follow the format; the message says where and why."""


@dataclass
class Entry:
    """One database entry: title, fields in file order, data numbers, where it was, and
    the warnings its reading raised."""

    title: str
    fields: dict[str, str]
    data: np.ndarray
    line: int = 0
    index: int = 0
    path: str = "<memory>"
    warnings: list[str] = field(default_factory=list)

    def where(self) -> str:
        name = self.fields.get("device_id")
        label = f"{self.title} {name!r}" if name else self.title
        return f"{self.path}: entry {self.index + 1} ({label}, line {self.line})"

    @property
    def time(self) -> str | None:
        """The entry's time word (either label of an apparatus entry), or None."""
        for label in TIME_LABELS[self.title]:
            if label in self.fields:
                return self.fields[label]
        return None

    @property
    def time_s(self) -> float | None:
        """The time as UNIX seconds where it is a finite number, else None."""
        try:
            t = float(self.time)
        except (TypeError, ValueError):
            return None
        return t if np.isfinite(t) else None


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
_FIELD = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*):(.*)$")


#: A number as the field's software writes one (ASCII digits; nan and inf are words too,
#: refused later by name as not finite)
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|[-+]?(nan|inf|infinity)",
                     re.IGNORECASE | re.ASCII)


_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")  # but tab, LF, CR


def parse_database(text: str, path: str = "<memory>") -> list[Entry]:
    """Parse the text of a database file into its entries (data counts not checked)."""
    bad = _CONTROL.search(text)
    if bad is not None:
        line = text.count("\n", 0, bad.start()) + 1
        raise CalibrationFileError(f"{path}: line {line}: a control character "
                                   f"({bad.group()!r}): expected text, as the field's "
                                   "software writes it")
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
        _check_fields(entry)
        entries.append(entry)
    return entries


def _parse_field(entry: Entry, s: str, i: int) -> bool:
    """Record one `label: value` line; True when it was `data:` (the rest is numbers)."""
    m = _FIELD.match(s)
    if not m:
        raise CalibrationFileError(f"{entry.where()}: line {i}: expected a field 'label: "
                                   f"value' or 'data:', got {s[:40]!r}")
    label, value = m.group(1), m.group(2).strip()
    if label == "data":
        return True
    if label in entry.fields:
        raise CalibrationFileError(f"{entry.where()}: line {i}: field {label!r} appears twice")
    known = FIELDS[entry.title] + TIME_LABELS[entry.title]
    if label not in known:
        entry.warnings.append(f"{entry.where()}: line {i}: unknown field {label!r} ignored "
                              f"(the field's are {', '.join(FIELDS[entry.title])})")
    elif len(value.split()) != 1:
        entry.warnings.append(f"{entry.where()}: line {i}: field {label!r} is {value!r}: the "
                              "field's software reads one word per value")
    entry.fields[label] = value
    return False


def _parse_body(entry: Entry, lines: list[str], i: int) -> int:
    """Fill entry's fields and data from lines[i:]; return the index after `end.`."""
    numbers: list[float] = []
    in_data = False
    while i < len(lines):
        s = lines[i].strip()
        i += 1
        if not s:
            continue
        if s == "end.":
            if not in_data:
                raise CalibrationFileError(f"{entry.where()}: line {i}: 'end.' before 'data:'")
            entry.data = np.array(numbers, dtype=float)
            return i
        if not in_data:
            if not _parse_field(entry, s, i):
                continue
            in_data, s = True, s.partition(":")[2]
        for tok in s.split():
            try:
                if not _NUMBER.fullmatch(tok):  # float() takes '٨٥٠', '８５０', '8_50'
                    raise ValueError(tok)
                numbers.append(float(tok))
            except ValueError:
                raise CalibrationFileError(
                    f"{entry.where()}: line {i}: data number {len(numbers) + 1} is {tok!r}, "
                    "expected a number") from None
    raise CalibrationFileError(f"{entry.where()}: no 'end.' before the end of the file")


def _check_fields(entry: Entry) -> None:
    """The fields an entry cannot do without are errors; a missing time or operator is a
    warning."""
    for label in REQUIRED[entry.title]:
        if not entry.fields.get(label):
            raise CalibrationFileError(f"{entry.where()}: field {label!r} is missing")
    if entry.time is None:
        entry.warnings.append(f"{entry.where()}: no {' or '.join(TIME_LABELS[entry.title])}")
    if "operator_name" not in entry.fields:
        entry.warnings.append(f"{entry.where()}: no operator_name")


def read_database(path: str | os.PathLike) -> list[Entry]:
    """Read and parse a database file. Raises CalibrationFileError (also for I/O)."""
    path = os.fspath(path)
    try:
        with open_regular(path, "r", encoding="utf-8") as f:
            if os.fstat(f.fileno()).st_size > MAX_FILE_BYTES:
                raise CalibrationFileError(f"{path}: larger than {MAX_FILE_BYTES} bytes: not a "
                                           "calibration database file")
            text = f.read()
    except OSError as e:
        raise CalibrationFileError(f"{path}: cannot read: {e.strerror or e}") from None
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


def _latest(entries: list[Entry]) -> Entry:
    """The entry with the latest numeric time (ties and times that are not numbers: the
    last in the file)."""
    timed = [e for e in entries if e.time_s is not None]
    if not timed:
        return entries[-1]
    return max(reversed(timed), key=lambda e: e.time_s)


def _devices(entries, device_id, calibration_type, time, path) -> list[Entry]:
    devices = [e for e in entries if e.title == DEVICE]
    chosen = [e for e in devices
              if (device_id is None or e.fields["device_id"] == device_id)
              and (calibration_type is None or e.fields["calibration_type"] == calibration_type)
              and (time is None or e.time == str(time))]
    if not chosen:
        what = ", ".join(f"{k} {v!r}" for k, v in (("device_id", device_id), ("calibration_type",
                         calibration_type), ("time", time)) if v is not None)
        here = sorted({f"{e.fields['device_id']} ({e.fields['calibration_type']}, "
                       f"{e.time})" for e in devices})
        raise CalibrationFileError(f"{path}: no device_calibration with "
                                   f"{what or 'any fields'}; here: {', '.join(here) or 'none'}")
    return chosen


def select_calibration(entries: list[Entry], *, device_id: str | None = None,
                       calibration_type: str | None = None, time: str | None = None,
                       path: str = "<memory>") -> tuple[Entry, Entry]:
    """The (apparatus, device) entries of one calibration.

    The device entry: those matching device_id, calibration_type and time (the time word
    as written), each when given; of several for one device, the latest (with a warning
    on it); several devices need a device_id. The apparatus: the apparatus_measurements
    of the device's calibration_type and apparatus_version; of several, the latest at or
    before the device's time (else the latest, with a warning).
    """
    chosen = _devices(entries, device_id, calibration_type, time, path)
    ids = sorted({e.fields["device_id"] for e in chosen})
    if len(ids) > 1:
        raise CalibrationFileError(f"{path}: several device calibrations ({', '.join(ids)}): "
                                   "choose one with --device-id")
    dev = _latest(chosen)
    if len(chosen) > 1:
        dev.warnings.append(f"{path}: {len(chosen)} calibrations of {ids[0]}: using the "
                            f"latest ({dev.time}); choose another with --time")
    key = (dev.fields["calibration_type"], dev.fields["apparatus_version"])
    apps = [e for e in entries if e.title == APPARATUS
            and (e.fields["calibration_type"], e.fields["apparatus_version"]) == key]
    if not apps:
        raise CalibrationFileError(
            f"{dev.where()}: no apparatus_measurement with calibration_type {key[0]!r} "
            f"and apparatus_version {key[1]!r}")
    before = [e for e in apps if dev.time_s is None or e.time_s is None or e.time_s <= dev.time_s]
    if not before:
        dev.warnings.append(f"{dev.where()}: every apparatus_measurement of its type is "
                            "later than the calibration; using the latest")
    return _latest(before or apps), dev


def device_ids(path: str | os.PathLike, *, calibration_type: str | None = None,
               time: str | None = None) -> list[str]:
    """The device ids (sorted) of the file's device calibrations matching calibration_type
    and time, each when given (CalibrationFileError when there is none)."""
    p = os.fspath(path)
    return sorted({e.fields["device_id"]
                   for e in _devices(read_database(p), None, calibration_type, time, p)})


def load_calibration(path: str | os.PathLike, *, device_id: str | None = None,
                     calibration_type: str | None = None, time: str | None = None
                     ) -> tuple[Apparatus, Measurements, Entry, Entry]:
    """Read a file and return (apparatus, measurements, apparatus entry, device entry)."""
    entries = read_database(path)
    app_e, dev_e = select_calibration(entries, device_id=device_id,
                                      calibration_type=calibration_type, time=time,
                                      path=os.fspath(path))
    return apparatus_from_entry(app_e), measurements_from_entry(dev_e), app_e, dev_e


def check_word(value, label: str) -> str:
    """value as one word of a database field: non-empty, no white space, no braces, no
    control character (ValueError naming label otherwise). It limits no length."""
    text = str(value)
    if not re.fullmatch(r"[^\s{}]+", text) or not text.isprintable():
        raise ValueError(f"{label} {text[:80]!r}{'...' if len(text) > 80 else ''}: expected "
                         "one word (no spaces, braces or control characters): the field's "
                         "software reads one word per value")
    return text


def format_entry(title: str, fields: dict[str, str], data, *, per_line: int = 8,
                 fmt: str = "{:.6f}", comment: str | None = None) -> str:
    """One entry as the field writes it: its labels in its order, one-word values, and a
    `{comment}` line before the title. fields must hold exactly the title's labels."""
    if title not in FIELDS:
        raise ValueError(f"unknown entry title {title!r}: expected one of {', '.join(FIELDS)}")
    missing = [f for f in FIELDS[title] if f not in fields]
    extra = [f for f in fields if f not in FIELDS[title]]
    if missing or extra:
        raise ValueError(f"{title}: missing fields {missing}, unknown fields {extra}")
    out = []
    if comment:
        out.append("{" + " ".join(comment.replace("{", "(").replace("}", ")").split()) + "}")
    out.append(f"{title}:")
    out += [f"{k}: {check_word(fields[k], k)}" for k in FIELDS[title]]
    out.append("data:")
    vals = [fmt.format(float(x)) for x in np.asarray(data, dtype=float).reshape(-1)]
    out += [" ".join(vals[j:j + per_line]) for j in range(0, len(vals), per_line)]
    out.append("end.")
    return "\n".join(out) + "\n"


def calibration_text(apparatus: Apparatus, measurements: Measurements, *, device_id: str,
                     calibration_type: str, time_s: int, operator_name: str,
                     apparatus_version: str = "1", provenance: str | None = None) -> str:
    """An apparatus_measurement and a device_calibration entry for one camera, as the
    field writes them; provenance (seed, software, ...) goes in the device's comment."""
    common = {"calibration_type": calibration_type, "apparatus_version": apparatus_version,
              "operator_name": operator_name}
    stamp = str(int(time_s))
    app = format_entry(APPARATUS, {**common, "measurement_time": stamp},
                       apparatus.to_numbers(), per_line=9,
                       comment="cone slot flat x y z per mount 0 90 180 270; ranges z; "
                               "sources x y; axis direction; source rotation mrad")
    note = "um; near then far; 0 90 180 270; four sources x y"
    dev = format_entry(DEVICE, {"device_id": device_id, **common, "calibration_time": stamp},
                       measurements.to_numbers(), fmt="{:.4f}",
                       comment=f"{provenance}; {note}" if provenance else note)
    return app + "\n" + dev


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Write text to path atomically (see virtual_bench.core.atomic)."""
    write_text_atomic(path, text)


def append_entries(path: str | os.PathLike, text: str) -> list[Entry]:
    """Append the entries of text to the database file path (created if absent), keeping
    every byte already there, atomically. An entry identical to one the file holds (an
    apparatus_measurement's type, version and numbers; a device_calibration's fields and
    numbers) is not added twice, so that appending the same calibration again (a resumed
    session) changes nothing. The file must parse first: nothing is written to a file this
    lab cannot read. Returns the entries appended."""
    path = os.fspath(path)
    old = ""
    if os.path.exists(path):
        read_database(path)  # refuse to append to a file that does not parse
        with open_regular(path, "r", encoding="utf-8") as f:
            old = f.read()
    have = {_entry_key(e) for e in parse_database(old, path)}
    blocks = _entry_blocks(text)
    kept = [(b, e) for b, e in blocks if _entry_key(e) not in have]
    if not kept:
        return []
    sep = "" if not old or old.endswith("\n\n") else ("\n" if old.endswith("\n") else "\n\n")
    write_text_atomic(path, old + sep + "\n".join(b for b, _ in kept))
    return [e for _, e in kept]


def _entry_key(e: Entry) -> tuple:
    """What makes two entries the same calibration (module docstring of append_entries)."""
    if e.title == APPARATUS:
        fields = (e.fields["calibration_type"], e.fields["apparatus_version"])
    else:
        fields = tuple(sorted(e.fields.items()))
    return (e.title, fields, tuple(np.round(e.data, 9)))


def _entry_blocks(text: str) -> list[tuple[str, Entry]]:
    """The text of each entry of text (as `calibration_text` writes them: blocks
    separated by a blank line) with its parsed Entry."""
    blocks = [b.strip("\n") + "\n" for b in text.split("\n\n") if b.strip()]
    out = []
    for b in blocks:
        (entry,) = parse_database(b)
        out.append((b, entry))
    return out
