"""Honest uncertainties: the spot noise the images have, and the apparatus's stated errors,
carried to every method's constants.

Order of calls: `measured_spot_noise(spots, plan)` -> `SpotNoise` from the residuals of
what is noise only (the stage scan's and the granite bar's straight tracks: 42 images
near, 15 far); `apparatus_covariance(apparatus, camera, offset_mm, spec)` -> (64, 64) um^2,
the apparatus's errors (CMM, seating, block calibration, rotation bias; `core.
apparatus_errors.PARAMETERS`) seen as correlated moves of the 64 numbers (first order:
their move of the sources in each mount frame, projected by the camera);
`apparatus_monte_carlo(fit, ...)` the same errors by refits with drawn apparatus (the
joint fit responds to them at second order along its weak Pz-F direction, which first
order misses); `assign(fits, ...)` gives each fit covariance = J (spot noise) J^T + the
apparatus's Monte Carlo covariance, the parts and the apparatus's bias separately, D's
fold's bias of F (`solvers.fold`: stated, not corrected), and the
ratio of its residual rms to the rms the error model explains. Nothing is scaled by the
residuals: a ratio far above 1 says that the residuals hold something the error model
does not.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus, Measurements, RANGE_NAMES
from virtual_bench.core.apparatus_errors import (N_PARAMETERS, ApparatusSpec, draw_apparatus,
                                                 parameter_sigmas, perturbed)
from virtual_bench.core.camera import Camera
from virtual_bench.core.placements import N_VECTOR, source_shift_mount

from solvers import linear
from solvers.fold import fold_bias
from solvers.projection import project, to_internal
from solvers.result import FitResult

from .fit import run_method
from .fixed_pattern import correlated_part
from .plan import Shot

#: The tracks whose residuals are the spot noise: (step, orientation) -> range.
TRACKS = {("stage", 0): "near", ("stage", 90): "near", ("granite", 0): "far"}
STEP = 1e-6  # mm or mrad: the finite-difference step of the apparatus parameters
MC_DRAWS = 64  # apparatus draws per method: a sigma known to ~9 %


@dataclass(frozen=True)
class SpotNoise:
    """The images' spot noise: sigma_um (2, 2) [range near/far, axis x/y] 1-sigma per
    coordinate, its degrees of freedom per range (2,), and what it was measured from;
    pattern_um (2, 2): the share of sigma_um that the camera's fixed pattern holds (the
    same in every exposure of a spot: averaging images leaves it; `lab.fixed_pattern`),
    None where no pattern was stated."""

    sigma_um: np.ndarray
    dof: np.ndarray
    source: str
    pattern_um: np.ndarray | None = None

    def per_number(self) -> np.ndarray:
        """(2, 4, 4, 2) um: each of the 64 numbers' sigma."""
        return np.broadcast_to(self.sigma_um[:, None, None, :], (2, 4, 4, 2)).copy()

    def to_json(self) -> dict:
        out = {"sigma_um": np.asarray(self.sigma_um).tolist(),
               "dof": np.asarray(self.dof).tolist(), "source": self.source}
        if self.pattern_um is not None:
            out["pattern_um"] = np.asarray(self.pattern_um).tolist()
        return out

    @classmethod
    def from_json(cls, d: dict) -> "SpotNoise":
        pattern = d.get("pattern_um")
        return cls(np.array(d["sigma_um"], float), np.array(d["dof"], float), d["source"],
                   None if pattern is None else np.array(pattern, float))


