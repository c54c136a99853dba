"""One source of the block as the note builds it, rendered by Mitsuba: the radiance map.

Order of calls: `SourceModel(bench)` builds the scene of one hole once: the LED die (an
875 nm area emitter, offset, tilted and with a radiance gradient as the bench says),
the 8 conical holes of the block's face (the walls; the other seven holes unlit; the
flat face between them, which no light reaches, is not modelled), the opal glass (a thin
diffuser that transmits `opal_transmittance` and reflects `opal_reflectance` of the light
(`opal_bsdf`), across the hole's large end), the conical hole in
the aluminium face (`roughconductor`, Al at 875 nm, so the walls' reflections are
rendered); `model.radiance_map(view_block, spp=..., seed=...)` renders, with Mitsuba's
`path` integrator and an orthographic sensor looking back along the camera's direction,
the radiance leaving the hole's 2 mm exit -> `RadianceMap`, which `scenes.rays` uses to
weight the rays it sends to the camera.

Why two stages: the camera's 3 mm entrance subtends ~2.5 mrad at 1.2 m, over which the
light leaving the hole does not change; the map is the whole of what the camera sees of
the source. Frame: block coordinates, the hole's exit centre at the origin, +z the
face normal towards the camera, x and y the block's.
"""
from __future__ import annotations

import os
import shutil
import tempfile

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from virtual_bench.core.bench import Bench

from .meshes import oriented_mesh, write_ply
from .mitsuba_optics import use_variant
from .rays import RadianceMap

#: Aluminium at 875 nm (complex index n + i k, Rakic 1998).
AL_ETA, AL_K = 2.80, 8.45
#: Angles the map of a centred LED is averaged over.
RING_ANGLES = 256
#: principledthin's roughness that makes its Disney diffuse lobe reflect as named.
ROUGHNESS = 0.4


def _cone_mesh(r_small, r_large, depth, sectors=256, rings=24):
    """The hole's wall: a truncated cone from z = 0 (r_small) to z = -depth (r_large),
    normals facing the axis (the light inside the hole)."""
    z = np.linspace(0.0, -depth, rings + 1)
    r = r_small + (r_large - r_small) * (-z / depth)
    ph = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
    v = np.stack([(r[:, None] * np.cos(ph)).ravel(), (r[:, None] * np.sin(ph)).ravel(),
                  np.repeat(z, sectors)], 1)
    slope = (r_large - r_small) / depth
    n = np.stack([-np.cos(ph), -np.sin(ph), np.full(sectors, -slope)], 1)
    n = np.tile(n / np.linalg.norm(n, axis=1, keepdims=True), (rings + 1, 1))
    idx = np.arange(len(v)).reshape(rings + 1, sectors)
    nxt = np.roll(idx, -1, axis=1)
    f = np.concatenate([np.stack([idx[:-1], idx[1:], nxt[:-1]], -1).reshape(-1, 3),
                        np.stack([nxt[:-1], idx[1:], nxt[1:]], -1).reshape(-1, 3)])
    return oriented_mesh(v, f, n)


