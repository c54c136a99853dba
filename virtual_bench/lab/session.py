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

import json
import os
import time

import numpy as np

from virtual_bench.core.atomic import jsonable, write_json_atomic, write_text_atomic
from virtual_bench.core.images import (Image, ImageFileError, check_pitch, read_image,
                                       sha256_image, write_daq, write_png)
from virtual_bench.core.reading import load_json

from .outdir import SESSION_HEADER, OutDirError, claim, clean_leftovers

HEADER = SESSION_HEADER
#: Header keys that may differ in a resumed session: the camera's description (a server's
#: address, what a replay holds) and the start time (kept from the first).
FREE_KEYS = ("camera", "started_unix_s")
#: How a header's key is named in a refusal (the flag that sets it).
HEADER_NAMES = {"errors": "error model (--errors or the bench's [errors])", "seed": "--seed",
                "spp": "--spp", "tracer": "--tracer", "source": "--source",
                "bench": "bench (--bench)"}


def write_image_files(image: Image, folder: str, stem: str, *, overwrite: bool = True,
                      **extra) -> list[str]:
    """stem.daq (8-bit images only), stem.png, then stem.json: the sidecar (the image's
    metadata, bounds, pitch, files with their SHA-256 and `extra`), each atomically
    (overwrite=False: FileExistsError rather than over an existing file). Returns the
    paths."""
    paths = []
    if image.pixels.dtype == np.uint8:
        paths.append(os.path.join(folder, stem + ".daq"))
        write_daq(image, paths[-1], overwrite=overwrite)
    paths.append(os.path.join(folder, stem + ".png"))
    write_png(image, paths[-1], overwrite=overwrite)
    side = dict(image.metadata, bounds=list(image.bounds), pitch_um=image.pitch_um,
                files=[os.path.basename(p) for p in paths],
                sha256={os.path.basename(p): sha256_image(p) for p in paths}, **extra)
    paths.append(os.path.join(folder, stem + ".json"))
    write_text_atomic(paths[-1], json.dumps(jsonable(side), indent=1, allow_nan=False) + "\n",
                      overwrite=overwrite)
    return paths


def kept_note(out_dir: str) -> str:
    """What a failed session's error line adds: where its taken images are kept and how
    to go on, or "" when it took none (a session refused or failed before its first)."""
    images = os.path.join(out_dir, "images")
    try:
        n = sum(1 for name in os.listdir(images) if name.endswith(".json"))
    except OSError:
        n = 0
    if not n:
        return ""
    return f" (the {n} images taken so far are kept in {out_dir}; go on with --resume)"


class SessionError(RuntimeError):
    """A session directory that cannot be used or resumed; the message names the file."""


def now_unix_s() -> int:
    """The time a new session starts: $SOURCE_DATE_EPOCH where set (module docstring),
    else now (UNIX seconds)."""
    text = os.environ.get("SOURCE_DATE_EPOCH")
    if text is None:
        return int(time.time())
    if not (text.isascii() and text.isdigit()) or len(text) > 12:
        raise SessionError(f"SOURCE_DATE_EPOCH={text!r}: expected UNIX seconds, a "
                           "non-negative integer")
    return int(text)


