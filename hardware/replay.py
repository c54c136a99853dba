"""A camera that serves images captured earlier: re-run an analysis offline, test with real data.

Order of calls: `ReplayCamera(folder)` indexes the folder: a session's `images/` (each
image's sidecar says its pose), or files named `o090_near_s5.daq` (orientation, range,
source; `.daq`, `.png`, `.gif`), as `bcam-lab render` writes them; then `take_image(...)`
returns the image of that pose, or says clearly that the folder has none. A pose taken
several times (the block calibration's stage at 0 and the data both see source 5 at the
near range) is served in the order it was taken: the n-th request gets the n-th image.
"""
from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence

from virtual_bench.core.images import read_image

from .adapter import CameraAdapter

NAME = re.compile(r"^o(\d{3})_(near|far)_s(\d+)\.(daq|png|gif)$", re.IGNORECASE)


class ReplayError(LookupError):
    """The folder holds no image for the pose asked for, or cannot be read."""


def _key(orientation_deg, range_name, source_ids, stage_mm):
    return (int(orientation_deg), str(range_name), tuple(int(s) for s in source_ids),
            tuple(round(float(v), 4) for v in stage_mm))


class ReplayCamera(CameraAdapter):
    """Images of a folder, by pose (module docstring)."""

    def __init__(self, folder: str):
        self.folder = folder
        if not os.path.isdir(folder):
            raise ReplayError(f"replay:{folder}: not a folder")
        root = os.path.join(folder, "images") if os.path.isdir(
            os.path.join(folder, "images")) else folder
        self.index: dict = {}  # key -> [(order, path)]
        self._served: dict = {}
        for name in sorted(os.listdir(root)):
            path = os.path.join(root, name)
            if name.endswith(".json"):
                try:
                    meta = json.load(open(path))
                except ValueError as e:
                    raise ReplayError(f"{path}: corrupt sidecar: {e}") from None
                shot = meta.get("shot")
                files = [f for f in meta.get("files", []) if f.endswith(".daq")] or \
                    meta.get("files", [])
                if shot and files:
                    key = _key(shot["orientation_deg"], shot["range"], [shot["source_id"]],
                               shot["stage_mm"])
                    self.index.setdefault(key, []).append(
                        (shot.get("index", 0), os.path.join(root, files[0])))
            elif (m := NAME.match(name)):
                key = _key(int(m.group(1)), m.group(2).lower(), [int(m.group(3))], (0, 0))
                self.index.setdefault(key, []).append((0, path))
        for v in self.index.values():
            v.sort()
        if not self.index:
            raise ReplayError(f"replay:{folder}: no images (expected a session's images/ "
                              "with sidecars, or files like o000_near_s5.daq)")

    def describe(self) -> dict:
        """What it is; the sensor and pitch of its first image (from the image's size)."""
        first = read_image(min(p for v in self.index.values() for _, p in v))
        return {"kind": "replay", "id": os.path.basename(os.path.abspath(self.folder)),
                "folder": self.folder, "images": sum(map(len, self.index.values())),
                "sensor": first.sensor, "pitch_um": first.pitch_um}

    def take_image(self, *, orientation_deg: int, range_name: str, source_ids: Sequence[int],
                   stage_mm=(0.0, 0.0)):
        key = _key(orientation_deg, range_name, source_ids, stage_mm)
        if key not in self.index:
            raise ReplayError(f"replay:{self.folder}: no image of orientation {orientation_deg}, "
                              f"range {range_name}, sources {list(source_ids)}, stage {list(stage_mm)}")
        n = self._served.get(key, 0)
        images = self.index[key]
        path = images[min(n, len(images) - 1)][1]  # asked more often: the last one again
        self._served[key] = n + 1
        img = read_image(path)
        img.metadata.update({"camera": self.describe(), "replayed_from": path})
        return img
