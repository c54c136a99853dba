"""Spot images of the bench: trace each lit source, bin the light into pixels, diffract,
diffuse, expose.

Order of calls: `BenchRenderer(bench, tracer="mitsuba")` loads the optics once; then
`renderer.spot(orientation_deg, range_name, source_id, n_rays=..., seed=...)` -> SpotRender
(the fast centroid of where the light lands, and its irradiance over a region of
interest), and `renderer.image(orientation_deg, range_name, source_ids, ...)` -> an
`Image` (counts after the sensor model) with its sidecar metadata and truth.

A spot's pixels: the tracer's geometric light binned into pixels, then (image renders,
`diffraction=True`, the default) the exit pupil's diffraction (`scenes.diffraction`: a
cached kernel per field point), then the CCD's charge diffusion (`scenes.sensor_model`,
the bench's camera.ccd); the region grows by each one's reach. The fast path
(`pixels=False`) gives the rays' light centroid only. The exposure adds the camera's
fixed pattern (column offsets, pixel response, hot pixels; its own seed) and the
image's noise (the image's seed; shot and read noise each from its own stream, the shot
noise by inversion, so a small change of one pixel's light changes that pixel only).

Light from several lit sources is traced as separate bundles and added (light adds
linearly; no source shadows another, since each bundle starts at its own hole); the
bundles of one image go through the tracer in one call (`trace_bundles`: the same bits as
a call each, at about the cost of one, which is mostly the call's own). Pixels outside every
region of interest hold the dark level, the fixed pattern and read noise only. The
analysis bounds of the image are the sensor's driver bounds (`core.sensors`: TC255P top 1,
left 20, bottom 243, right 343), as a real acquisition's are: a spot whose light reaches
past them is cut, as on a real camera.
"""
from __future__ import annotations

import copy
import json
import platform
from importlib.metadata import version
from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from virtual_bench.core.placements import Placements
from virtual_bench.core.bench import Bench
from virtual_bench.core.frames import rotation_about
from virtual_bench.core.images import Image

from .diffraction import Diffraction, gauss_wavelengths
from .optics import Optics
from .rays import Hole, RadianceMap, source_rays, uniform_radiance
from .reference import centroid_um, trace_reference
from .sensor_model import (FixedPattern, diffuse, diffusion_kernel, digitise, expose,
                           expose_many, mean_electrons, noise_streams, read_noise,
                           shot_noise)

TRACERS = ("mitsuba", "mitsuba-ccd", "reference")  # forward, backward (CCD sensor), numpy
SOURCES = ("model", "uniform")  # the LED + opal + hole render, or a uniformly lit hole
ROI_MARGIN_PX = 3
MAX_RAYS_PER_CALL = 1 << 21  # rays of one tracer call (`trace_bundles`), about 0.5 GB


class OutOfView(ValueError):
    """No light of a source reaches the CCD (a ValueError: the bench's input put it there)."""


@dataclass
class SpotRender:
    """One source's light on the CCD. roi: (top, left, bottom, right) inclusive pixels;
    electrons: (bottom - top + 1, right - left + 1) flux per pixel (relative units),
    diffracted when the renderer diffracts (a pixel may then be slightly negative where
    the rays' noise is: the sensor model counts it as zero); centroid_um: the rays'
    light centroid (geometric: diffraction does not move it)."""

    source_id: int
    orientation_deg: int
    range_name: str
    centroid_um: np.ndarray  # (2,) flux-weighted centroid of the rays' landing points
    flux: float
    n_rays: int
    seed: int
    roi: tuple[int, int, int, int]
    electrons: np.ndarray
    truth: dict = field(default_factory=dict)
    diffraction: dict = field(default_factory=dict)  # the kernel's window, share, shift


def pixel_centroid_um(electrons: np.ndarray, roi, pitch_um: float) -> np.ndarray:
    """Irradiance-weighted centroid (2,) um of electrons (h, w) over roi (top, left,
    bottom, right), pixel centres at (i + 0.5) pitch (SPEC 2.2); no threshold."""
    t, l, b, r = roi
    jj, ii = np.mgrid[t:b + 1, l:r + 1]
    return np.array([((ii + 0.5) * electrons).sum(),
                     ((jj + 0.5) * electrons).sum()]) / electrons.sum() * pitch_um


