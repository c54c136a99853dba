"""The accuracy tests: Freiburg's (note 5.2), on a calibrated virtual camera.

Order of calls: `freiburg_setups()` -> the two setups (sources placed in the camera's
mount frame, relative to its true pivot); `observe(renderer, setup, ...)` renders every
source of a setup and measures its spot; `evaluate(camera, obs, truth_pivot)` -> the
sagitta angles (between a nearer and a farther source) and absolute bearings of the
calibrated camera against the truth: the directions from the true pivot (the entrance
pupil, from the geometry) to the true light centroids. `predicted(camera, covariance,
obs, spot_sigma_um)` propagates the constants' covariance and the spot noise into the
RMS figures these tests should show. A new accuracy test is a new setup here.

4.4 m setup: middle station at 2.2 m in 3 positions, its source turned on a 6 mm circle
in 12 steps (36 sagittas, the note had 34), far station at 4.4 m. 16 m setup: stations at
4.15, 6.55 and 16.34 m, each source at 4 transverse positions; sagittas between the two
nearer stations and the far one.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from virtual_bench.core.camera import Camera
from virtual_bench.core.images import Image
from virtual_bench.core.spots import find_spots

from scenes.rays import Hole
from scenes.render import BenchRenderer

from .measure import THRESHOLD

SETUP_NAMES = ("freiburg_4m", "freiburg_16m")


@dataclass(frozen=True)
class BearingErrors:
    """One calibrated camera's errors in one setup: RMS over both axes of the sagittas
    and of the absolute bearings (urad), their counts, each error (n, 2) urad and the
    source ranges (m)."""

    sagitta_rms_urad: float
    absolute_rms_urad: float
    n_sagittas: int
    n_bearings: int
    sagitta_errors_urad: list
    absolute_errors_urad: list
    ranges_m: list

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
        for z in (4150.0, 6550.0):
            pairs16.append((np.array([*off, z]), far))
    return {"freiburg_4m": pairs4, "freiburg_16m": pairs16}


def observe(renderer: BenchRenderer, pairs, *, pivot_mount_mm, spp: int, seed: int,
            noisy: bool, light_offset_mm=(0.0, 0.0)) -> dict:
    """Render each distinct source of pairs with spp rays per pixel of its spot (as the
    calibration's images are, so that their measured spot noise applies); {"points":
    (n, 3) mount mm of the true light centroids, "spots": (n, 2) um, "pairs": (m, 2)
    indices}. noisy: the field's analysis of the exposed image; otherwise the noise-free
    fast centroid."""
    pts, index = [], {}
    pair_idx = []
    for near, far in pairs:
        row = []
        for p in (near, far):
            key = tuple(np.round(p, 6))
            if key not in index:
                index[key] = len(pts)
                pts.append(np.asarray(p, float))
            row.append(index[key])
        pair_idx.append(row)
    spots = np.zeros((len(pts), 2))
    R_mount_block = np.diag([1.0, 1.0, -1.0])  # face towards the camera, block x, y = mount's
    for i, p in enumerate(pts):
        hole_mount = np.asarray(pivot_mount_mm) + p
        hole = Hole.for_source(renderer.optics, hole_mount, R_mount_block,
                               renderer.hole_radius_mm)
        sp = renderer.spot_of_hole(hole, n_rays=renderer.rays_for_hole(hole, spp), seed=seed + i,
                                   pixels=noisy)
        if noisy:
            full, bounds = renderer.full_frame([sp])
            counts, _ = renderer.expose(full, rng=np.random.default_rng([seed, i, 2]))
            a = find_spots(Image(counts, pitch_um=renderer.optics.sensor.pitch_um,
                                 bounds=bounds), THRESHOLD)
            spots[i] = [a.spots[0].x_um, a.spots[0].y_um]
        else:
            spots[i] = sp.centroid_um
    light = np.array([*light_offset_mm, 0.0])
    return {"points": np.asarray(pivot_mount_mm) + np.array(pts) + light, "spots": spots,
            "pairs": np.array(pair_idx)}


def _angles(camera: Camera, spots_um: np.ndarray) -> np.ndarray:
    """Bearing directions as (n, 2) angles (rad): x/z and y/z of the unit direction."""
    _, d = camera.bearing(spots_um)
    return d[:, :2] / d[:, 2:3]


def evaluate(camera: Camera, obs: dict, truth_pivot_mm) -> BearingErrors:
    """Sagitta and absolute bearing errors (urad) of camera against the truth."""
    meas = _angles(camera, obs["spots"])
    v = obs["points"] - np.asarray(truth_pivot_mm)
    true = v[:, :2] / v[:, 2:3]
    i, j = obs["pairs"][:, 0], obs["pairs"][:, 1]
    sag_err = (meas[i] - meas[j]) - (true[i] - true[j])  # (m, 2) rad
    abs_err = meas - true
    return BearingErrors(float(np.sqrt(np.mean(sag_err ** 2)) * 1e6),
                         float(np.sqrt(np.mean(abs_err ** 2)) * 1e6), int(len(i)),
                         int(len(meas)), (sag_err * 1e6).tolist(), (abs_err * 1e6).tolist(),
                         (v[:, 2] / 1000).tolist())


def predicted(camera: Camera, covariance, obs: dict, *, spot_sigma_um: float
              ) -> PredictedErrors:
    """RMS sagitta and absolute errors (urad) that the constants' covariance (9, 9) and
    a spot noise of spot_sigma_um per axis predict (first order)."""
    v0 = camera.constants()
    steps = np.array([1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-3, 1e-2, 1e-5, 1e-5])
    base = _angles(camera, obs["spots"])
    i, j = obs["pairs"][:, 0], obs["pairs"][:, 1]
    J = []
    for k in range(9):
        v = v0.copy()
        v[k] += steps[k]
        moved = Camera.from_constants(v, sensor_code=camera.sensor_code, id=camera.id)
        J.append((_angles(moved, obs["spots"]) - base) / steps[k])
    J = np.stack(J, axis=-1)  # (n, 2, 9)
    C = np.asarray(covariance, float)
    js = J[i] - J[j]
    var_abs = np.einsum("nak,kl,nal->na", J, C, J)
    var_sag = np.einsum("nak,kl,nal->na", js, C, js)
    spot = (spot_sigma_um * 1e-3 / camera.ccd_to_pivot_mm) ** 2  # rad^2 per axis
    return PredictedErrors(float(np.sqrt(np.mean(var_sag) + 2 * spot) * 1e6),
                           float(np.sqrt(np.mean(var_abs) + spot) * 1e6))


def bearing_uncertainty(camera: Camera, covariance, setup: str = "freiburg_4m"
                        ) -> PredictedErrors:
    """What a camera's constants' covariance (9, 9) predicts for an accuracy test's sources
    (freiburg_setups, placed from the camera's own pivot), without spot noise and without
    rendering: the calibration's own share of the bearing errors, comparable between
    methods and for a real camera."""
    pairs = freiburg_setups()[setup]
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
    points = camera.pivot_mm + np.array(pts)
    obs = {"spots": camera.image_of(points), "pairs": np.array(rows), "points": points}
    return predicted(camera, covariance, obs, spot_sigma_um=0.0)
