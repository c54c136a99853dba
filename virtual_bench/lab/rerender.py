"""Renders that reproduce: a reference set's images rendered again from their sidecars and
compared with the stored ones, byte for byte or by statistics, as the set's stamp allows.

Order of calls: `render_checks(ref)` -> (checks, notes), which `lab.regress` runs last
(`bcam-lab regress SET --render`):
1. each image rendered again (`rerender(ref, name, renderers)`): its sidecar's bench,
   pose, sources, seed, rays, tracer, sampler, source model and exposure (the flash: the
   auto-exposure would follow the brightest pixel, which one moved ray changes, and with
   it every pixel's mean), and for a calibration set where the set-up truly was (the
   placements of camera, roll cage and block) and the stage's true scale (its truth);
2. the tolerance mode (`lab.stamp.tolerance_mode`): "exact" when nothing that decides a
   render's bytes differs between the set's stamp and this machine's, else
   "statistical" (the note names what differs);
3. each render compared (`compare`): exact: every pixel of the 8-bit image and of its
   16-bit twin the same; statistical: the pixels that differ no more than rays moved
   across pixel borders explain (MOVED_RAYS_FRACTION of the rays, two pixels each), the
   counts kept (COUNTS_KEPT of the spot's net counts) and the spot within RENDER_SIGMAS
   of its seed-to-seed spread.
What the thresholds rest on (benchmarks/reproducibility.py): the same seed gives the same
bytes in another process of the same machine; between an AVX-512 and an AVX2 machine 10
of 16384 rays moved across a pixel border; the sensor model's noise draws keep every other
pixel as it was (`scenes.sensor_model`). It writes no file.
"""
from __future__ import annotations

import json
import os

import numpy as np

from virtual_bench.core.bench import bench_from_dict
from virtual_bench.core.images import Image, read_image
from virtual_bench.core.placements import Placements
from virtual_bench.core.reading import load_json

from scenes.render import BenchRenderer

from .measure import spot_of
from .reference_sets import Reference, placements_of
from .regress import Check
from .stamp import differences, render_stamp, tolerance_mode

#: The share of rays that may move across a pixel border between machines (measured:
#: 10 of 16384 between AVX-512 and AVX2, 0.06 %; see benchmarks/reproducibility.py).
MOVED_RAYS_FRACTION = 0.002
#: The net counts (above threshold) of the spot that moved rays may add or take.
COUNTS_KEPT = 0.001
#: The spot of a render made again, against the stored one's, in seed-to-seed spreads.
RENDER_SIGMAS = 3.0


def _placements(ref: Reference) -> Placements | None:
    """Where the set-up truly was (a calibration set's truth); None: as the bench says."""
    return placements_of(ref.constants["truth"]) if ref.kind == "calibration" else None


def rerender(ref: Reference, name: str, renderers: dict, *, tracer: str | None = None
             ) -> tuple[Image, dict, BenchRenderer]:
    """(the image `name` rendered again, its stored sidecar, the renderer); renderers: a
    cache {key: BenchRenderer} shared between calls (a scene loads in seconds); tracer:
    another tracer than the sidecar's (benchmarks/reproducibility.py compares them)."""
    side = load_json(os.path.join(ref.folder, "images", name + ".json"))
    src = side.get("source_model", {"kind": "model", "spp": 256, "seed": 0})
    tracer = tracer or side["tracer"]
    key = json.dumps([side["bench"], tracer, src, side.get("sampler"),
                      side.get("diffraction", True)], sort_keys=True)
    if key not in renderers:
        bench = bench_from_dict(side["bench"], source=f"{name}.json")
        renderers[key] = BenchRenderer(
            bench, tracer=tracer, source=src["kind"], source_spp=src["spp"],
            source_seed=src["seed"], sampler=side.get("sampler", "sobol"),
            placements=_placements(ref), diffraction=side.get("diffraction", True))
    R = renderers[key]
    args = image_arguments(ref, side)
    img, _ = R.image(*args["pose"], **args["options"])
    return img, side, R


