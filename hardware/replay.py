"""A camera that serves images captured earlier: re-run an analysis offline, test with real data.

Order of calls: `ReplayCamera(folder)` indexes the folder: a session's `images/` (each
image's sidecar says its shot and pose), or files named `o090_near_s5.daq` (orientation,
range, source; `.daq`, `.png`, `.gif`), as `bcam-lab render` writes them; then
`take_image(shot=..., ...)` returns the image the plan asks for, or says clearly that the
folder has none:
- in a session, the image recorded under that shot's name, exactly (never another shot
  of the same pose), its pose checked against the one asked for and its bytes against the
  SHA-256 its sidecar recorded;
- in a folder of named files, the one image of that pose (such a folder holds one image per
  pose, so every shot of the pose gets it);
- either way, an image of the folder's first image's sensor and pitch: the fits take that
  sensor, so an image of another camera among them is refused by name.
It reads only inside its folder: a sidecar's file names are plain names of files in the
sidecar's own folder (no path, no `..`, no link leading out); crash leftovers (`.tmp-*`)
and other hidden files are ignored.
"""
from __future__ import annotations

import os
import re
from collections.abc import Sequence

from virtual_bench.core.images import ImageFileError, read_image, sha256_image
from virtual_bench.core.reading import load_json

from .adapter import CameraAdapter, check_shot

NAME = re.compile(r"^o(\d{3})_(near|far)_s(\d+)\.(daq|png|gif)$", re.IGNORECASE)


class ReplayError(LookupError):
    """The folder holds no image for the shot asked for, or cannot be read."""


def _key(orientation_deg, range_name, source_ids, stage_mm):
    return (int(orientation_deg), str(range_name), tuple(int(s) for s in source_ids),
            tuple(round(float(v), 4) for v in stage_mm))


def _inside(root: str, name, where: str) -> str:
    """The path of file `name` of a sidecar in root, refused unless it is a plain name of a
    file inside root (its real path too: no link out of the folder)."""
    if not isinstance(name, str) or not name or name in (".", "..") or "/" in name \
            or "\\" in name or "\0" in name:
        raise ReplayError(f"{where}: file {name!r}: expected a plain file name in the "
                          "sidecar's own folder; refused, nothing outside it is read")
    path = os.path.join(root, name)
    real, top = os.path.realpath(path), os.path.realpath(root)
    if os.path.commonpath([real, top]) != top:
        raise ReplayError(f"{where}: file {name!r} leads outside {root} (a link?); refused")
    return path


