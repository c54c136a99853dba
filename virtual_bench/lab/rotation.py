"""The block's rotation by the note's bias method (4.1.2), and how it carries the spot noise.

Order of calls: `rotation_bias(spots, plan, apparatus_cmm, xy, meas, sensor_code)` ->
`RotationBias`: the granite bar's measured track angle tau, the block rotation rho that
makes the joint fit's predicted track match it (fits at 0 and 1 mrad: the prediction is
linear in rho), and rho's derivatives with respect to the numbers it came from: the
granite spots (through tau) and the 64 data numbers (through the fit's predicted track).
`rotation_jacobians(fits, rb, ...)` then gives each method the derivative of its constants
with respect to both, through rho (one refit per method): psi follows rho, and the data's
own psi error enters rho with the opposite sign, so the two must be carried together
(adding rho's sigma in quadrature counts psi's error twice). First order; it fits only
to take derivatives.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.camera import Camera

from solvers.result import FitResult

from . import block_calibration as bc
from .fit import run_method
from .plan import Shot

D_RHO_MRAD = 0.01  # the step of the refits that give d constants / d rho
D_TRACK_UM = 0.01  # the step of the track angle's derivative


@dataclass(frozen=True)
class RotationBias:
    """measured_track_mrad: the granite bar's track angle; rotation_mrad: the block's
    rotation found; sigma_mrad: its 1-sigma from the track's scatter alone;
    d_rho_d_data: (64,) mrad per um of each data number; d_rho_d_track: (n, 2) mrad per um
    of each granite spot (track_shots: their names); both None when not asked for."""

    measured_track_mrad: float
    rotation_mrad: float
    sigma_mrad: float
    d_rho_d_data: np.ndarray | None
    d_rho_d_track: np.ndarray | None
    track_shots: tuple[str, ...]


def with_sources(app: Apparatus, xy, rotation_mrad: float) -> Apparatus:
    """The apparatus with the block's sources at xy (4, 2) mm, turned by rotation_mrad."""
    return Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                     sources_xy_mm=np.asarray(xy, float), source_rotation_mrad=rotation_mrad,
                     source_ids=app.source_ids)


def _track_angle_jacobian(track_um: np.ndarray) -> np.ndarray:
    """(n, 2) mrad per um: d (track angle) / d (each point of the track)."""
    base = bc.track_fit(track_um)[0]
    J = np.empty(track_um.shape)
    for idx in np.ndindex(track_um.shape):
        p = track_um.copy()
        p[idx] += D_TRACK_UM
        J[idx] = (bc.track_fit(p)[0] - base) / D_TRACK_UM
    return J


def _track_constants_jacobian(camera: Camera, apparatus: Apparatus, plan) -> np.ndarray:
    """(9,) mrad per unit of each constant: d (predicted track angle) / d constants."""
    c0 = camera.constants()
    base = bc.predicted_track_mrad(camera, apparatus, plan)
    steps = np.array([1e-3, 1e-3, 1e-2, 1e-3, 1e-3, 1e-3, 1e-3, 1e-6, 1e-6])
    out = np.empty(9)
    for i in range(9):
        v = c0.copy()
        v[i] += steps[i]
        moved = Camera.from_constants(v, sensor_code=camera.sensor_code, id=camera.id)
        out[i] = (bc.predicted_track_mrad(moved, apparatus, plan) - base) / steps[i]
    return out


def rotation_bias(spots: dict, plan: list[Shot], apparatus_cmm: Apparatus, xy,
                  meas: Measurements, sensor_code: int, *, derivatives: bool = True,
                  initial: Camera | None = None) -> RotationBias:
    """The bias method (module docstring), with rho's derivatives unless derivatives is
    False (a budget's draw: the same rho, about 40 % less work). initial: a camera near
    the answer that both joint fits start from (the same rho to the fits' tolerance);
    None: the analytic start."""
    shots = [s for s in plan if s.step == "granite" and np.all(np.isfinite(spots[s.name]))]
    track = np.array([spots[s.name] for s in shots], float)  # (n, 2) um
    measured, track_sigma = bc.track_fit(track)
    pred, fits = [], []
    for rho in (0.0, 1.0):
        app = with_sources(apparatus_cmm, xy, rho)
        fit = run_method("joint", app, meas, sensor_code=sensor_code, initial=initial)
        pred.append(bc.predicted_track_mrad(fit.camera, app, plan))
        fits.append((fit, app))
    slope = pred[1] - pred[0]  # mrad of track per mrad of rho
    d_data = d_track = None
    if derivatives:
        fit0, app0 = fits[0]
        d_pred = _track_constants_jacobian(fit0.camera, app0, plan) @ fit0.jacobian_spots[:9]
        d_data, d_track = -d_pred / slope, _track_angle_jacobian(track) / slope
    return RotationBias(measured, (measured - pred[0]) / slope, track_sigma / abs(slope),
                        d_data, d_track, tuple(s.name for s in shots))


def rotation_jacobians(fits: dict[str, FitResult], rb: RotationBias, apparatus: Apparatus,
                       meas: Measurements, options: dict) -> dict[str, tuple]:
    """{method: (d constants / d data numbers through rho (9, 64), d constants / d granite
    spots (9, n, 2))}: d constants / d rho by one refit each (options: each method's
    keywords, as the fits were made), times rho's derivatives."""
    moved = with_sources(apparatus, apparatus.sources_xy_mm,
                         apparatus.source_rotation_mrad + D_RHO_MRAD)
    out = {}
    for m, f in fits.items():
        again = run_method(m, moved, meas, sensor_code=f.camera.sensor_code,
                           **options.get(m, {}))
        d = nine.difference(again.constants(), f.constants()) / D_RHO_MRAD  # (9,) per
        # mrad of rho, D on the fit's branch (D and -D are one distortion)
        out[m] = (np.outer(d, rb.d_rho_d_data), d[:, None, None] * rb.d_rho_d_track[None])
    return out