class Session:
    """One session directory (see the module docstring). Images live in images/."""

    def __init__(self, root: str):
        self.root = root
        self.images = os.path.join(root, "images")
        self.lock = None

    @classmethod
    def open(cls, root: str, header: dict, *, resume: bool) -> "Session":
        """Create the session or resume it (module docstring)."""
        s = cls(root)
        try:
            s.lock = claim(root, "session", resume=resume)
        except OutDirError as e:
            raise SessionError(str(e)) from None
        path = os.path.join(root, HEADER)
        if os.path.lexists(s.images) and not os.path.isdir(s.images):
            raise SessionError(f"{s.images}: not a folder: expected the session's images")
        if os.path.lexists(path):  # a broken link too: refused by name, not replaced
            s._check_header(path, header)
            for folder in (root, s.images, os.path.join(root, "figures")):
                clean_leftovers(folder)
            s.verify()
        else:
            header = {**header, "started_unix_s": now_unix_s()}
            write_text_atomic(path, json.dumps(header, indent=1) + "\n")
        os.makedirs(s.images, exist_ok=True)
        return s

    def _check_header(self, path: str, header: dict) -> None:
        try:
            old = load_json(path)
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, RecursionError) as e:
            raise SessionError(f"{path}: unreadable session header: {e}") from None
        # the bench last: an --errors or a mirror_figure switched also changes the bench
        for key in sorted(set(old) | set(header), key=lambda k: (k == "bench", k)):
            if key not in FREE_KEYS and old.get(key) != header.get(key):
                raise SessionError(f"{path}: the session was started with another "
                                   f"{HEADER_NAMES.get(key, key)}; resume it with the same "
                                   "settings")

    @classmethod
    def check_resumable(cls, root: str, header: dict) -> None:
        """SessionError when root holds a session started with another header (checked
        before a job starts its workers; `open` checks again under the session's lock)."""
        path = os.path.join(root, HEADER)
        if os.path.lexists(path):
            cls(root)._check_header(path, header)

    def close(self) -> None:
        """Drop the session's lock (it is dropped when the process ends anyway)."""
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def verify(self) -> int:
        """Check every image taken so far (each sidecar's files against their SHA-256);
        SessionError naming the first that differs. Returns how many were checked."""
        if not os.path.isdir(self.images):
            return 0
        names = sorted(n[:-5] for n in os.listdir(self.images)
                       if n.endswith(".json") and not n.startswith("."))
        for name in names:
            self._checked_meta(name)
        return len(names)

    def started_unix_s(self) -> int:
        """When the session was started (UNIX seconds, from its header): the time its
        database entries carry, the same after a resume."""
        try:
            return int(load_json(os.path.join(self.root, HEADER))["started_unix_s"])
        except (OSError, ValueError, KeyError, TypeError, RecursionError):
            return now_unix_s()  # a session of an older lab: now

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

    def _checked_meta(self, name: str) -> tuple[dict, str]:
        """(sidecar, path of its image file) of image `name`, its bytes checked against
        the SHA-256 its sidecar recorded; SessionError naming the file otherwise."""
        daq, png, side = self._paths(name)
        try:
            meta = load_json(side)
        except FileNotFoundError:
            raise SessionError(f"{side}: missing: image {name} was not taken") from None
        except (OSError, ValueError, RecursionError) as e:  # nested past Python's limit too
            raise SessionError(f"{side}: corrupt sidecar of image {name}: {e}") from None
        files = meta.get("files") if isinstance(meta, dict) else None
        sums = meta.get("sha256") if isinstance(meta, dict) else None
        if not isinstance(files, list) or not isinstance(sums, dict):
            raise SessionError(f"{side}: corrupt sidecar of image {name}: no files with "
                               "their SHA-256")
        spot = meta.get("spot", {})
        if not isinstance(spot, dict) or not isinstance(spot.get("warnings", []), list):
            raise SessionError(f"{side}: corrupt sidecar of image {name}: its spot is not an "
                               "object with a list of warnings")
        try:
            check_pitch(meta.get("pitch_um"), side)  # as read_image checks it
        except ImageFileError as e:
            raise SessionError(f"{e} (the corrupt sidecar of image {name})") from None
        own = (os.path.basename(daq), os.path.basename(png))
        if not files or any(f not in own for f in files):
            raise SessionError(f"{side}: corrupt sidecar of image {name}: its files {files} "
                               f"are not its own ({', '.join(own)})")
        path = daq if os.path.basename(daq) in files else png
        want = sums.get(os.path.basename(path))
        if want is None:
            raise SessionError(f"{side}: no SHA-256 of {os.path.basename(path)}: the image "
                               "cannot be checked")
        try:
            got = sha256_image(path)
        except OSError as e:
            raise SessionError(f"{path}: cannot read image {name}: {e.strerror}") from None
        if got != want:
            raise SessionError(f"{path}: its content differs from what was written (SHA-256 "
                               f"in {side}): truncated or changed since it was taken")
        return meta, path

    def sidecar(self, name: str) -> dict:
        """The sidecar of image `name` (its image file's SHA-256 checked), without
        decoding the image."""
        return self._checked_meta(name)[0]

    def load(self, name: str) -> tuple[Image, dict]:
        """The image `name` and its sidecar; SessionError naming the file if missing or
        corrupt (its SHA-256 checked)."""
        meta, path = self._checked_meta(name)
        side = self._paths(name)[2]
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
