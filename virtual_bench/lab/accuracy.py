"""The accuracy tests: Freiburg's (note 5.2), on a calibrated virtual camera.

Order of calls: `freiburg_setups()` -> the two setups (sources placed in the camera's
mount frame, relative to its true pivot); `observe(renderer, setup, ...)` renders every
source of a setup and measures its spot (the mean of `images` exposures, as the note
averaged ~16); `mechanical(obs, balls_mount, errors, rng)` gives the sources as
Freiburg's metrology had them (each source's position error against its mechanical
reference, the mount's measurement in situ: `FreiburgErrors`); `evaluate(camera, obs)`
-> the sagitta angles (between a nearer and a farther source) and absolute bearings of
the calibrated camera against the mechanical ones: the directions from the camera's
calibrated pivot to the mechanical source positions (the note's definition), and the
relative error per station (about the station's mean: the 16 m test's "moving
sources"). `predicted(camera, covariance, obs, spot_sigma_um, errors=...)` propagates the
constants' covariance, the spot noise and Freiburg's own errors into the RMS figures these
tests should show. A new accuracy test is a new setup here.

4.4 m setup: middle station at 2.2 m in 3 positions, its source turned on a 6 mm circle
in 12 steps (36 sagittas, the note had 34), far station at 4.4 m. 16 m setup: stations at
4.15, 6.55 and 16.34 m (EI's view) and 12.19 m (EO's view of EE), each source at 4
transverse positions; sagittas between the nearer stations and the far one.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from virtual_bench.core.camera import Camera
from virtual_bench.core.frames import mount_frame
from virtual_bench.core.images import Image
from virtual_bench.core.spots import find_spots

from scenes.rays import Hole
from scenes.render import BenchRenderer

from .measure import THRESHOLD

SETUP_NAMES = ("freiburg_4m", "freiburg_16m")


@dataclass(frozen=True)
class BearingErrors:
    """One calibrated camera's errors in one setup: RMS over both axes of the sagittas
    and of the absolute bearings (urad), their counts, each error (n, 2) urad, the
    source ranges (m), and per station (sources at one range, 2 or more) the RMS of its
    absolute errors about the station's mean."""

    sagitta_rms_urad: float
    absolute_rms_urad: float
    n_sagittas: int
    n_bearings: int
    sagitta_errors_urad: list
    absolute_errors_urad: list
    ranges_m: list
    station_rms_urad: list = field(default_factory=list)  # [[range m, rms urad], ...]

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PredictedErrors:
    """The RMS errors (urad) a covariance and a spot noise predict, to first order."""

    sagitta_rms_urad: float
    absolute_rms_urad: float

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class AccuracyTest:
    """One setup of the accuracy tests: each method's errors and what its covariance
    predicts. `to_json` is the record constants.json and the report keep."""

    setup: str
    methods: dict  # method name -> BearingErrors
    predicted: dict  # method name -> PredictedErrors

    def to_json(self) -> dict:
        return {"measured": {m: e.to_json() for m, e in self.methods.items()},
                "predicted": {m: p.to_json() for m, p in self.predicted.items()}}

    @classmethod
    def from_json(cls, setup: str, d: dict) -> "AccuracyTest":
        return cls(setup, {m: BearingErrors(**v) for m, v in d["measured"].items()},
                   {m: PredictedErrors(**v) for m, v in d["predicted"].items()})


@dataclass(frozen=True)
class FreiburgErrors:
    """Freiburg's own errors (`core.error_model`'s freiburg_* terms): each source's
    position against its mechanical reference (mm per axis; the 4.4 m setup's, and the
    16 m setup's when it has its own), the in-situ measurement of the camera's three
    balls (mm per ball and axis), the images averaged per spot, and whether the spots
    have noise at all (False: noise-free light centroids)."""

    source_sigma_mm: float = 0.0
    mount_sigma_mm: float = 0.0
    images_averaged: int = 1
    noisy: bool = True
    source_sigma_16m_mm: float | None = None

    @classmethod
    def from_model(cls, model) -> "FreiburgErrors":
        return cls(model.size("freiburg_sources", "sigma_mm"),
                   model.size("freiburg_mount", "sigma_mm"),
                   int(model.sizes["freiburg_spot_noise"]["images_averaged"]),
                   model.is_on("freiburg_spot_noise"), freiburg_16m_sigma(model))

    def sources_sigma_mm(self, setup: str) -> float:
        """The sources' sigma (mm per axis) of one setup (`freiburg_setups`' names)."""
        if setup == "freiburg_16m" and self.source_sigma_16m_mm is not None:
            return self.source_sigma_16m_mm
        return self.source_sigma_mm


