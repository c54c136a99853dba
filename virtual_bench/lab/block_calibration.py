"""The source block's calibration (note 4.1.1) and its rotation by the bias method (4.1.2).

Order of calls: `magnifications(spots, plan)` -> the image's scale along CCD x (stage
at 0 degrees) and y (at 90 degrees), um per mm of stage travel, with sigmas;
`block_positions(spots, plan, mags, ...)` -> the four sources' relative positions (the
note's Table 1), placed about the block's nominal centre; after a first calibration with
no rotation, `rotation_bias(spots, plan, camera, apparatus)` compares the track of a
source slid along the (horizontal) granite bar with the track the calibrated camera
predicts, and returns the block rotation that removes the difference. The stage's scale
is taken as nominal: its error goes straight into the block positions, as in the note.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.camera import Camera

from .plan import Shot


@dataclass(frozen=True)
class Magnifications:
    """The image's scale along CCD x (stage at 0 degrees) and y (at 90 degrees), um per mm
    of stage travel, signed, with their 1-sigma from the scatter about the line."""

    m_x_um_per_mm: float
    sigma_x_um_per_mm: float
    m_y_um_per_mm: float
    sigma_y_um_per_mm: float

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "Magnifications":
        return cls(**{k: float(d[k]) for k in cls.__dataclass_fields__})


def _line(x, y):
    """Slope and its 1-sigma of y = a + b x by least squares, from the scatter."""
    A = np.stack([np.ones_like(x), x], 1)
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = max(len(x) - 2, 1)
    s2 = float(np.sum((y - A @ coef) ** 2)) / dof
    cov = s2 * np.linalg.inv(A.T @ A)
    return float(coef[1]), float(np.sqrt(cov[1, 1]))


def _measured(spots: dict, shots: list[Shot]) -> list[Shot]:
    """The shots whose spot was found and is used (an image without a spot, or with a spot
    that touches the analysis bounds, holds NaN)."""
    return [s for s in shots if np.all(np.isfinite(spots[s.name]))]


def magnifications(spots: dict, plan: list[Shot]) -> Magnifications:
    """Image um per stage mm along CCD x (0 degrees) and y (90 degrees), signed, from the
    stage shots whose spot was found (at least 3 of each scan, else ValueError)."""
    out = []
    for o, axis in ((0, 0), (90, 1)):
        shots = _measured(spots, [s for s in plan if s.step == "stage" and s.orientation_deg == o])
        if len(shots) < 3:
            raise ValueError(f"block calibration: the {o}-degree stage scan has {len(shots)} "
                             "images with a spot, expected at least 3")
        x = np.array([s.stage_mm[0] for s in shots])
        v = np.array([spots[s.name][axis] for s in shots])
        out += _line(x, v)
    return Magnifications(*out)


def block_positions(spots: dict, plan: list[Shot], mags: Magnifications,
                    apparatus: Apparatus, *,
                    nominal_centre_xy_mm) -> np.ndarray:
    """Global x, y (4, 2) mm of the block's sources from their images at 0 degrees.

    Image x over m_x gives global x. m_y was measured with the stage along global x at
    90 degrees; the sign that turns it into image y per global y at 0 degrees comes from
    the two mount frames (the roll between them)."""
    shots = [s for s in plan if s.step == "block"]
    missing = [s.name for s in shots if s not in _measured(spots, shots)]
    if missing:
        raise ValueError(f"block calibration: no spot in {', '.join(missing)}: the block's "
                         "sources cannot be placed")
    xy = np.array([spots[s.name] for s in shots])  # (4, 2) um
    R0, R90 = apparatus.T_global_mount(0).R, apparatus.T_global_mount(1).R
    # image y follows mount y: the mount-y component of global y at 0 deg and of
    # global x at 90 deg
    k = (R0.T @ [0.0, 1.0, 0.0])[1] / (R90.T @ [1.0, 0.0, 0.0])[1]
    m_y0 = mags.m_y_um_per_mm * k
    rel = (xy - xy.mean(axis=0)) / np.array([mags.m_x_um_per_mm, m_y0])
    return rel + np.asarray(nominal_centre_xy_mm, float)


def track_angle_mrad(points_um: np.ndarray) -> float:
    """Angle (mrad) of a spot track from image +x towards image +y (points (n, 2) um)."""
    return track_fit(points_um)[0]


def track_fit(points_um: np.ndarray) -> tuple[float, float]:
    """Angle (mrad) of the straight line through points (n, 2) um and its 1-sigma, from
    the scatter of the points about it (n >= 3)."""
    p = points_um - points_um.mean(axis=0)
    _, sv, vt = np.linalg.svd(p, full_matrices=False)
    d = vt[0] * np.sign(vt[0][0] if vt[0][0] != 0 else 1.0)
    along = p @ vt[0]
    perp = p @ vt[1]
    dof = max(len(p) - 2, 1)
    sigma = np.sqrt(np.sum(perp ** 2) / dof) / np.sqrt(np.sum(along ** 2))
    return float(np.arctan2(d[1], d[0]) * 1e3), float(sigma * 1e3)


def granite_track(spots: dict, plan: list[Shot]) -> tuple[np.ndarray, np.ndarray]:
    """Stage x (n,) mm and spots (n, 2) um of the granite-bar shots."""
    shots = _measured(spots, [s for s in plan if s.step == "granite"])
    return (np.array([s.stage_mm[0] for s in shots]),
            np.array([spots[s.name] for s in shots]))


def predicted_track_mrad(camera: Camera, apparatus: Apparatus, plan: list[Shot]) -> float:
    """The track angle the camera's constants predict for the granite shots (the bar
    runs along global x, the source starting where the first block source is)."""
    shots = [s for s in plan if s.step == "granite"]
    p0 = apparatus.sources_global()[1, 0]  # far range, first source
    T = apparatus.T_global_mount(0).inverse()
    pts = np.array([T.apply(p0 + [s.stage_mm[0], 0.0, 0.0]) for s in shots])
    return track_angle_mrad(camera.image_of(pts))