class ReplayCamera(CameraAdapter):
    """Images of a folder, by shot or by pose (module docstring)."""

    def __init__(self, folder: str):
        self.folder = folder
        if not os.path.isdir(folder):
            raise ReplayError(f"replay:{folder}: not a folder")
        root = os.path.join(folder, "images") if os.path.isdir(
            os.path.join(folder, "images")) else folder
        self.root = root
        self._described: dict | None = None
        self._first: tuple | None = None  # (path, sensor, (columns, rows), pitch) of it
        self.shots: dict = {}  # shot name -> (pose key, path, sha256)
        self.poses: dict = {}  # pose key -> path (a folder of named files)
        for name in sorted(os.listdir(root)):
            if name.startswith("."):  # crash leftovers (.tmp-*), hidden files
                continue
            path = os.path.join(root, name)
            if name.endswith(".json"):
                self._index_sidecar(root, path)
            elif (m := NAME.match(name)):
                key = _key(int(m.group(1)), m.group(2).lower(), [int(m.group(3))], (0, 0))
                if key in self.poses:
                    raise ReplayError(f"replay:{folder}: two images of orientation "
                                      f"{key[0]}, range {key[1]}, source {key[2][0]}: "
                                      f"{os.path.basename(self.poses[key])} and {name}")
                self.poses[key] = path
        if not (self.shots or self.poses):
            raise ReplayError(f"replay:{folder}: no images (expected a session's images/ "
                              "with sidecars, or files like o000_near_s5.daq)")

    def _index_sidecar(self, root: str, path: str) -> None:
        try:
            meta = load_json(path)
        except (OSError, ValueError, RecursionError) as e:  # nested past Python's limit too
            raise ReplayError(f"{path}: corrupt sidecar: {e}") from None
        shot = meta.get("shot") if isinstance(meta, dict) else None
        if not isinstance(shot, dict) or not isinstance(meta.get("files"), list):
            return  # not an image's sidecar (truth.json, a render's sidecar: by its name)
        try:
            files = [f for f in meta["files"] if str(f).endswith(".daq")] or meta["files"]
            key = _key(shot["orientation_deg"], shot["range"], [shot["source_id"]],
                       shot["stage_mm"])
            name = check_shot(shot["name"])
        except (KeyError, TypeError, ValueError) as e:
            raise ReplayError(f"{path}: malformed shot in the sidecar: {e}") from None
        file = _inside(root, files[0], path)
        want = (meta.get("sha256") or {}).get(files[0])
        if want is None:
            raise ReplayError(f"{path}: no SHA-256 of {files[0]}: the image cannot be "
                              "checked, so it is not replayed")
        if name in self.shots:
            raise ReplayError(f"{path}: shot {name} is recorded twice in {root}")
        self.shots[name] = (key, file, want)

    def describe(self) -> dict:
        """What it is; the sensor and pitch of its first image (from the image's size)."""
        if self._described is None:
            self._described = self._describe()
        return dict(self._described)

    def _describe(self) -> dict:
        paths = sorted([p for _, p, _ in self.shots.values()] + list(self.poses.values()))
        try:
            first = read_image(paths[0])
        except ImageFileError as e:
            raise ReplayError(f"replay:{self.folder}: {e}") from None
        self._first = (paths[0], first.sensor, first.pixels.shape[::-1], first.pitch_um)
        return {"kind": "replay", "id": os.path.basename(os.path.abspath(self.folder)),
                "folder": self.folder, "images": len(paths),
                "sensor": first.sensor, "pitch_um": first.pitch_um}

    def _path(self, shot: str, key) -> str:
        """The file of shot `shot` at pose key, checked (module docstring)."""
        if self.shots:
            if shot not in self.shots:
                raise ReplayError(f"replay:{self.folder}: no image of shot {shot} (the "
                                  f"session holds {len(self.shots)} other shots)")
            recorded, path, want = self.shots[shot]
            if recorded != key:
                raise ReplayError(f"replay:{self.folder}: shot {shot} was taken at "
                                  f"{recorded}, the plan asks for it at {key}: another plan?")
            try:
                ok = sha256_image(path) == want
            except OSError as e:
                raise ReplayError(f"{path}: cannot read: {e.strerror}") from None
            if not ok:
                raise ReplayError(f"{path}: its content differs from the SHA-256 its sidecar "
                                  "recorded: truncated or changed since it was taken")
            return path
        if key not in self.poses:
            raise ReplayError(f"replay:{self.folder}: no image of orientation {key[0]}, "
                              f"range {key[1]}, sources {list(key[2])}, stage {list(key[3])}")
        return self.poses[key]

    def _check_camera(self, path: str, img) -> None:
        """Refuse an image of another sensor or pitch than the folder's first image (whose
        sensor the calibration's fits take): a replay serves one camera's images."""
        self.describe()
        first, sensor, size, pitch = self._first
        if (img.sensor, img.pixels.shape[::-1], img.pitch_um) != (sensor, size, pitch):
            raise ReplayError(
                f"replay: {path}: sensor {img.sensor or 'unknown'} ({img.pixels.shape[1]} x "
                f"{img.pixels.shape[0]} pixels of {img.pitch_um:g} um), but the folder's "
                f"first image ({os.path.basename(first)}) is sensor {sensor or 'unknown'} ("
                f"{size[0]} x {size[1]} of {pitch:g} um): expected one camera's images")

    def take_image(self, *, shot: str, orientation_deg: int, range_name: str,
                   source_ids: Sequence[int], stage_mm=(0.0, 0.0)):
        path = self._path(check_shot(shot), _key(orientation_deg, range_name, source_ids,
                                                 stage_mm))
        try:
            img = read_image(path)
        except ImageFileError as e:
            raise ReplayError(f"replay: {e}") from None
        self._check_camera(path, img)
        img.metadata.update({"camera": self.describe(), "replayed_from": path,
                             "shot_name": shot})
        return img