class SourceModel:
    """The LED, opal glass and hole of one source (module docstring)."""

    def __init__(self, bench: Bench, *, variant: str | None = None, resolution: int = 48):
        self.variant = use_variant(variant)
        self.sb, self.led = bench["source_block"], bench["source_block.led"]
        self.r_exit = self.sb["hole_small_diameter_mm"] / 2
        self.resolution = resolution

    def _other_holes_mm(self) -> list:
        """Block x, y (mm) of the other seven holes relative to the lit (first) source:
        the inner rectangle's three others and the outer rectangle's four corners."""
        xy = np.array(self.sb["sources_xy_global_mm"])
        c, half = xy.mean(axis=0), np.abs(xy - xy.mean(axis=0)).mean(axis=0)
        out = np.asarray(self.sb["outer_sources_xy_offset_mm"])
        outer = [c + sx * (half + out) * [1, 0] + sy * (half + out) * [0, 1]
                 for sx in (-1, 1) for sy in (-1, 1)]
        return [tuple(p - xy[0]) for p in [*xy[1:], *outer]]

    def is_trivial(self) -> bool:
        """True when the LED is centred, untilted and uniform: the map is then symmetric
        about the hole's axis (not uniform: the opal is brighter in front of the die)."""
        led = self.led
        return not any([*led["offset_mm"], *led["tilt_mrad"], *led["radiance_gradient"]])

    def _scene(self, view_block: np.ndarray, spp: int, seed: int):
        T = mi.ScalarTransform4f
        sb, led = self.sb, self.led
        r2, depth = sb["hole_large_diameter_mm"] / 2, sb["hole_depth_mm"]
        folder = tempfile.mkdtemp(prefix="bcam-source-")
        wall = os.path.join(folder, "wall.ply")
        write_ply(_cone_mesh(self.r_exit, r2, depth), wall)
        others = {}  # the block's other seven holes, unlit, their walls rough aluminium too
        for k, (dx, dy) in enumerate(self._other_holes_mm()):
            path = os.path.join(folder, f"hole{k}.ply")
            write_ply(_cone_mesh(self.r_exit, r2, depth).translated([dx, dy, 0.0]), path)
            others[f"hole{k}"] = path
        half = led["die_size_mm"] / 2
        tx, ty = (np.degrees(t * 1e-3) for t in led["tilt_mrad"])
        die = (T().translate([*led["offset_mm"], -depth - led["distance_behind_opal_mm"]])
               @ T().rotate([1, 0, 0], tx) @ T().rotate([0, 1, 0], ty) @ T().scale([half, half, 1]))
        gx, gy = led["radiance_gradient"]
        uv = np.linspace(-1, 1, 16) * half
        tex = np.clip(1 + gx * uv[None, :] + gy * uv[:, None], 0, None)  # (16, 16) [v, u]
        s = 1.1 * self.r_exit
        view = np.asarray(view_block, float) / np.linalg.norm(view_block)
        up = [0.0, 1.0, 0.0] if abs(view[1]) < 0.9 else [1.0, 0.0, 0.0]
        d = {"type": "scene", "integrator": {"type": "path", "max_depth": 16, "rr_depth": 1000},
             "sensor": {"type": "orthographic",
                        "to_world": T().look_at(origin=(5 * view).tolist(), target=[0, 0, 0],
                                                up=up) @ T().scale([s, s, 1]),
                        "film": {"type": "hdrfilm", "width": self.resolution,
                                 "height": self.resolution, "rfilter": {"type": "box"},
                                 "pixel_format": "luminance"},
                        "sampler": {"type": "multijitter", "sample_count": spp, "seed": seed}},
             "wall": {"type": "ply", "filename": wall,
                      "bsdf": {"type": "roughconductor", "alpha": 0.25,
                               "eta": AL_ETA, "k": AL_K}},
             "opal": {"type": "disk", "to_world": T().translate([0, 0, -depth])
                      @ T().scale([r2 * 1.05, r2 * 1.05, 1]),
                      "bsdf": opal_bsdf(led["opal_transmittance"], led["opal_reflectance"])},
             "die": {"type": "rectangle", "to_world": die,
                     "emitter": {"type": "area", "radiance": {
                         "type": "bitmap", "data": mi.TensorXf(tex[..., None].astype(np.float32)),
                         "raw": True, "filter_type": "bilinear"}}}}
        for name, path in others.items():
            d[name] = {"type": "ply", "filename": path, "bsdf": d["wall"]["bsdf"]}
        try:
            return mi.load_dict(d), s, dr
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def render_map(self, view_block=(0.0, 0.0, 1.0), *, spp: int = 256, seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The radiance (res, res) seen from view_block (a direction in block axes towards
        the camera) and the block x, y (res,) mm of its pixel centres (y decreasing)."""
        scene, s, _ = self._scene(np.asarray(view_block, float), spp, seed)
        img = np.asarray(mi.render(scene, seed=seed), dtype=float)[:, :, 0]
        n = self.resolution
        c = ((np.arange(n) + 0.5) / n * 2 - 1) * s
        return img, c

    def radiance_map(self, view_block=(0.0, 0.0, 1.0), *, spp: int = 256, seed: int = 0
                     ) -> RadianceMap:
        """The rendered map as a function of block x, y (mm), normalised to mean 1 over
        the exit disk, 0 outside it. The view is taken as the block normal's direction
        for x, y (the camera is within ~10 mrad of it). For a centred, untilted, uniform
        LED (`is_trivial`) the map is its own average over angle, a function of the
        radius alone: symmetric exactly, so its light's centroid is the hole's centre (a
        Monte Carlo map moved every spot by a common ~0.01 um), its radial fall-off the
        render's, with the noise averaged over RING_ANGLES angles."""
        img, c = self.render_map(view_block, spp=spp, seed=seed)
        xx, yy = np.meshgrid(c, c[::-1])
        inside = np.hypot(xx, yy) <= self.r_exit
        mean = img[inside].mean()
        if not mean > 0:
            raise RuntimeError("the source model renders no light through the hole: check "
                               "source_block.led (offset, tilt) against the hole's size")
        interp = RegularGridInterpolator((c, c), (img[::-1] / mean).T, bounds_error=False,
                                         fill_value=0.0)
        if not self.is_trivial():
            return lambda x, y: interp(np.stack([np.asarray(x), np.asarray(y)], -1))
        r = np.linspace(0.0, c[-1], 4 * self.resolution)
        phi = np.linspace(0, 2 * np.pi, RING_ANGLES, endpoint=False)
        ring = interp(np.stack([r[:, None] * np.cos(phi), r[:, None] * np.sin(phi)], -1))
        profile = ring.mean(axis=1)  # (len(r),)
        return lambda x, y: np.interp(np.hypot(np.asarray(x), np.asarray(y)), r, profile,
                                      right=0.0)


def opal_bsdf(transmittance: float, reflectance: float = 0.0) -> dict:
    """Mitsuba's principledthin as a diffuser that transmits `transmittance` and reflects
    `reflectance` of the light, both diffusely (its diff_trans, from 0 to 2, gives the
    transmitted share of base_color's diffuse energy: diff_trans = 1, as this lab had
    it, rendered an opal of 0.4 as 0.20 transmitted and 0.21 reflected). Its diffuse lobe
    is Disney's, not Lambert's: at ROUGHNESS its reflectance under a broad lamp is the
    named one to 0.5 % (at roughness 1, 3 % more; measured in tests/test_source.py)."""
    total = transmittance + reflectance
    if not 0 < total <= 1:
        raise ValueError(f"opal: transmittance {transmittance} + reflectance {reflectance}: "
                         "expected a sum in (0, 1]")
    return {"type": "principledthin", "diff_trans": 2.0 * transmittance / total,
            "spec_trans": 0.0, "base_color": {"type": "rgb", "value": [total] * 3},
            "roughness": ROUGHNESS, "eta": 1.5}
