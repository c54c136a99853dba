"""Atomic file writes: a temporary file in the target's folder, fsync, then rename, so a
reader never sees a half-written file and an interrupted write leaves the old one.

Order of calls: `write_bytes_atomic`, `write_text_atomic` or `write_json_atomic(path,
data)` (through `jsonable`, which turns numpy values and NaN into plain JSON);
`overwrite=False` links the file into place instead of renaming it, so an existing file is
never replaced (FileExistsError), atomically. A write that fails (a full disk, a read-only
folder) removes its temporary file and raises the OSError; a killed process leaves a
`.tmp-*` file (TMP_PREFIX), which a resumed session removes (`lab.outdir`).
"""
from __future__ import annotations

import json
import math
import os
import tempfile

import numpy as np


TMP_PREFIX = ".tmp-"


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, overwrite: bool = True) -> None:
    """Write data to path atomically (overwrite=False: FileExistsError if path exists)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=TMP_PREFIX, suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal modes
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # FileExistsError where path exists: nothing is replaced
            os.unlink(tmp)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None and e.errno is not None:
            raise OSError(e.errno, e.strerror or str(e), path) from None  # name the file
        raise


def write_text_atomic(path: str | os.PathLike, text: str, *, overwrite: bool = True) -> None:
    """Write UTF-8 text to path atomically (overwrite as for `write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"), overwrite=overwrite)


def jsonable(obj):
    """obj with numpy arrays and scalars turned into lists and numbers, tuples into lists
    and non-finite floats into None (JSON has no NaN), recursively through dicts and lists.
    Objects it does not know are returned as they are (json.dumps then refuses them)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json_atomic(path: str | os.PathLike, data) -> None:
    """Write data (through `jsonable`) as indented JSON, atomically."""
    write_text_atomic(path, json.dumps(jsonable(data), indent=1) + "\n")
