"""The checks of what a user gives the commands: every number finite and in its range, every
file the kind it claims to be, each refused with the flag or file, the field and what was
expected (`exits.UsageError`, exit code 2), before anything is computed or written.

Order of calls: the CLI's commands call `camera_arg(text)` (a camera string or a constants
JSON file), `numbers(values, names)`, `seed(n)`, `spp(n)`, `source_ids(text, valid)`,
`bounded(value, option, low, high)` on their arguments; argparse's `type=` uses
`integer` and `real`. It computes nothing.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.camera import Camera
from virtual_bench.core.reading import open_regular

from .exits import UsageError

#: The seeds the lab accepts: numpy's SeedSequence takes any non-negative integer; 32 bits
#: are plenty and print as themselves in every file.
SEED_RANGE = (0, 2**32 - 1)
#: Rays per pixel of a spot's region: 1 (tests) to 4096 (far above the default 16; more
#: asks for millions of rays per image and gigabytes).
SPP_RANGE = (1, 4096)
#: The largest constants JSON file read (a `fit --json` file is about 3 kB).
JSON_MAX_BYTES = 1 << 20


def integer(text: str) -> int:
    """An integer flag (argparse type): digits only, at most 18 of them."""
    t = str(text).strip()
    body = t[1:] if t[:1] in "+-" else t
    if not (body.isascii() and body.isdigit()) or len(body) > 18:
        raise ValueError(f"{text!r} is not an integer")
    return int(t)


def real(text: str) -> float:
    """A finite number flag (argparse type): NaN, inf and overflowing values refused."""
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{text!r} is not a finite number")
    return v


real.__name__ = "finite number"  # argparse's message: "invalid finite number value"


def bounded(value, option: str, low, high):
    """value, if low <= value <= high; UsageError naming option otherwise."""
    if not low <= value <= high:
        raise UsageError(f"{option} {value!r}: expected {_num(low)} to {_num(high)}")
    return value


def _num(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


JSON_TYPES = {dict: "an object", list: "a list", str: "a string", bool: "true or false",
              int: "a number", float: "a number", type(None): "null"}


def seed(value: int, option: str = "--seed") -> int:
    """A seed in SEED_RANGE."""
    return bounded(value, option, *SEED_RANGE)


def spp(value: int, option: str = "--spp") -> int:
    """Rays per pixel in SPP_RANGE."""
    return bounded(value, option, *SPP_RANGE)


def source_ids(text: str, valid, option: str = "--sources") -> list[int]:
    """Source ids like "5,6" among `valid` (none twice)."""
    try:
        ids = [integer(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        ids = None
    valid = [int(v) for v in valid]
    if not ids or any(i not in valid for i in ids) or len(set(ids)) != len(ids):
        raise UsageError(f"{option} {text!r}: expected distinct source ids among "
                         f"{','.join(map(str, valid))}, like {valid[0]},{valid[-1]}")
    return ids


def numbers(values, names) -> np.ndarray:
    """The values as finite floats; UsageError naming the first that is not."""
    out = []
    for v, n in zip(values, names):
        try:
            out.append(float(v))
        except ValueError:
            raise UsageError(f"{n} is {v!r}, expected a number") from None
        if not math.isfinite(out[-1]):
            raise UsageError(f"{n} is {v!r}, expected a finite number")
    return np.array(out)


def _chosen(js, path: str, pick: str | None):
    """The constants object of a lab JSON file: itself, a session's methods[pick or
    joint], or the list entry whose device_id is pick (UsageError naming the choices)."""
    if isinstance(js, dict) and isinstance(js.get("methods"), dict) and "pivot_mm" not in js:
        methods = js["methods"]
        name = pick or ("joint" if "joint" in methods else next(iter(methods), None))
        if name not in methods:
            raise UsageError(f"{path}#{pick}: no method {pick!r}; the session's: "
                             f"{', '.join(methods) or 'none'}")
        return methods[name]
    if isinstance(js, list) and js and all(isinstance(e, dict) for e in js):
        ids = [str(e.get("device_id")) for e in js]
        if pick is None and len(js) == 1:
            return js[0]
        if pick not in ids:
            raise UsageError(f"{path}: {len(js)} devices ({', '.join(ids)}): choose one with "
                             f"{path}#DEVICE")
        return js[ids.index(pick)]
    if pick is not None:
        raise UsageError(f"{path}#{pick}: the file holds one camera, nothing to choose")
    return js


def _constants_file(path: str, pick: str | None = None) -> Camera:
    """The camera of a constants JSON file (`fit --json`): an object with the nine
    constants' keys (`core.constants`; distortion may be left out: 0), and a sensor code
    or a camera string to take it from."""
    try:
        if os.path.getsize(path) > JSON_MAX_BYTES:
            raise UsageError(f"{path}: larger than {JSON_MAX_BYTES} bytes: not a constants "
                             "JSON file")
        with open_regular(path, "r", encoding="utf-8") as f:
            js = json.load(f, parse_constant=_no_constant)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise UsageError(f"{path}: not a constants JSON file: {e}") from None
    js = _chosen(js, path, pick)
    if not isinstance(js, dict):
        raise UsageError(f"{path}: {JSON_TYPES.get(type(js), 'a value')}, expected a JSON "
                         f"object with "
                         f"{', '.join(nine.JSON_KEYS)} (as `bcam-lab fit --json` writes)")
    js = {"distortion": [0.0, 0.0], **js}
    try:
        v = nine.from_json(js, where=path)
        code = js.get("sensor_code")
        if code is None:
            text = js.get("camera_string")
            if not isinstance(text, str) or len(text.split()) < 7:
                raise ValueError(f"{path}: no sensor_code and no camera_string to take it "
                                 "from")
            code = integer(text.split()[6])
        if isinstance(code, bool) or not isinstance(code, int):
            raise ValueError(f"{path}: sensor_code is {code!r}, expected an integer")
        ident = js.get("device_id", "BCAM")
        return Camera.from_constants(v, sensor_code=code, id=str(ident))
    except ValueError as e:
        raise UsageError(f"{e}") from None


def _no_constant(name: str):
    raise json.JSONDecodeError(f"{name} is not a number JSON allows", name, 0)


def camera_arg(text: str) -> Camera:
    """A camera from a camera string or from a constants JSON file the lab writes: `fit
    --json`'s object (or its list, FILE#DEVICE picking one), a session's constants.json
    (FILE#METHOD picks a method; default joint, else the first)."""
    if os.path.exists(text):  # a file (a FIFO or a folder is refused by name there)
        return _constants_file(text)
    path, _, pick = text.partition("#")
    if pick and os.path.exists(path):
        return _constants_file(path, pick)
    try:
        return Camera.from_string(text)
    except ValueError as e:
        raise UsageError(f"CAMERA: {e} (or give a constants JSON file)") from None
