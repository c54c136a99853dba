"""`bcam-lab fit` and `bcam-lab compare`: the solvers on database files, every device.

Order of calls: the CLI parses FILE [FILE ...] and the entry options, then
`cmd_fit(args)` / `cmd_compare(args)`: for each file, each device calibration that
matches --device-id, --calibration-type and --time (each when given; every device of the
file otherwise), `load_device` reads the apparatus, measurements and sensor code, the
solvers fit, one result per device is printed (text, or --json: one object for a single
device, a list of objects, each with its "file", for several). Warnings go to stderr.
"""
from __future__ import annotations

from .exits import UsageError, print_json, warn


def load_device(path: str, a, device_id: str | None):
    """(apparatus, measurements, device id, signed sensor code) of one device's entry of
    the file (the sensor code from its calibration type; --sensor-code must agree)."""
    from virtual_bench.core.calibration_types import resolve_sensor_code
    from virtual_bench.core.database import CalibrationFileError, load_calibration
    from virtual_bench.core.sensors import sensor_for_code
    try:
        app, meas, app_e, dev = load_calibration(path, device_id=device_id,
                                                 calibration_type=a.calibration_type,
                                                 time=a.time)
        code, warns = resolve_sensor_code(dev.fields["calibration_type"], a.sensor_code,
                                          where=f"{dev.where()}: calibration_type")
    except (CalibrationFileError, ValueError) as e:
        raise UsageError(str(e)) from None
    sensor = sensor_for_code(code)
    outside = ~sensor.contains_um(meas.spots_um)
    if outside.any():
        warns.append(f"{dev.where()}: {int(outside.sum())} spots lie outside a {sensor.name} "
                     f"({sensor.size_um[0]:g} x {sensor.size_um[1]:g} um): is the sensor "
                     f"code {code:+d} right?")
    warn(app_e.warnings + dev.warnings + warns)
    return app, meas, dev.fields["device_id"], code


def devices(a) -> list[tuple[str, str]]:
    """[(file, device id)] of every device the arguments choose, all checked first."""
    from virtual_bench.core.database import CalibrationFileError, device_ids
    out = []
    for path in a.file:
        try:
            ids = [a.device_id] if a.device_id else device_ids(
                path, calibration_type=a.calibration_type, time=a.time)
        except CalibrationFileError as e:
            raise UsageError(str(e)) from None
        out += [(path, d) for d in ids]
    return out


def _print(results: list[dict], text: list[str], as_json: bool) -> None:
    if as_json:
        print_json(results[0] if len(results) == 1 else results)
    else:
        print("\n\n".join(text))


def cmd_fit(a) -> int:
    from .fit import FIELD, result_json, result_table, run_method
    results, text = [], []
    for path, want in devices(a):
        app, meas, dev_id, code = load_device(path, a, want)
        opts = {"appendix2": True} if a.method == "analytic" and not a.json else {}
        res = run_method(a.method, app, meas, sensor_code=code, device_id=dev_id, **opts)
        field = res if a.method == FIELD else run_method(FIELD, app, meas, sensor_code=code,
                                                         device_id=dev_id)
        js = result_json(res, dev_id)
        js["camera_string"] = result_json(field, dev_id)["camera_string"]
        results.append({**js, "file": path})
        text.append(f"device {dev_id} from {path} (sensor code {code:+d})\n"
                    f"{result_table(res)}\ncamera string for the field's software (seven "
                    f"constants, D = 0, fitted to the same data; rms "
                    f"{field.rms_residual_um:.4f} um): {js['camera_string']}")
    _print(results, text, a.json)
    return 0


def cmd_compare(a) -> int:
    from virtual_bench.core import constants as nine

    from .fit import compare_table, run_method
    results, text = [], []
    for path, want in devices(a):
        app, meas, dev_id, code = load_device(path, a, want)
        an = run_method("analytic", app, meas, sensor_code=code, device_id=dev_id)
        gl = run_method("global", app, meas, sensor_code=code, device_id=dev_id)
        results.append({"file": path, "device_id": dev_id,
                        "analytic_minus_global": nine.to_json(
                            nine.difference(an.constants(), gl.constants()))})
        text.append(f"device {dev_id} from {path}: analytic minus global (the note's Table "
                    f"6)\n{compare_table(an, gl)}")
    _print(results, text, getattr(a, "json", False))
    return 0