def freiburg_16m_sigma(model) -> float:
    """The 16 m setup's sources' sigma (mm) under model; a model saved before the setups
    had sizes of their own has the 4.4 m setup's for both."""
    if "sigma_16m_mm" not in model.sizes["freiburg_sources"]:
        return model.size("freiburg_sources", "sigma_mm")
    return model.size("freiburg_sources", "sigma_16m_mm")


def freiburg_setups() -> dict:
    """{name: list of (near (3,), far (3,)) source pairs, mount mm relative to the pivot}."""
    pairs4 = []
    for cx, cy in ((0.0, 0.0), (3.0, -2.0), (-4.0, 3.0)):
        for k in range(12):
            a = np.radians(30 * k)
            near = np.array([cx + 6 * np.cos(a), cy + 6 * np.sin(a), 2200.0])
            pairs4.append((near, np.array([1.0, -1.0, 4400.0])))
    pairs16 = []
    for k in range(4):
        off = np.array([8 * np.cos(np.pi * k / 2), 8 * np.sin(np.pi * k / 2)])
        far = np.array([*(0.5 * off + [2.0, 1.0]), 16340.0])
        for z in (4150.0, 6550.0, 12190.0):
            pairs16.append((np.array([*off, z]), far))
    return {"freiburg_4m": pairs4, "freiburg_16m": pairs16}


def _distinct(pairs) -> tuple[list, np.ndarray]:
    """The distinct source points of pairs (n, 3) and each pair's indices (m, 2)."""
    pts, index, rows = [], {}, []
    for near, far in pairs:
        row = []
        for p in (near, far):
            key = tuple(np.round(p, 6))
            if key not in index:
                index[key] = len(pts)
                pts.append(np.asarray(p, float))
            row.append(index[key])
        rows.append(row)
    return pts, np.array(rows)


def _holes(renderer: BenchRenderer, points, pivot_mount_mm) -> list:
    """The Freiburg sources at points (3,) mm from the pivot, each a hole of the block's
    size facing the camera (block x, y along the mount's)."""
    R_mount_block = np.diag([1.0, 1.0, -1.0])
    return [Hole.for_source(renderer.optics, np.asarray(pivot_mount_mm) + np.asarray(p, float),
                            R_mount_block, renderer.hole_radius_mm) for p in points]


