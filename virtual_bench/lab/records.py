"""What a calibration's database entries say about the camera and who calibrated it.

Order of calls: the CLI builds a `DeviceRecord` from `--device-id`, `--operator`,
`--calibration-type`, `--sensor-code` and `--append-to` and calls `record.check()` (and,
where the sensor is known before, `record.type_and_code(sensor_name)`) before anything is
taken; once the camera's sensor is known, `record.resolve(sensor_name,
default_id=..., default_operator=...)` gives the `Resolved` values (the sensor code every
fit uses, the type written); `database_text(...)` formats the calibration's two entries
and `write_database(...)` writes calibration.txt and appends to `--append-to`.

The rules: the calibration type names the camera (`core.calibration_types`): its sensor
and facing follow from it; an explicit sensor code must agree with a known type, and the
camera's images must be of the type's sensor. With neither, the camera's own sensor,
front-facing, and the lab's default type for it. Times are UNIX seconds (the session's
start, so a resumed session writes the same entries); provenance is a comment.
"""
from __future__ import annotations

import getpass
import os
import re
from dataclasses import dataclass

from virtual_bench.core.atomic import write_text_atomic
from virtual_bench.core.calibration_types import (camera_type, check_calibration_type,
                                                   default_calibration_type,
                                                   resolve_sensor_code)
from virtual_bench.core.database import (append_entries, calibration_text, check_word,
                                         read_database)
from virtual_bench.core.sensors import sensor_by_name, sensor_for_code

from .outdir import check_name


#: The longest --device-id, --operator or --calibration-type taken (the field's are 5-20
#: characters: "20MABNDA000139", "black_polar_fc"); the files would hold any length
MAX_WORD = 100


@dataclass(frozen=True)
class Resolved:
    """The values the entries are written with and the fits use."""

    device_id: str
    operator_name: str
    calibration_type: str
    sensor_code: int
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class DeviceRecord:
    """The user's say on the database entries (None: the default)."""

    device_id: str | None = None
    operator_name: str | None = None
    calibration_type: str | None = None
    sensor_code: int | None = None
    append_to: str | None = None

    def check(self) -> "DeviceRecord":
        """ValueError naming the option for a value the field's files cannot hold or a
        type that contradicts the sensor code; nothing else is checked here."""
        for value, option in ((self.device_id, "--device-id"), (self.operator_name, "--operator"),
                              (self.calibration_type, "--calibration-type")):
            if value is not None:
                check_word(value, option)
                if len(value) > MAX_WORD:
                    raise ValueError(f"{option} {value[:40]}...: {len(value)} characters, "
                                     f"expected at most {MAX_WORD}")
        if self.calibration_type is not None:
            resolve_sensor_code(self.calibration_type, self.sensor_code,
                                where="--calibration-type")
        elif self.sensor_code is not None:
            sensor_for_code(self.sensor_code)
        if self.append_to is not None:
            self._check_append_to()
        return self

    def _check_append_to(self) -> None:
        """--append-to: a database file that parses (or a new file in a writable folder),
        checked before anything is taken: nothing is ever appended to a file this lab
        cannot read."""
        path = self.append_to
        if not path or os.path.isdir(path):
            raise ValueError(f"--append-to {path!r}: expected a database file, not a folder")
        check_name(path, "--append-to")
        folder = os.path.dirname(os.path.abspath(path))
        if os.path.exists(path):
            if not os.path.isfile(path):
                raise ValueError(f"--append-to {path}: expected a database file, found no "
                                 "regular file (a FIFO or a device?)")
            read_database(path)
            if not os.access(path, os.W_OK):
                raise ValueError(f"--append-to {path}: not writable")
        elif not os.path.isdir(folder):
            raise ValueError(f"--append-to {path}: its folder {folder} "
                             f"{'is a file' if os.path.exists(folder) else 'does not exist'}; "
                             "expected an existing folder (a new file is made there)")
        elif not os.access(folder, os.W_OK | os.X_OK):
            raise ValueError(f"--append-to {path}: its folder is not writable")

    def type_and_code(self, sensor_name: str) -> tuple[str, int, list[str]]:
        """(calibration type, signed sensor code, warnings) for a camera whose images are
        of sensor_name; ValueError where the type, the code and the images contradict."""
        sensor = sensor_by_name(sensor_name)
        warnings: list[str] = []
        if self.calibration_type is not None:
            ctype, explicit = self.calibration_type, self.sensor_code
            if explicit is None and camera_type(ctype) is None:
                explicit = sensor.code  # a type not in the table: the camera's sensor, front
            code, warnings = resolve_sensor_code(ctype, explicit, where="--calibration-type")
        else:
            code = self.sensor_code if self.sensor_code is not None else sensor.code
            ctype = default_calibration_type(code)
        if abs(code) != sensor.code:
            raise ValueError(f"sensor code {code:+d} is a {sensor_for_code(code).name}, but the "
                             f"camera's images are {sensor.name} images ({sensor.columns} x "
                             f"{sensor.rows}): they contradict")
        check_calibration_type(ctype, code)
        return ctype, int(code), warnings

    def resolve(self, sensor_name: str, *, default_id: str, default_operator: str) -> Resolved:
        """The entries' values for a camera whose images are of sensor_name."""
        ctype, code, warnings = self.type_and_code(sensor_name)
        return Resolved(check_word(self.device_id or default_id, "device_id"),
                        check_word(self.operator_name or default_operator, "operator_name"),
                        ctype, code, tuple(warnings))


def login_name() -> str:
    """The user running the command as one word (the operator of a real calibration)."""
    try:
        name = getpass.getuser()
    except (KeyError, OSError):
        name = "operator"
    return re.sub(r"[\s{}]+", "_", name) or "operator"


def database_text(cal, resolved: Resolved, *, time_s: int, provenance: str) -> str:
    """The apparatus and device entries of a `results.Calibration`, as the field writes
    them. Spots left out of the fits are written as measured and named in the comment."""
    data = [k for k in cal.excluded_spots if k.startswith("data_")]
    note = f"{provenance}; left out of this lab's fits (touch the analysis bounds): " \
        f"{' '.join(data)}" if data else provenance
    return calibration_text(cal.apparatus, cal.raw_measurements(), device_id=resolved.device_id,
                            calibration_type=resolved.calibration_type, time_s=time_s,
                            operator_name=resolved.operator_name, provenance=note)


def write_database(out_dir: str, text: str, append_to: str | None) -> None:
    """calibration.txt in out_dir (atomically); with append_to, the same entries appended
    to that database file (its other entries untouched)."""
    write_text_atomic(os.path.join(out_dir, "calibration.txt"), text)
    if append_to:
        append_entries(append_to, text)