def measured_spot_noise(spots: dict, plan: list[Shot]) -> SpotNoise | None:
    """The spot noise from the straight tracks of the plan (TRACKS): a line fitted to each
    coordinate against the stage's position, the residuals pooled per range and axis.
    None when the plan has no track at a range (it does not guess from other data). A spot
    left out (NaN: none found, or touching the analysis bounds) is not used."""
    ss, dof = np.zeros((2, 2)), np.zeros(2)
    for (step, orientation), range_name in TRACKS.items():
        shots = [s for s in plan if s.step == step and s.orientation_deg == orientation
                 and s.name in spots and np.all(np.isfinite(spots[s.name]))]
        if len(shots) < 4:
            continue
        x = np.array([s.stage_mm[0] for s in shots])
        A = np.stack([np.ones_like(x), x], axis=1)
        xy = np.array([spots[s.name] for s in shots], float)  # (n, 2)
        r = xy - A @ np.linalg.lstsq(A, xy, rcond=None)[0]
        k = RANGE_NAMES.index(range_name)
        ss[k] += np.sum(r ** 2, axis=0)
        dof[k] += len(shots) - 2
    if np.any(dof == 0):
        return None
    return SpotNoise(np.sqrt(ss / dof[:, None]), dof,
                     "residuals of the stage scans (near) and the granite bar (far) about "
                     "straight lines")


def residual_spot_noise(fit: FitResult) -> SpotNoise:
    """A stand-in when the plan has no tracks: the fit's own residual rms for both ranges
    and axes. It holds every systematic error as if it were noise: say so."""
    r = fit.residuals_um[np.isfinite(fit.residuals_um)]
    s = float(np.sqrt(np.mean(r ** 2) * r.size / max(r.size - 11, 1)))
    return SpotNoise(np.full((2, 2), s), np.full(2, r.size - 11.0),
                     "the joint fit's residuals (no straight tracks were taken: systematic "
                     "errors count as noise)")


def mount_source_jacobian(apparatus: Apparatus) -> np.ndarray:
    """(96, N_PARAMETERS) d(sources in each mount frame (2, 4, 4, 3)) / d(error parameter)."""
    base = apparatus.sources_mount().reshape(-1)
    out = np.empty((base.size, N_PARAMETERS))
    for i in range(N_PARAMETERS):
        p = np.zeros(N_PARAMETERS)
        p[i] = STEP
        out[:, i] = (perturbed(apparatus, p).sources_mount().reshape(-1) - base) / STEP
    return out


def apparatus_covariance(apparatus: Apparatus, camera: Camera, offset_mm, spec: ApparatusSpec
                         ) -> np.ndarray:
    """(64, 64) um^2: the apparatus's stated errors as a covariance of the 64 numbers: each
    error parameter moves the sources in the mount frames (mount_source_jacobian), which the
    camera projects onto the CCD. First order; the block offset is taken as fitted."""
    sig = parameter_sigmas(spec)
    if not np.any(sig):
        return np.zeros((64, 64))
    moved = with_offset(apparatus, offset_mm)
    P = _projection_matrix(camera, moved.sources_mount().reshape(-1, 3))
    G = P @ mount_source_jacobian(moved) * sig  # (64, N_PARAMETERS) um per sigma
    return G @ G.T


def _projection_matrix(camera: Camera, s_m: np.ndarray) -> np.ndarray:
    """(64, 96) um per mm: the camera's image of each of the 32 sources (s_m (32, 3) mount
    mm) against its position, block-diagonal."""
    _, _, J_s = project(to_internal(camera), s_m, front=camera.front_facing,
                        centre_um=camera.sensor.centre_um)  # (32, 2, 3) um per mm
    P = np.zeros((64, 96))
    for i in range(32):
        P[2 * i:2 * i + 2, 3 * i:3 * i + 3] = J_s[i]
    return P


def placement_covariance(apparatus: Apparatus, camera: Camera, offset_mm, sigmas
                         ) -> np.ndarray:
    """(64, 64) um^2: the set-up's stated placement errors (sigmas (N_VECTOR,), in
    `core.placements.VECTOR`'s order; None: none) as a covariance of the 64 numbers: the
    camera's seating, the roll cage per image set and the block per range move the
    sources in the true mount frames (`core.placements.source_shift_mount`), which the
    camera projects. First order; the block offset is taken as fitted."""
    if sigmas is None or not np.any(sigmas):
        return np.zeros((64, 64))
    moved = with_offset(apparatus, offset_mm)
    J = source_shift_mount(moved, moved.sources_global()).reshape(96, N_VECTOR)
    G = _projection_matrix(camera, moved.sources_mount().reshape(-1, 3)) @ J \
        * np.asarray(sigmas, float)  # (64, N_VECTOR) um per sigma
    return G @ G.T