def image_arguments(ref: Reference, side: dict) -> dict:
    """BenchRenderer.image's arguments that made an image, from its sidecar and the set's
    truth: {"pose": (orientation_deg, range, source ids), "options": {n_rays, seed,
    shift_global_mm (the stage's nominal position times its true scale), exposure_scale}}."""
    scale = 1.0 + (ref.constants.get("truth", {}).get("stage_scale_error") or 0.0)
    stage = np.array(side.get("stage_mm", [0.0, 0.0]), float) * scale
    return {"pose": (side["orientation_deg"], side["range"], side["sources"]),
            "options": {"n_rays": side["n_rays"], "seed": side["seed"],
                        "shift_global_mm": (*stage, 0.0),
                        "exposure_scale": side.get("exposure", {}).get("scale")}}


def compare(stored: Image, again: Image, stored16, entry: dict, *, mode: str,
            n_rays: int, threshold: str) -> tuple[bool, str, dict]:
    """(moved, detail, numbers) of a render made again against the stored image (module
    docstring, step 3); stored16: the stored 16-bit twin (None: not compared); entry: the
    image's entry in reference.json; threshold: the set's analysis threshold."""
    diff = again.pixels[1:].astype(int) - stored.pixels[1:].astype(int)
    changed = int(np.count_nonzero(diff))
    values = {"mode": mode, "pixels_changed": changed, "counts_changed": int(diff.sum())}
    if mode == "exact":
        same16 = stored16 is None or again.pixels16 is None or \
            np.array_equal(again.pixels16[1:], stored16[1:])
        values["png16_same"] = bool(same16)
        ok = changed == 0 and same16
        return (not ok, "the same bytes" if ok else f"{changed} pixels of the .daq differ"
                f"{'' if same16 else ', and the 16-bit PNG'} though the stamp matches",
                values)
    spot = spot_of(again, threshold=threshold)
    got = np.array([np.nan if spot["x_um"] is None else spot["x_um"],
                    np.nan if spot["y_um"] is None else spot["y_um"]])
    want = np.array([entry["spot"]["x_um"], entry["spot"]["y_um"]], float)
    sigma = np.array(entry["spread_um"], float)
    d = (got - want) / sigma
    net = float(np.clip(stored.pixels[1:].astype(int) - int(entry["spot"]["threshold"]),
                        0, None).sum())
    limit = int(2 * MOVED_RAYS_FRACTION * n_rays)
    values.update(pixels_allowed=limit, spot_moved_sigma=d.tolist())
    ok = changed <= limit and abs(diff.sum()) <= COUNTS_KEPT * net and \
        bool(np.all(np.abs(d) <= RENDER_SIGMAS))
    return (not ok, f"{changed} pixels differ (at most {limit}: rays moved across pixel "
            f"borders), counts {int(diff.sum()):+d} of {net:.0f}, the spot moved "
            f"({d[0]:+.2f}, {d[1]:+.2f}) sigma (at most {RENDER_SIGMAS:g})", values)


def render_checks(ref: Reference) -> tuple[list[Check], list[str]]:
    """Every image of the set rendered again and compared (module docstring)."""
    renderers: dict = {}
    checks, notes, mode = [], [], None
    for name, entry in ref.images.items():
        again, side, R = rerender(ref, name, renderers)
        if mode is None:
            here = render_stamp(variant=R.variant, tracer=side["tracer"])
            mode = tolerance_mode(ref.data["stamp"], here)
            notes.append(f"renders compared {mode}ly: " + (
                "the set's stamp matches this machine's" if mode == "exact" else
                "the set was rendered elsewhere: " + "; ".join(
                    differences(ref.data["stamp"], here))))
        stored = read_image(os.path.join(ref.folder, entry["file"]))
        png = os.path.join(ref.folder, "images", name + ".png")
        stored16 = read_image(png).pixels if os.path.exists(png) else None
        moved, detail, values = compare(stored, again, stored16, entry, mode=mode,
                                        n_rays=int(side["n_rays"]),
                                        threshold=ref.data["settings"]["threshold"])
        checks.append(Check("render", name, moved, detail, values))
    return checks, notes
