"""The ground floor: everything the solvers, the scenes, the hardware and the lab share.

Imported by everyone; it imports nothing of the project outside itself. Modules, in the
order of the data flow: `frames` (transforms, the mount frame of three balls),
`constants` (the nine constants: order, names, units, JSON keys, printed scale), `sensors`,
`camera` (the nine-constant model), `apparatus` (roll cage, ranges, block; the 64
numbers), `apparatus_errors` (the apparatus's stated errors and their draws), `bench` (the
bench description, with `default_bench.toml`), `note_bench` (the note's apparatus and
cameras), `database` (the field's calibration database files), `images` (the field's
.daq and PNG/GIF/TIFF), `thresholds` (the field's threshold strings), `spots` (the
field's spot analysis), `source_id` (which spot is
which source), `synthetic` (model data), `atomic` (atomic writes, JSON).

The names below are the flat public API (`from virtual_bench.core import Camera`), loaded on
first use so that importing one module does not import them all (scipy.ndimage, for the
spots, takes 0.2 s); each module's docstring gives its order of calls.
"""
import importlib

#: The flat public API: name -> the module of the core that defines it.
_API = {
    "ORIENTATIONS_DEG": "apparatus", "RANGE_NAMES": "apparatus", "Apparatus": "apparatus",
    "Measurements": "apparatus", "predict_spots": "apparatus",
    "ApparatusSpec": "apparatus_errors", "write_bytes_atomic": "atomic",
    "write_json_atomic": "atomic", "write_text_atomic": "atomic", "Bench": "bench",
    "BenchError": "bench", "bench_from_toml": "bench", "default_bench": "bench",
    "load_bench": "bench", "Camera": "camera", "distort": "camera", "undistort": "camera",
    "CalibrationFileError": "database", "calibration_text": "database",
    "load_calibration": "database", "read_database": "database", "Transform": "frames",
    "mount_frame": "frames", "Image": "images", "ImageFileError": "images",
    "read_image": "images", "write_daq": "images", "write_png": "images",
    "note_apparatus": "note_bench", "note_cameras": "note_bench", "ICX424": "sensors",
    "SENSORS": "sensors", "TC255P": "sensors", "Sensor": "sensors",
    "sensor_by_name": "sensors", "sensor_for_code": "sensors", "sensor_for_size": "sensors",
    "SourceIdentificationError": "source_id", "identify_sources": "source_id",
    "Spot": "spots", "Threshold": "spots", "find_spots": "spots",
    "parse_threshold": "spots", "field_line": "spots",
    "synthetic_measurements": "synthetic"}
__all__ = sorted(_API)


def __getattr__(name: str):
    """The public name `name`, imported from its module on first use."""
    if name not in _API:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_API[name]}"), name)
    globals()[name] = value
    return value
