"""A calibration session directory: every image kept as it is taken, resumable.

Order of calls: `Session.open(out_dir, header, resume=...)` (creates it with its start
time, or checks that a resumed session was started with the same header: bench, seed,
camera); then for each
planned image `session.done(name)` says whether it was taken, `session.record(name,
image, spot)` writes it (image files first, then the sidecar JSON with its spot, each
atomically: a sidecar on disk means its image is complete) and `session.load(name)`
reads one back, checked. Nothing taken is ever rewritten; an image whose sidecar is
missing was interrupted and is taken again.
"""
from __future__ import annotations

import hashlib
import json
import os
import time

import numpy as np

from virtual_bench.core.atomic import write_json_atomic, write_text_atomic
from virtual_bench.core.images import Image, ImageFileError, read_image, write_daq, write_png

HEADER = "session.json"


def write_image_files(image: Image, folder: str, stem: str, **extra) -> list[str]:
    """stem.daq (8-bit images only), stem.png, then stem.json: the sidecar (the image's
    metadata, bounds, pitch, files with their SHA-256 and `extra`), each atomically.
    Returns the paths."""
    paths = []
    if image.pixels.dtype == np.uint8:
        paths.append(os.path.join(folder, stem + ".daq"))
        write_daq(image, paths[-1])
    paths.append(os.path.join(folder, stem + ".png"))
    write_png(image, paths[-1])
    side = dict(image.metadata, bounds=list(image.bounds), pitch_um=image.pitch_um,
                files=[os.path.basename(p) for p in paths],
                sha256={os.path.basename(p): _sha256(p) for p in paths}, **extra)
    paths.append(os.path.join(folder, stem + ".json"))
    write_text_atomic(paths[-1], json.dumps(side, indent=1) + "\n")
    return paths


def _sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


class SessionError(RuntimeError):
    """A session directory that cannot be used or resumed; the message names the file."""


class Session:
    """One session directory (see the module docstring). Images live in images/."""

    def __init__(self, root: str):
        self.root = root
        self.images = os.path.join(root, "images")

    @classmethod
    def open(cls, root: str, header: dict, *, resume: bool) -> "Session":
        """Create the session (an existing non-empty one needs resume) or resume it."""
        s = cls(root)
        path = os.path.join(root, HEADER)
        if os.path.exists(path):
            if not resume:
                raise SessionError(f"{root}: a session exists here; use --resume to go on "
                                   "with it or choose another --out")
            try:
                old = json.load(open(path))
            except (OSError, ValueError) as e:
                raise SessionError(f"{path}: unreadable session header: {e}") from None
            for key in ("bench", "seed", "camera_kind"):
                if old.get(key) != header.get(key):
                    raise SessionError(f"{path}: the session was started with another "
                                       f"{key}; resume it with the same settings")
        else:
            os.makedirs(s.images, exist_ok=True)
            header = {**header, "started_unix_s": int(time.time())}
            write_text_atomic(path, json.dumps(header, indent=1) + "\n")
        os.makedirs(s.images, exist_ok=True)
        return s

    def started_unix_s(self) -> int:
        """When the session was started (UNIX seconds, from its header): the time its
        database entries carry, the same after a resume."""
        try:
            with open(os.path.join(self.root, HEADER)) as f:
                return int(json.load(f)["started_unix_s"])
        except (OSError, ValueError, KeyError, TypeError):
            return int(time.time())  # a session of an older lab: now

    def _paths(self, name: str) -> tuple[str, str, str]:
        b = os.path.join(self.images, name)
        return b + ".daq", b + ".png", b + ".json"

    def done(self, name: str) -> bool:
        """True when image `name` was taken (its sidecar exists)."""
        return os.path.exists(self._paths(name)[2])

    def record(self, name: str, image: Image, spot: dict) -> None:
        """Write image `name` (.daq when 8-bit, .png) and then its sidecar with spot."""
        side = self._paths(name)[2]
        if self.done(name):
            raise SessionError(f"{side}: image {name} was taken already; it is never rewritten")
        write_image_files(image, self.images, name, spot=spot)

    def load(self, name: str) -> tuple[Image, dict]:
        """The image `name` and its sidecar; SessionError naming the file if missing or
        corrupt."""
        daq, png, side = self._paths(name)
        try:
            meta = json.load(open(side))
        except FileNotFoundError:
            raise SessionError(f"{side}: missing: image {name} was not taken") from None
        except ValueError as e:
            raise SessionError(f"{side}: corrupt sidecar of image {name}: {e}") from None
        path = daq if os.path.basename(daq) in meta.get("files", []) else png
        want = meta.get("sha256", {}).get(os.path.basename(path))
        if want is not None and os.path.exists(path) and _sha256(path) != want:
            raise SessionError(f"{path}: its content differs from what was written (SHA-256 "
                               f"in {side}): truncated or changed since it was taken")
        try:
            img = read_image(path, pitch_um=meta.get("pitch_um"))
        except ImageFileError as e:
            raise SessionError(f"session image {name}: {e}") from None
        if list(img.bounds) != meta.get("bounds"):
            raise SessionError(f"{path}: its analysis bounds {list(img.bounds)} differ from "
                               f"those recorded in {side} ({meta.get('bounds')}): corrupt?")
        return img, meta

    def write_json(self, name: str, data) -> str:
        """A result file of the session (atomic); returns its path."""
        path = os.path.join(self.root, name)
        write_json_atomic(path, data)
        return path