def with_offset(apparatus: Apparatus, offset_mm) -> Apparatus:
    """The apparatus with its block moved by the fitted transverse offset (2,) mm."""
    return Apparatus(balls_global=apparatus.balls_global, ranges_z_mm=apparatus.ranges_z_mm,
                     sources_xy_mm=apparatus.sources_xy_mm + np.asarray(offset_mm, float),
                     source_rotation_mrad=apparatus.source_rotation_mrad,
                     source_ids=apparatus.source_ids)


def apparatus_monte_carlo(fit: FitResult, apparatus: Apparatus, measurements: Measurements,
                          spec: ApparatusSpec, *, rng: np.random.Generator, n: int = MC_DRAWS
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(mean shift (9,), covariance (9, 9)) of fit's method's constants when the same numbers
    are refitted with n apparatus drawn about `apparatus` at spec (`draw_apparatus`). The
    covariance is about the draws' mean; the mean shift is the method's bias under such
    errors (second order: the joint fit's weak Pz-F direction has one of ~0.7 sigma under
    the note's CMM), stated, not corrected."""
    if spec.is_zero():
        return np.zeros(9), np.zeros((9, 9))
    kw = {"uncertainty": "scatter"} if fit.method == "analytic" else {}
    sensor = fit.camera.sensor_code
    d = np.array([nine.difference(run_method(
        fit.method, draw_apparatus(apparatus, spec, rng), measurements, sensor_code=sensor,
        **kw).constants(), fit.constants()) for _ in range(n)])  # D on its own branch
    return d.mean(axis=0), np.cov(d, rowvar=False)


def spot_covariance(f: FitResult, noise: SpotNoise, rotation: tuple | None) -> np.ndarray:
    """(9, 9) what the spot noise gives f's constants: through its Jacobian at fixed block
    rotation, and, when the rotation was measured on the granite bar (rotation: the
    method's two terms of `lab.rotation.rotation_jacobians`), through the rotation too,
    both together (the data's psi error enters the rotation with the opposite sign)."""
    cov_d = linear.diagonal(noise.per_number())
    J = f.jacobian_spots[:9]
    if rotation is None:
        return J @ cov_d @ J.T
    J_d, J_g = rotation
    J = J + J_d
    var_g = np.broadcast_to(noise.sigma_um[1] ** 2, J_g.shape[1:])  # the far range's noise
    return J @ cov_d @ J.T + np.einsum("ink,jnk,nk->ij", J_g, J_g, var_g)


def assign(fits: dict[str, FitResult], noise: SpotNoise, cov_app: np.ndarray, *,
           residual_model: np.ndarray, apparatus: Apparatus, measurements: Measurements,
           spec: ApparatusSpec, rng: np.random.Generator, rotation: dict | None = None,
           draws: int = MC_DRAWS, cov_placement: np.ndarray | None = None,
           cov_pattern: np.ndarray | None = None) -> None:
    """Give every fit its covariance (in place): the spot noise (`spot_covariance`, with
    the measured rotation's terms rotation[method] when given), plus the apparatus's part:
    for the joint fit with the apparatus as nuisances its own posterior's, for the others
    refits with drawn apparatus (whose mean shift, apparatus_bias, is stated, not
    corrected); the parts in diagnostics (sigma_spot_noise, sigma_apparatus) and the spot
    noise used. Then for every fit the residual rms that spot noise and apparatus (cov_app,
    first order) leave through its residual model (residual_model (64, 64): the plain joint
    fit's, the least-squares residual of the nine-constant model, for the methods that
    have none of their own), with its ratio to the measured one. cov_pattern (64, 64): the
    camera's fixed pattern (`lab.fixed_pattern`), of which the measured spot noise holds
    each number's own share: its correlations are added, through the fit's Jacobian."""
    cov_numbers = linear.diagonal(noise.per_number())
    C_p = np.zeros((64, 64)) if cov_placement is None else cov_placement
    C_f = np.zeros((64, 64)) if cov_pattern is None else correlated_part(cov_pattern)
    for m, f in fits.items():
        own = "nuisance" in f.diagnostics
        R = f.residual_jacobian if own else residual_model
        expected = linear.expected_residual_rms(R, cov_numbers + cov_app + C_p + C_f,
                                                linear.used(f))
        f.diagnostics["residual_rms_expected_um"] = expected
        f.diagnostics["residual_ratio"] = f.rms_residual_um / expected if expected else None
        f.diagnostics["spot_noise"] = noise.to_json()
        J = f.jacobian_spots[:9]
        if own:  # its posterior less its spot part (at fixed rotation) is the apparatus's
            C_app = f.covariance - J @ cov_numbers @ J.T
            kind = "the apparatus's stated errors as nuisances with priors (first order)"
        else:
            bias, C_app = apparatus_monte_carlo(f, apparatus, measurements, spec, rng=rng,
                                                n=draws)
            f.diagnostics["apparatus_bias"] = bias.tolist()
            kind = f"the apparatus's stated errors by {draws} refits with drawn apparatus"
        C_spot = spot_covariance(f, noise, (rotation or {}).get(m))
        # the set-up's placements, through the fit's Jacobian and (when the rotation was
        # measured) through the rotation, which the data's psi errors move
        rot = (rotation or {}).get(m)
        J_p = J if rot is None else J + rot[0]
        C_place = J_p @ C_p @ J_p.T
        C_pattern = J_p @ C_f @ J_p.T
        f.covariance = C_spot + C_app + C_place + C_pattern
        f.sigma = np.sqrt(np.clip(np.diag(f.covariance), 0.0, None))
        fold = fold_bias(f.camera, f.covariance)  # stated, not corrected (solvers.fold)
        if fold is not None:
            f.diagnostics["fold_bias"] = fold
        f.spot_sigma_um = float(np.sqrt(np.mean(noise.sigma_um ** 2)))  # the noise part only
        f.diagnostics["sigma_kind"] = (
            f"spot noise measured on the images ({noise.source}), carried through the fit's "
            f"Jacobian{' and the granite bar' if rotation else ''}; {kind}")
        f.diagnostics["sigma_spot_noise"] = np.sqrt(np.clip(np.diag(C_spot), 0, None)).tolist()
        f.diagnostics["sigma_apparatus"] = np.sqrt(np.clip(np.diag(C_app), 0, None)).tolist()
        f.diagnostics["sigma_placement"] = np.sqrt(np.clip(np.diag(C_place), 0, None)).tolist()
        if cov_pattern is not None:  # the pattern's whole share, its diagonal's included
            f.diagnostics["sigma_fixed_pattern"] = np.sqrt(np.clip(np.diag(
                J_p @ cov_pattern @ J_p.T), 0, None)).tolist()


def apparatus_sigma(method: str, apparatus: Apparatus, measurements: Measurements,
                    spec: ApparatusSpec, *, rng: np.random.Generator, n: int = 16,
                    sensor_code: int = 1) -> np.ndarray:
    """Std (9,) of method's constants over n apparatus draws about `apparatus` (refits)."""
    if spec.is_zero():
        return np.zeros(9)
    kw = {"uncertainty": "scatter"} if method == "analytic" else {}
    out = [run_method(method, draw_apparatus(apparatus, spec, rng), measurements,
                      sensor_code=sensor_code, **kw).constants() for _ in range(n)]
    return np.std(out, axis=0, ddof=1)