class BenchRenderer:
    """The bench's camera, roll cage and block, ready to trace (module docstring)."""

    def __init__(self, bench: Bench, *, tracer: str = "mitsuba", variant: str | None = None,
                 source: str = "model", source_spp: int = 256, source_seed: int = 0,
                 sampler: str = "sobol", apparatus=None, placements=None,
                 diffraction: bool = True):
        if tracer not in TRACERS:
            raise ValueError(f"tracer {tracer!r}: expected one of {', '.join(TRACERS)}")
        if source not in SOURCES:
            raise ValueError(f"source {source!r}: expected one of {', '.join(SOURCES)}")
        self.bench, self.tracer, self.sampler = bench, tracer, sampler
        self.optics = Optics.from_bench(bench)
        self.apparatus = apparatus if apparatus is not None else bench.apparatus()
        sb = bench["source_block"]
        self.source_ids = tuple(sb["source_ids"])
        # the set-up's errors per image set (core.placements): the camera's seating, the
        # roll cage's placement per orientation and range, the block's per range
        self.placements = placements if placements is not None else Placements.none()
        placed = self.apparatus.sources_global(offset_xy_mm=sb["offset_xy_mm"])
        self.p_sources_global = np.array([self.placements.sources_global(placed[r], r)
                                          for r in range(2)])  # (2, 4, 3) as placed
        self.hole_radius_mm = sb["hole_small_diameter_mm"] / 2
        self._ccd = None
        self._scenes: dict = {}  # the optics' Mitsuba scene, loaded at the first trace
        # (shared with the copies `with_placements` makes); none for the reference tracer
        self.variant = "numpy-float64"
        if tracer.startswith("mitsuba"):
            from .mitsuba_optics import use_variant  # deferred: Mitsuba is optional
            self.variant = use_variant(variant)
        self.source = {"kind": source, "spp": source_spp, "seed": source_seed}
        ccd, s = bench["camera.ccd"], self.optics.sensor
        self.pattern = FixedPattern.from_ccd(ccd, (s.rows, s.columns))
        self.diffusion = diffusion_kernel(ccd["diffusion_fraction"], ccd["diffusion_length_um"],
                                          s.pitch_um)
        led = bench["source_block.led"]
        self.diffraction = Diffraction(self.optics, *gauss_wavelengths(
            bench.wavelength_nm, led["bandwidth_nm"], led["bandwidth_samples"]),
            cache_key=json.dumps([bench["camera"], bench.wavelength_nm, led["bandwidth_nm"],
                                  led["bandwidth_samples"]], sort_keys=True)) \
            if diffraction else None
        self.radiance: RadianceMap = uniform_radiance
        self._rays: dict = {}  # rays_for_hole's answers: (hole, spp) -> rays
        if source == "model":
            from .source import SourceModel  # deferred: Mitsuba is optional
            self.radiance = SourceModel(bench, variant=variant).radiance_map(
                spp=source_spp, seed=source_seed)
        if tracer == "mitsuba-ccd":
            from .mitsuba_ccd import CCDRenderer  # deferred: Mitsuba is optional
            probe = self._probe_roi_px()
            self._ccd = CCDRenderer(self.optics, roi_px=probe, variant=variant,
                                    sampler="multijitter" if sampler == "sobol" else "independent")

    def _optics_scene(self):
        """The Mitsuba scene of the optics (None for the reference tracer), loaded once:
        a process that only needs the truth (a render-ahead job's) never loads it."""
        if self.tracer.startswith("mitsuba") and "optics" not in self._scenes:
            from .mitsuba_optics import OpticsScene  # deferred: Mitsuba is optional
            self._scenes["optics"] = OpticsScene(self.optics, variant=self.variant)
        return self._scenes.get("optics")

    def with_placements(self, placements) -> "BenchRenderer":
        """The same renderer (its scene, source and kernels shared) with another set-up's
        placements (`core.placements`)."""
        out = copy.copy(self)
        out.placements = placements
        sb = self.bench["source_block"]
        placed = self.apparatus.sources_global(offset_xy_mm=sb["offset_xy_mm"])
        out.p_sources_global = np.array([placements.sources_global(placed[r], r)
                                         for r in range(2)])
        return out

    def _probe_roi_px(self) -> int:
        """Side (px) of the backward renderer's square region: the largest near spot's
        extent plus margins, a multiple of 8."""
        size = 0
        for sid in self.source_ids:
            out = self.trace(self.hole(0, "near", sid), n_rays=4096, seed=1)
            ij = out["image_um"][out["ok"]] / self.optics.sensor.pitch_um
            size = max(size, float(np.ptp(ij, axis=0).max()))
        return int(8 * np.ceil((size + 2 * ROI_MARGIN_PX + 4) / 8))

    def hole(self, orientation_deg: int, range_name: str, source_id: int, *,
             shift_global_mm=(0.0, 0.0, 0.0)) -> Hole:
        """The exit disk of source_id at range_name, in the optics frame of the camera in
        orientation_deg; shift_global_mm moves the source (e.g. on a micrometer stage)."""
        k, r, s = self._index(orientation_deg, range_name, source_id)
        T = self.placements.T_global_mount(self.apparatus, k, r)
        th = (self.bench["source_block"]["rotation_mrad"]
              + self.placements.block_rotation_mrad(r)) * 1e-3
        R_global_block = rotation_about([0.0, 0.0, 1.0], th) @ np.diag([1.0, 1.0, -1.0])
        p_global = self.p_sources_global[r, s] + np.asarray(shift_global_mm, float)
        return Hole.for_source(self.optics, T.inverse().apply(p_global), T.R.T @ R_global_block,
                               self.hole_radius_mm)

    def data_sources_mount(self) -> np.ndarray:
        """(32, 3) mount mm of every source's hole in every orientation and range (the
        calibration's data), in the order ranges, orientations, sources."""
        return np.array([self.optics.lens_mount_mm + self.hole(o, r, sid).centre
                         for r in RANGE_NAMES for o in ORIENTATIONS_DEG
                         for sid in self.source_ids])

    def _index(self, orientation_deg, range_name, source_id):
        if orientation_deg not in ORIENTATIONS_DEG:
            raise ValueError(f"orientation {orientation_deg!r}: expected one of "
                             f"{', '.join(map(str, ORIENTATIONS_DEG))}")
        if range_name not in RANGE_NAMES:
            raise ValueError(f"range {range_name!r}: expected one of {', '.join(RANGE_NAMES)}")
        if source_id not in self.source_ids:
            raise ValueError(f"source {source_id!r}: expected one of "
                             f"{', '.join(map(str, self.source_ids))}")
        return (ORIENTATIONS_DEG.index(orientation_deg), RANGE_NAMES.index(range_name),
                self.source_ids.index(source_id))

    def trace(self, hole: Hole, *, n_rays: int, seed: int,
              radiance: RadianceMap | None = None) -> dict:
        """Landing points and flux of one bundle (see scenes.reference for the dict);
        radiance defaults to the renderer's (the source model's map, or uniform)."""
        return self.trace_bundles([hole], n_rays=[n_rays], seeds=[seed], radiance=radiance)[0]

    def trace_bundles(self, holes, *, n_rays, seeds, radiance: RadianceMap | None = None
                      ) -> list[dict]:
        """`trace` of each hole (n_rays[i] rays, seeds[i]) in one call of the Mitsuba
        tracer (one per MAX_RAYS_PER_CALL rays): the same landing points, bit for bit, as
        one call each (every ray is traced on its own; tests/test_render_batches.py), at
        the cost of about one call (its overhead, not its rays, dominates a spot's
        trace). The numpy tracer traces each bundle on its own."""
        jobs = list(zip(holes, [int(n) for n in n_rays], [int(s) for s in seeds], strict=True))
        scene = self._optics_scene()
        outs = []
        for group in _calls(jobs):  # each group's rays made, traced and checked together
            bundles = [source_rays(self.optics, h, radiance or self.radiance, n_rays=n,
                                   seed=s, sampler=self.sampler) for h, n, s in group]
            if scene is None:
                found = [trace_reference(self.optics, rays) for rays in bundles]
            else:
                both = scene.trace({k: np.concatenate([rays[k] for rays in bundles])
                                    for k in ("o", "d", "w")})
                ends = np.cumsum([len(rays["w"]) for rays in bundles])[:-1]
                found = [dict(zip(both, parts)) for parts in
                         zip(*(np.split(v, ends) for v in both.values()))]
            for rays, out in zip(bundles, found):
                rim = rays["r_entrance"][out["ok"]]
                if rim.size and np.sum(rim > 0.97) > 1e-4 * rim.size:
                    raise RuntimeError("rays from the rim of the entrance disk reach the CCD: "
                                       "scenes.rays.entrance_disk_mm is too small for this "
                                       "bench")
            outs += found
        return outs

    def spot(self, orientation_deg: int, range_name: str, source_id: int, *, n_rays: int,
             seed: int, radiance: RadianceMap | None = None, pixels: bool = True,
             shift_global_mm=(0.0, 0.0, 0.0)) -> SpotRender:
        """Trace one source; with pixels, bin its light over a region of interest."""
        return self.spots(orientation_deg, range_name, [source_id], n_rays=n_rays,
                          seeds=[seed], radiance=radiance, pixels=pixels,
                          shift_global_mm=shift_global_mm)[0]

    def spots(self, orientation_deg: int, range_name: str, source_ids, *, n_rays: int,
              seeds, radiance: RadianceMap | None = None, pixels: bool = True,
              shift_global_mm=(0.0, 0.0, 0.0)) -> list[SpotRender]:
        """`spot` of each source (seeds[i] its seed), traced in one call (`trace_bundles`)."""
        holes = [self.hole(orientation_deg, range_name, sid, shift_global_mm=shift_global_mm)
                 for sid in source_ids]
        sps = self.spots_of_holes(holes, n_rays=[n_rays] * len(holes), seeds=seeds,
                                  radiance=radiance, pixels=pixels)
        T = self.placements.T_global_mount(self.apparatus, ORIENTATIONS_DEG.index(
            orientation_deg), RANGE_NAMES.index(range_name))
        for sid, sp in zip(source_ids, sps):
            sp.source_id, sp.orientation_deg, sp.range_name = sid, orientation_deg, range_name
            sp.truth["p_source_global_mm"] = T.apply(np.array(sp.truth["p_source_mount_mm"])
                                                     ).tolist()
        return sps

    def spot_of_hole(self, hole: Hole, *, n_rays: int, seed: int,
                     radiance: RadianceMap | None = None, pixels: bool = True) -> SpotRender:
        """Trace a source at any hole (optics frame), e.g. on a Freiburg station."""
        return self.spots_of_holes([hole], n_rays=[n_rays], seeds=[seed], radiance=radiance,
                                   pixels=pixels)[0]

    def spots_of_holes(self, holes, *, n_rays, seeds, radiance: RadianceMap | None = None,
                       pixels: bool = True) -> list[SpotRender]:
        """`spot_of_hole` of each hole (n_rays[i] rays, seeds[i]): the forward tracer's
        bundles traced in one call (`trace_bundles`), the CCD sensor's one by one."""
        if self._ccd is not None:
            found = []
            for h, n, s in zip(holes, n_rays, seeds, strict=True):
                c, roi, e = self._backward(h, n, s, radiance)
                found.append((c, float(e.sum()) * (self.optics.sensor.pitch_um * 1e-3) ** 2,
                              roi, e))
        else:
            found = []
            for group in _calls(list(zip(holes, n_rays, seeds))):  # binned call by call
                hs, ns, ss = zip(*group)
                for out in self.trace_bundles(hs, n_rays=ns, seeds=ss, radiance=radiance):
                    roi, e = self._bin(out) if pixels else ((0, 0, 0, 0), np.zeros((0, 0)))
                    found.append((centroid_um(out), float(out["w"].sum()), roi, e))
        return [self._spot_render(h, int(n), int(s), radiance, pixels, *f)
                for h, n, s, f in zip(holes, n_rays, seeds, found)]

    def _spot_render(self, hole: Hole, n_rays: int, seed: int, radiance, pixels: bool,
                     c, flux: float, roi, e) -> SpotRender:
        """The SpotRender of one traced hole: its pixels (when asked, or the CCD
        sensor's) diffracted and diffused, and its truth."""
        info = {}
        if pixels or self._ccd is not None:
            if self.diffraction is not None:
                roi, e, info = self._diffract(hole, radiance or self.radiance, roi, e)
            roi, e = self._padded(roi, e, (self.diffusion.shape[0] - 1) // 2)
            e = diffuse(e, self.diffusion)
        p_mount = self.optics.lens_mount_mm + hole.centre
        truth = {"p_source_mount_mm": p_mount.tolist(),
                 "bearing_from_lens_centre_mount": (hole.centre / np.linalg.norm(hole.centre)
                                                    ).tolist()}
        sp = SpotRender(0, 0, "", c, flux, n_rays, seed, roi, e, truth)
        sp.diffraction = info
        return sp

    def _padded(self, roi, e, pad_px: int):
        """roi grown by pad_px on each side (inside the sensor, row 0 excluded) and e
        embedded in it."""
        s = self.optics.sensor
        t, l, b, r = roi
        T, L = max(t - pad_px, 1), max(l - pad_px, 0)
        B, R = min(b + pad_px, s.rows - 1), min(r + pad_px, s.columns - 1)
        out = np.zeros((B - T + 1, R - L + 1))
        out[t - T:t - T + e.shape[0], l - L:l - L + e.shape[1]] = e
        return (T, L, B, R), out

    def _diffract(self, hole, radiance, roi, e):
        """The geometric pixels e over roi, diffracted (scenes.diffraction): the region
        grown by the kernel's wings, the correction added (scaled by the spot's light in
        the region). Where the rays' noise leaves a pixel darker than diffraction takes
        from it, it goes a little below zero (the sensor model counts it as zero)."""
        roi, e = self._padded(roi, e, self.diffraction.reach_px(hole))
        corr = self.diffraction.correction(hole, radiance, roi)
        return roi, e + e.sum() * corr, dict(self.diffraction.last_info)

    def _backward(self, hole, n_rays, seed, radiance):
        """The CCD sensor's render: roi placed on a 4096-ray forward probe, spp =
        n_rays / roi pixels, rounded to a power of 4 (multijitter's
        counts are squares); the centroid is the irradiance-weighted pixel centroid."""
        probe = centroid_um(self.trace(hole, n_rays=4096, seed=seed, radiance=radiance))
        roi = self._ccd.roi_at(probe)
        spp = 4 ** max(0, int(round(np.log(max(n_rays / self._ccd.roi_px ** 2, 1)) / np.log(4))))
        e = self._ccd.render(hole, radiance or self.radiance, roi=roi, spp=spp, seed=seed)
        if e.sum() <= 0:
            raise RuntimeError("the backward render holds no light: is the source in view?")
        edge = max(e[0].max(), e[-1].max(), e[:, 0].max(), e[:, -1].max())
        if edge > 1e-3 * e.max():
            raise RuntimeError(f"light reaches the edge of the {self._ccd.roi_px} px region "
                               "of interest: the spot is larger than the probe found")
        return pixel_centroid_um(e, roi, self.optics.sensor.pitch_um), roi, e

    def rays_for_spp(self, orientation_deg: int, range_name: str, source_id: int,
                     spp: int) -> int:
        """The power of two of rays that gives about spp rays per pixel of the source's
        region of interest (measured with a 4096-ray bundle)."""
        return self.rays_for_hole(self.hole(orientation_deg, range_name, source_id), spp)

    def rays_for_hole(self, hole: Hole, spp: int) -> int:
        """The same for a source at any hole (e.g. a Freiburg station)."""
        return self.rays_for_holes([hole], spp)[0]

    def rays_for_holes(self, holes, spp: int) -> list[int]:
        """`rays_for_hole` of each hole, the probes not made before traced in one call."""
        if spp < 1:
            raise ValueError(f"spp must be >= 1, got {spp}")
        keys = [(np.concatenate([h.centre, h.ex, h.ey, h.n, [h.radius_mm]]).tobytes(),
                 int(spp)) for h in holes]
        new = {k: h for k, h in zip(keys, holes) if k not in self._rays}
        # the same probe of the same hole: the same answer
        outs = self.trace_bundles(list(new.values()), n_rays=[4096] * len(new),
                                  seeds=[12345] * len(new)) if new else []
        for k, out in zip(new, outs):
            n = max(self._bin(out)[1].size * spp, 4096)  # the geometric region's pixels
            self._rays[k] = 1 << int(np.ceil(np.log2(n)))
        return [self._rays[k] for k in keys]

    def _bin(self, out) -> tuple[tuple[int, int, int, int], np.ndarray]:
        """(roi (top, left, bottom, right), the rays' light binned on it); OutOfView when
        no ray reaches the CCD."""
        sensor = self.optics.sensor
        ok = out["ok"]
        if not np.any(ok):
            raise OutOfView("a source's light misses the CCD: the bench's placements or error "
                            "sizes have moved it out of the camera's view (the images taken "
                            "before it are kept)")
        ij = np.floor(out["image_um"][ok] / sensor.pitch_um).astype(int)  # (n, 2) column, row
        lo, hi = ij.min(axis=0) - ROI_MARGIN_PX, ij.max(axis=0) + ROI_MARGIN_PX
        left, top = max(lo[0], 0), max(lo[1], 1)
        right, bottom = min(hi[0], sensor.columns - 1), min(hi[1], sensor.rows - 1)
        e = np.zeros((bottom - top + 1, right - left + 1))
        inside = (ij[:, 0] >= left) & (ij[:, 0] <= right) & (ij[:, 1] >= top) & (ij[:, 1] <= bottom)
        np.add.at(e, (ij[inside, 1] - top, ij[inside, 0] - left), out["w"][ok][inside])
        return (int(top), int(left), int(bottom), int(right)), e

    def image(self, orientation_deg: int, range_name: str, source_ids, *, n_rays: int,
              seed: int, radiance: RadianceMap | None = None,
              shift_global_mm=(0.0, 0.0, 0.0),
              exposure_scale: float | None = None) -> tuple[Image, list]:
        """The counts image with source_ids lit, and the SpotRender of each source.

        The seed draws every source's rays (seed + its index) and the sensor noise.
        exposure_scale: electrons per unit of the rendered light (the flash), recorded in
        the sidecar's exposure; default: the auto-exposure's (the brightest pixel gets
        the bench's peak_electrons). A render made again with the recorded scale differs
        from the first only where its light does: the auto-exposure follows the
        brightest pixel, which one ray moved across a pixel border changes."""
        ids = list(source_ids)
        if not ids:
            raise ValueError("no source is lit: expected one or more source ids")
        spots = self.spots(orientation_deg, range_name, ids, n_rays=n_rays,
                           seeds=[seed + 7919 * i for i in range(len(ids))],
                           radiance=radiance, shift_global_mm=shift_global_mm)
        sensor = self.optics.sensor
        full, bounds = self.full_frame(spots)
        exp = self.bench["exposure"]
        # one exposure's noise (sensor_model: shot and read noise from their own streams),
        # digitised by the camera's ADC and by a 16-bit ADC of the same range
        shot_rng, read_rng = noise_streams(np.random.default_rng([seed, 1]))
        mean, scale = mean_electrons(full, exp, scale=exposure_scale, pattern=self.pattern)
        shot, read_e = shot_noise(mean, shot_rng), read_noise(exp, mean.shape, read_rng)
        counts, saturated = digitise(shot, read_e, exp, pattern=self.pattern)
        top = 2 ** exp["bits"] - 1
        twin = dict(exp, bits=16, gain_electrons_per_count=exp["gain_electrons_per_count"]
                    * top / 65535, dark_counts=exp["dark_counts"] * 65535 / top)
        counts16, _ = digitise(shot, read_e, twin, pattern=self.pattern,
                               counts_scale=65535 / top)
        meta = self.sidecar(orientation_deg, range_name, spots, n_rays=n_rays, seed=seed)
        meta["exposure"] = {"scale": scale, "saturated_pixels": saturated,
                            "peak_electrons": float(mean.max())}
        meta["png16"] = {"gain_electrons_per_count": twin["gain_electrons_per_count"],
                         "dark_counts": twin["dark_counts"]}
        img = Image(counts, pitch_um=sensor.pitch_um, bounds=bounds, metadata=meta,
                    pixels16=counts16,
                    name=f"o{orientation_deg:03d}_{range_name}_s{'-'.join(map(str, ids))}")
        return img, spots

    def expose(self, full: np.ndarray, *, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """Counts of the whole sensor's electrons (rows, columns) by the bench's exposure
        and this camera's fixed pattern (scenes.sensor_model.expose)."""
        return expose(full, self.bench["exposure"], rng=rng, pattern=self.pattern)

    def expose_many(self, full: np.ndarray, *, rngs) -> list:
        """[`expose` with each generator of rngs] (scenes.sensor_model.expose_many)."""
        return expose_many(full, self.bench["exposure"], rngs=rngs, pattern=self.pattern)

    def full_frame(self, spots) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        """The whole sensor's electrons (rows, columns) holding the spots' light, and the
        analysis bounds (top, left, bottom, right): the sensor's driver bounds."""
        sensor = self.optics.sensor
        full = np.zeros((sensor.rows, sensor.columns))
        for s in spots:
            t, l, b, r = s.roi
            full[t:b + 1, l:r + 1] += s.electrons
        return full, sensor.driver_bounds

    def sidecar(self, orientation_deg, range_name, spots, *, n_rays, seed) -> dict:
        """Everything needed to reproduce an image: bench, pose, sources, seed, rays,
        variant, software versions, and the truth of each source."""
        return {"bench": self.bench.to_dict(), "orientation_deg": orientation_deg,
                "range": range_name, "sources": [s.source_id for s in spots], "seed": seed,
                "n_rays": n_rays, "tracer": self.tracer, "variant": self.variant,
                "sampler": self.sampler,
                "source_model": self.source,
                "versions": software_versions(),
                "diffraction": self.diffraction is not None,
                "ccd": self.bench["camera.ccd"],
                "spots": [{"source_id": s.source_id, "centroid_um": s.centroid_um.tolist(),
                           "roi": list(s.roi), "flux": s.flux, "diffraction": s.diffraction,
                           **s.truth} for s in spots]}


def _calls(jobs: list) -> list[list]:
    """jobs (hole, n_rays, seed) in consecutive groups of at most MAX_RAYS_PER_CALL rays (a
    bigger bundle alone): the calls of `BenchRenderer.trace_bundles`, whose memory grows
    with their rays."""
    groups, size = [], MAX_RAYS_PER_CALL
    for job in jobs:
        if size + job[1] > MAX_RAYS_PER_CALL:
            groups.append([])
            size = 0
        groups[-1].append(job)
        size += job[1]
    return groups


def software_versions() -> dict:
    """Versions of the software that made a render."""
    out = {"python": platform.python_version(), "numpy": np.__version__}
    for mod in ("mitsuba", "drjit", "scipy"):
        try:
            out[mod] = __import__(mod).__version__
        except Exception:  # not installed: recorded as such
            out[mod] = None
    try:
        out["bcam-lab"] = version("bcam-lab")
    except Exception:
        out["bcam-lab"] = None
    return out
