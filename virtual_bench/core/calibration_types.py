"""Calibration types of BCAM cameras: the one table, and the sensor code they imply.

Order of calls: `camera_type(name)` -> `CalibrationType` or None; `resolve_sensor_code(
calibration_type, sensor_code=None)` -> (signed sensor code, warnings), the code a fit
must use; `default_calibration_type(sensor_code)` -> the type this lab writes for a camera.

A device calibration's `calibration_type` names the kind of camera (SPEC 4), so the
sensor (TC255P, ICX424) and the facing (front +, rear -) follow from it, as the field's
software infers them. An explicit sensor code still wins where the type says nothing (a
type not in the table); where the type says something else, that is an error.

The type strings. Neither SPEC nor the issue lists the field's: the six TC255P names
below are those of the field's BCAM camera calibrations as this lab's authors know them
from the field's public documentation (black and blue BCAMs, polar with a front and a rear
camera, azimuthal with one); they are not checked against the field's software here and
must be checked before a lab relies on them. The two ICX424 names are this lab's own
(`origin` says which). This module reads no file (see `core.database`).
"""
from __future__ import annotations

from dataclasses import dataclass

from .sensors import sensor_by_name, sensor_for_code


@dataclass(frozen=True)
class CalibrationType:
    """One camera calibration type: its name, sensor, facing (+1 front, -1 rear) and
    where the name comes from ("field": the field's, as recalled; "lab": this lab's)."""

    name: str
    sensor: str
    facing: int
    origin: str
    description: str

    @property
    def sensor_code(self) -> int:
        """The signed sensor code (SPEC 2.2): negative for a rear-facing camera."""
        return self.facing * sensor_by_name(self.sensor).code


CAMERA_TYPES: dict[str, CalibrationType] = {t.name: t for t in (
    CalibrationType("black_polar_fc", "TC255P", +1, "field", "black polar BCAM, front camera"),
    CalibrationType("black_polar_rc", "TC255P", -1, "field", "black polar BCAM, rear camera"),
    CalibrationType("blue_polar_fc", "TC255P", +1, "field", "blue polar BCAM, front camera"),
    CalibrationType("blue_polar_rc", "TC255P", -1, "field", "blue polar BCAM, rear camera"),
    CalibrationType("black_azimuthal_c", "TC255P", +1, "field", "black azimuthal BCAM camera"),
    CalibrationType("blue_azimuthal_c", "TC255P", +1, "field", "blue azimuthal BCAM camera"),
    CalibrationType("icx424_fc", "ICX424", +1, "lab", "ICX424 BCAM (H, N, D), front camera"),
    CalibrationType("icx424_rc", "ICX424", -1, "lab", "ICX424 BCAM (H, N, D), rear camera"),
)}
#: What this lab writes when the user names no type: by signed sensor code.
DEFAULT_TYPES = {1: "black_polar_fc", -1: "black_polar_rc", 2: "icx424_fc", -2: "icx424_rc"}


def camera_type(name: str) -> CalibrationType | None:
    """The calibration type called name, or None for a type not in the table."""
    return CAMERA_TYPES.get(str(name))


def type_names() -> str:
    """The known types, for messages."""
    return ", ".join(f"{t.name} ({t.sensor_code:+d})" for t in CAMERA_TYPES.values())


def default_calibration_type(sensor_code: int) -> str:
    """The calibration type this lab writes for a camera of signed sensor_code."""
    sensor_for_code(sensor_code)  # validates the code
    return DEFAULT_TYPES[int(sensor_code)]


def check_calibration_type(name: str, sensor_code: int) -> str:
    """name, after checking that it does not contradict sensor_code (ValueError)."""
    t = camera_type(name)
    if t is not None and t.sensor_code != int(sensor_code):
        raise ValueError(f"calibration type {name!r} is a {t.description} (sensor code "
                         f"{t.sensor_code:+d}), not a camera of sensor code {sensor_code:+d}")
    return name


def resolve_sensor_code(calibration_type: str, sensor_code: int | None = None, *,
                        where: str = "calibration_type") -> tuple[int, list[str]]:
    """The signed sensor code a fit of a device calibration of this type must use, and
    warnings. The type decides; an explicit sensor_code must agree with it (ValueError
    naming `where` otherwise) and decides for a type not in the table; with neither, 1
    (a front-facing TC255P) with a warning."""
    t = camera_type(calibration_type)
    if sensor_code is not None:
        sensor_for_code(sensor_code)
    if t is not None:
        if sensor_code is not None and int(sensor_code) != t.sensor_code:
            raise ValueError(f"{where}: {calibration_type!r} is a {t.description} (sensor "
                             f"code {t.sensor_code:+d}), but sensor code {sensor_code:+d} "
                             "was given: they contradict")
        return t.sensor_code, []
    if sensor_code is not None:
        return int(sensor_code), []
    return 1, [f"{where}: {calibration_type!r} is not a calibration type this lab knows "
               f"({type_names()}): fitted as sensor code +1 (a front-facing TC255P); say "
               "otherwise with --sensor-code"]