def observe_source(renderer: BenchRenderer, index: int, point, *, pivot_mount_mm, spp: int,
                   seed: int, noisy: bool, images: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(spot (2,) um, light centroid (2,) um) of one Freiburg source, point (3,) mm from
    the pivot, the index-th distinct source of its setup (its seeds): rendered with spp
    rays per pixel of its spot (as the calibration's images are, so that their measured
    spot noise applies); the spot is, when noisy, the mean of the field's analysis of
    `images` exposures of the render (the sensor's noise drawn for each), otherwise the
    light centroid: the noise-free centroid of the rays."""
    return observe_sources(renderer, [index], [point], pivot_mount_mm=pivot_mount_mm,
                           spp=spp, seed=seed, noisy=noisy, images=images)[0]


def observe_sources(renderer: BenchRenderer, indices, points, *, pivot_mount_mm, spp: int,
                    seed: int, noisy: bool, images: int = 1) -> list:
    """`observe_source` of each (index, point), their rays traced in one call (the same
    answers: `BenchRenderer.trace_bundles`) and each one's exposures drawn together."""
    holes = _holes(renderer, points, pivot_mount_mm)
    sps = renderer.spots_of_holes(holes, n_rays=renderer.rays_for_holes(holes, spp),
                                  seeds=[seed + i for i in indices], pixels=noisy)
    out = []
    for index, sp in zip(indices, sps):
        light = np.asarray(sp.centroid_um, float)
        if not noisy:
            out.append((light, light))
            continue
        full, bounds = renderer.full_frame([sp])
        rngs = [np.random.default_rng([seed, index, 2] + ([k] if k else []))
                for k in range(images)]
        found = []
        for counts, _ in renderer.expose_many(full, rngs=rngs):
            a = find_spots(Image(counts, pitch_um=renderer.optics.sensor.pitch_um,
                                 bounds=bounds), THRESHOLD, num_spots=1)
            found.append([a.spots[0].x_um, a.spots[0].y_um])
        out.append((np.mean(found, axis=0), light))
    return out


RENDER_NOISE_SOURCES = 3  # sources of a setup whose light is traced again ...
RENDER_NOISE_SEEDS = 4  # ... with this many other seeds: 18 degrees of freedom, +-17 %


def render_noise_um(renderer: BenchRenderer, points, *, pivot_mount_mm, spp: int,
                    seed: int) -> float:
    """The renders' own noise (um per axis, pooled): the scatter of the light centroid of
    RENDER_NOISE_SOURCES of the points (spread over them) traced again with
    RENDER_NOISE_SEEDS other seeds each, at the observations' rays. A simulation's error,
    not a camera's: each source is rendered once and its exposures share that render, so
    averaging them leaves it (a real source has none; its light's photon noise is the
    sensor model's). The sampler's rays are not independent (Sobol): a formula for
    independent rays would overstate it many times over, so it is measured."""
    pts = list(points)
    pick = pts[::max(len(pts) // RENDER_NOISE_SOURCES, 1)][:RENDER_NOISE_SOURCES]
    holes = _holes(renderer, pick, pivot_mount_mm)
    n = renderer.rays_for_holes(holes, spp)
    seeds = [int(np.random.SeedSequence([seed, 6000, k]).generate_state(1)[0] & 0x7FFFFFFF)
             for k in range(RENDER_NOISE_SEEDS)]
    sps = renderer.spots_of_holes([h for h in holes for _ in seeds],
                                  n_rays=[m for m in n for _ in seeds],
                                  seeds=seeds * len(holes), pixels=False)
    c = np.array([sp.centroid_um for sp in sps]).reshape(len(holes), len(seeds), 2)
    return float(np.sqrt(np.mean(np.var(c, axis=1, ddof=1))))


def distinct_sources(pairs) -> list:
    """The distinct source points (3,) of a setup's pairs, in `observe`'s order."""
    return _distinct(pairs)[0]


def observe(renderer: BenchRenderer, pairs, *, pivot_mount_mm, spp: int, seed: int,
            noisy: bool, images: int = 1, light_offset_mm=(0.0, 0.0), spots=None) -> dict:
    """Each distinct source of pairs observed (`observe_source`): {"points": (n, 3) mount
    mm of the true light centroids, "spots": (n, 2) um, "light_um": (n, 2) the renders'
    light centroids, "pairs": (m, 2) indices}. spots: `observe_source`'s answer for each
    distinct source when they were observed elsewhere (on Dask workers,
    `lab.render_ahead`), with the same arguments."""
    if spots is None:
        pts = _distinct(pairs)[0]
        spots = observe_sources(renderer, range(len(pts)), pts, pivot_mount_mm=pivot_mount_mm,
                                spp=spp, seed=seed, noisy=noisy, images=images)
    return observations(pairs, spots, pivot_mount_mm=pivot_mount_mm,
                        light_offset_mm=light_offset_mm)


def observations(pairs, spots, *, pivot_mount_mm, light_offset_mm=(0.0, 0.0)) -> dict:
    """`observe`'s dict from `observe_source`'s answer for each distinct source of
    pairs."""
    pts, pair_idx = _distinct(pairs)
    both = np.array(spots, float).reshape(len(pts), 2, 2)  # [source, spot | light, axis]
    light = np.array([*light_offset_mm, 0.0])
    return {"points": np.asarray(pivot_mount_mm) + np.array(pts) + light,
            "spots": both[:, 0], "light_um": both[:, 1], "pairs": pair_idx}


def mechanical(obs: dict, balls_mount: np.ndarray, errors: FreiburgErrors,
               rng: np.random.Generator, *, setup: str = "freiburg_4m") -> dict:
    """obs (of setup) with "mechanical": the sources (n, 3) as Freiburg's metrology had
    them in the camera's mount frame (`mechanical_moved`), with errors drawn from rng,
    always (zeros when off)."""
    pts = np.asarray(obs["points"], float)
    d_src = rng.normal(0.0, 1.0, pts.shape) * errors.sources_sigma_mm(setup)
    d_balls = rng.normal(0.0, 1.0, (3, 3)) * errors.mount_sigma_mm
    return mechanical_moved(obs, balls_mount, d_src, d_balls)


def mechanical_moved(obs: dict, balls_mount: np.ndarray, d_src: np.ndarray,
                     d_balls: np.ndarray) -> dict:
    """obs with "mechanical": each source moved by d_src (n, 3) mm, its error against its
    mechanical reference, all seen through the mount frame of the camera's balls
    (balls_mount (3, 3): cone, slot, flat in the true mount frame) as measured in situ,
    off by d_balls (3, 3) mm."""
    balls_mount = np.asarray(balls_mount, float)
    T_true = mount_frame(*balls_mount)
    T_meas = mount_frame(*(balls_mount + d_balls))
    src = np.asarray(obs["points"], float) + d_src
    return {**obs, "mechanical": T_meas.inverse().apply(T_true.apply(src))}


def _angles(camera: Camera, spots_um: np.ndarray) -> np.ndarray:
    """Bearing directions as (n, 2) angles (rad): x/z and y/z of the unit direction."""
    _, d = camera.bearing(spots_um)
    return d[:, :2] / d[:, 2:3]


def _errors(camera: Camera, obs: dict) -> np.ndarray:
    """(n, 2) rad: each source's optical bearing minus its mechanical one (from the
    camera's calibrated pivot to the source as the metrology has it)."""
    v = obs.get("mechanical", obs["points"]) - camera.pivot_mm
    return _angles(camera, obs["spots"]) - v[:, :2] / v[:, 2:3]


def _stations(ranges_m: np.ndarray) -> dict:
    """{range m (rounded to 10 cm): indices} of the sources at each station."""
    out: dict = {}
    for i, r in enumerate(np.round(ranges_m, 1)):
        out.setdefault(float(r), []).append(i)
    return out


def evaluate(camera: Camera, obs: dict) -> BearingErrors:
    """Sagitta and absolute bearing errors (urad) of camera against the mechanical
    bearings (obs["mechanical"] from `mechanical`, else the true light centroids)."""
    err = _errors(camera, obs)  # (n, 2) rad
    i, j = obs["pairs"][:, 0], obs["pairs"][:, 1]
    sag_err = err[i] - err[j]
    ranges = (obs["points"][:, 2] - camera.pivot_mm[2]) / 1000
    stations = [[r, float(np.sqrt(np.mean((err[k] - err[k].mean(axis=0)) ** 2)) * 1e6)]
                for r, k in sorted(_stations(ranges).items()) if len(k) >= 2]
    return BearingErrors(float(np.sqrt(np.mean(sag_err ** 2)) * 1e6),
                         float(np.sqrt(np.mean(err ** 2)) * 1e6), int(len(i)),
                         int(len(err)), (sag_err * 1e6).tolist(), (err * 1e6).tolist(),
                         ranges.tolist(), stations)


def _mount_jacobian(camera: Camera, obs: dict, balls_mount: np.ndarray) -> np.ndarray:
    """(n, 2, 9) rad per mm: the mechanical bearings against the 9 ball coordinates."""
    base = _errors(camera, {**obs, "mechanical": obs["points"]})
    out = np.empty((*base.shape, 9))
    T_true = mount_frame(*balls_mount)
    for k in range(9):
        b = np.array(balls_mount, float).reshape(9)
        b[k] += 1e-4
        T = mount_frame(*b.reshape(3, 3))
        moved = T.inverse().apply(T_true.apply(obs["points"]))
        out[..., k] = (_errors(camera, {**obs, "mechanical": moved}) - base) / 1e-4
    return out


def predicted(camera: Camera, covariance, obs: dict, *, spot_sigma_um: float,
              pattern_sigma_um: float = 0.0, render_sigma_um: float = 0.0,
              errors: FreiburgErrors = FreiburgErrors(), balls_mount=None,
              setup: str = "freiburg_4m") -> PredictedErrors:
    """RMS sagitta and absolute errors (urad) that the constants' covariance (9, 9), a
    spot noise of spot_sigma_um per axis per image (averaged over errors.images_averaged,
    but for its share pattern_sigma_um, the camera's fixed pattern, the same in every
    image of a spot; each spot's taken as independent of the others'), the renders' own
    noise render_sigma_um per axis (`render_noise_um`: shared by a spot's images) and
    Freiburg's own errors (those of setup; the mount's measurement needs balls_mount)
    predict, to first order."""
    v0 = camera.constants()
    steps = np.array([1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-3, 1e-2, 1e-5, 1e-5])
    plain = {k: obs[k] for k in ("points", "spots", "pairs")}
    base = _errors(camera, plain)
    i, j = obs["pairs"][:, 0], obs["pairs"][:, 1]
    J = []
    for k in range(9):
        v = v0.copy()
        v[k] += steps[k]
        moved = Camera.from_constants(v, sensor_code=camera.sensor_code, id=camera.id)
        J.append((_errors(moved, plain) - base) / steps[k])
    J = np.stack(J, axis=-1)  # (n, 2, 9)
    C = np.asarray(covariance, float)
    js = J[i] - J[j]
    var_abs = np.einsum("nak,kl,nal->na", J, C, J)
    var_sag = np.einsum("nak,kl,nal->na", js, C, js)
    R = obs["points"][:, 2] - camera.pivot_mm[2]  # (n,) mm
    src = (errors.sources_sigma_mm(setup) / R) ** 2  # rad^2 per axis
    var_abs += src[:, None]
    var_sag += (src[i] + src[j])[:, None]
    if errors.mount_sigma_mm and balls_mount is not None:
        Jm = _mount_jacobian(camera, plain, np.asarray(balls_mount, float))
        var_abs += np.sum(Jm ** 2, axis=-1) * errors.mount_sigma_mm ** 2
        var_sag += np.sum((Jm[i] - Jm[j]) ** 2, axis=-1) * errors.mount_sigma_mm ** 2
    n_img = max(int(errors.images_averaged), 1)
    averaged = max(spot_sigma_um ** 2 - pattern_sigma_um ** 2, 0.0) / n_img \
        + pattern_sigma_um ** 2 + render_sigma_um ** 2  # um^2 per axis
    spot = averaged * (1e-3 / camera.ccd_to_pivot_mm) ** 2  # rad^2 per axis
    return PredictedErrors(float(np.sqrt(np.mean(var_sag) + 2 * spot) * 1e6),
                           float(np.sqrt(np.mean(var_abs) + spot) * 1e6))


def bearing_uncertainty(camera: Camera, covariance, setup: str = "freiburg_4m"
                        ) -> PredictedErrors:
    """What a camera's constants' covariance (9, 9) predicts for an accuracy test's sources
    (freiburg_setups, placed from the camera's own pivot), without spot noise and without
    rendering: the calibration's own share of the bearing errors, comparable between
    methods and for a real camera."""
    pts, rows = _distinct(freiburg_setups()[setup])
    points = camera.pivot_mm + np.array(pts)
    obs = {"spots": camera.image_of(points), "pairs": rows, "points": points}
    return predicted(camera, covariance, obs, spot_sigma_um=0.0, setup=setup)
