"""The simulated BCAM: the camera adapter backed by the Mitsuba renders of `scenes`.

Order of calls: `SimulatedCamera(bench, seed=..., spp=...)` loads the scene once;
`take_image(shot=..., ...)` renders the lit sources and applies the sensor model. Every
image's seed is derived from the camera's seed, the shot's name (its identity in the
plan) and its pose, never from how many images the camera has taken, so that the same
shot gives the same image in any process (a resumed session is the session it resumes);
the seed is recorded in its metadata with the truth.
"""
from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from scenes.render import BenchRenderer
from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from virtual_bench.core.bench import Bench
from virtual_bench.core.images import Image
from virtual_bench.core.placements import Placements

from .adapter import CameraAdapter, check_shot


class SimulatedCamera(CameraAdapter):
    """A virtual BCAM on the virtual bench (see the module docstring).

    spp: rays per pixel of a spot's region of interest, the same rays for every spot of a
    range (`range_rays`; n_rays, when given, fixes the rays per source instead). tracer,
    source: as for scenes.render.BenchRenderer. apparatus: where the roll cage's balls truly
    are (default: the bench's); placements: the set-up's errors per image set
    (`core.placements`, default none); stage_scale: the micrometer stage's true travel per
    nominal mm (its scale error). base: a renderer of the same bench, tracer, source,
    apparatus and diffraction (e.g. another set-up's camera's) whose scene, source and
    kernels this one shares, placed with placements (its own construction arguments are then
    not used)."""

    def __init__(self, bench: Bench, *, seed: int, spp: int = 64, n_rays: int | None = None,
                 tracer: str = "mitsuba", source: str = "model", variant: str | None = None,
                 apparatus=None, placements=None, stage_scale: float = 1.0,
                 diffraction: bool = True, base: BenchRenderer | None = None):
        self.bench, self.seed, self.spp, self.n_rays = bench, int(seed), int(spp), n_rays
        self.stage_scale = float(stage_scale)  # true stage travel per nominal mm
        self._range_rays: dict[str, int] = {}  # range_rays' answers
        if base is not None:  # its scene, source and kernels shared, with our placements
            self.renderer = base.with_placements(placements if placements is not None
                                                 else Placements.none())
        else:
            self.renderer = BenchRenderer(bench, tracer=tracer, variant=variant,
                                          source=source, apparatus=apparatus,
                                          placements=placements, diffraction=diffraction)

    def describe(self) -> dict:
        s = self.renderer.optics.sensor
        return {"kind": "simulated", "id": self.bench["camera"]["id"], "sensor": s.name,
                "pitch_um": s.pitch_um, "tracer": self.renderer.tracer,
                "variant": self.renderer.variant, "seed": self.seed, "spp": self.spp,
                "bench": self.bench["name"] if "name" in self.bench.data else None}

    def image_seed(self, shot: str, orientation_deg: int, range_name: str, source_ids,
                   stage_mm=(0.0, 0.0)) -> int:
        """The seed of one image: a function of the camera's seed, the shot's name and the
        image's pose only (no count of earlier images)."""
        name = hashlib.sha256(check_shot(shot).encode("ascii")).digest()
        ss = np.random.SeedSequence([self.seed, *np.frombuffer(name[:16], np.uint32),
                                     int(orientation_deg), RANGE_NAMES.index(range_name),
                                     *map(int, source_ids),
                                     *(int(round(v * 1e4)) & 0xFFFFFFFF for v in stage_mm)])
        return int(ss.generate_state(1)[0] & 0x7FFFFFFF)

    def shot_rays(self, *, shot: str, orientation_deg: int, range_name: str,
                  source_ids: Sequence[int], stage_mm=(0.0, 0.0)) -> tuple[int, int]:
        """(seed, rays per source) of the shot's image: its i-th source's rays are drawn
        with seed + 7919 i (`scenes.render.BenchRenderer.image`). Another renderer given
        the same rays (the same sampler's points) makes render noise that the two
        share (`lab.budget`'s flat mirrors' reference)."""
        ids = tuple(int(i) for i in source_ids)
        seed = self.image_seed(shot, orientation_deg, range_name, ids,
                               tuple(float(v) for v in stage_mm))
        return seed, int(self.n_rays or self.range_rays(range_name))

    def range_rays(self, range_name: str) -> int:
        """The rays per source of every image at range_name: the upper median over the
        block's sources at the four orientations of the power of two that gives about spp
        rays a pixel of its region (`scenes.render.BenchRenderer.rays_for_holes`). At 16
        rays a pixel the renders' own noise is most of a spot's noise, and it goes as
        1 / sqrt(rays): per spot, regions a few per cent apart either side of a power of
        two were rendered with 2x the rays of their neighbours, and the straight tracks
        (the first source's) misstated the other spots' noise (the ideal bench's near
        range: 3 of its 16 data spots at half the rays, 1.25x the others' scatter)."""
        if range_name not in self._range_rays:
            holes = [self.renderer.hole(o, range_name, int(i)) for o in ORIENTATIONS_DEG
                     for i in self.bench["source_block"]["source_ids"]]
            ns = sorted(self.renderer.rays_for_holes(holes, self.spp))
            self._range_rays[range_name] = int(ns[len(ns) // 2])
        return self._range_rays[range_name]

    def take_image(self, *, shot: str, orientation_deg: int, range_name: str,
                   source_ids: Sequence[int], stage_mm=(0.0, 0.0)) -> Image:
        ids = tuple(int(i) for i in source_ids)
        stage = tuple(float(v) for v in stage_mm)
        seed, n = self.shot_rays(shot=shot, orientation_deg=orientation_deg,
                                 range_name=range_name, source_ids=ids, stage_mm=stage)
        img, _ = self.renderer.image(orientation_deg, range_name, ids, n_rays=n, seed=seed,
                                     shift_global_mm=(*(np.array(stage) * self.stage_scale), 0.0))
        img.metadata.update({"camera": self.describe(), "shot_name": shot, "spp": self.spp,
                             "stage_mm": list(stage)})
        return img
