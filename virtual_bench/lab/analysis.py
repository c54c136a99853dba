"""From a calibration's spots to its constants: the analysis half of the procedure, which
the same images (or spots) can go through many times, each time another way.

Order of calls: `analyse(spots, excluded, plan, apparatus_cmm, sensor_code=...)`:
1. the block calibration (`lab.block_calibration`): magnifications, source positions
   (or the given block_xy_mm, as the note's repeat kept its first calibration's);
2. the rotation bias by the note's method (`lab.rotation`), or the given one;
3. every solver (`lab.fit`, the seven-constant `field` fit among them) with that
   apparatus; a method that needs every spot (the analytic one) and lacks one is refused,
   by name;
4. with `uncertainty=True`: each method's covariance from the spot noise measured on the
   tracks (or given, or else the joint fit's residuals), the apparatus's stated errors and the set-up's stated placement errors
   (`lab.uncertainty`). Without it (a budget's many draws) the fits carry only their own
   Jacobian's sigma and no verdict is judged.
Returns a `results.Calibration` (its verdict is `lab.procedure`'s to judge). It takes and
reads no image: `lab.procedure` measures the spots, `lab.budget` makes them up.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.camera import Camera

from . import block_calibration as bc
from .fit import ALL_METHODS, FIELD, run_method
from .fixed_pattern import correlated_part, pattern_sigma_um
from .measure import THRESHOLD, data_spots
from .results import Calibration
from .rotation import rotation_bias, rotation_jacobians, with_sources
from .uncertainty import (SpotNoise, apparatus_covariance, assign, measured_spot_noise,
                          placement_covariance, residual_spot_noise)

STARTED = ("joint", "global", FIELD)  # the methods that iterate from a start camera


def analyse(spots: dict, excluded: dict, plan, apparatus_cmm: Apparatus, *,
            sensor_code: int, nominal_xy_mm, block_xy_mm=None,
            rotation_bias_mrad: float | None = None, rotation_bias_sigma_mrad: float = 0.0,
            spec: ApparatusSpec | None = None, placement_sigmas=None, seed: int = 0,
            uncertainty: bool = True, methods=ALL_METHODS, method_options: dict | None = None,
            measured: dict | None = None, taken: int = 0, threshold: str = THRESHOLD,
            spot_noise: SpotNoise | None = None, cov_pattern: np.ndarray | None = None,
            start: Camera | None = None) -> Calibration:
    """The analysis (module docstring). spots: {shot name: (x_um, y_um)} with NaN where
    left out (excluded names why). block_xy_mm: (4, 2) global mm given instead of the
    block calibration; rotation_bias_mrad (with its sigma): given instead of the granite
    bar's. spec: the apparatus's stated errors (default: `ApparatusSpec()`);
    placement_sigmas: (core.placements.N_VECTOR,) the set-up's stated placement errors
    (None: none). seed: of the apparatus Monte Carlo. method_options: {method: extra
    solver options}, e.g. {"analytic": {"d_method": "successive"}}. measured, taken: what
    the Calibration records as measured (default: spots) and how many images were taken.
    spot_noise: the spot noise measured another way (e.g. repeated exposures), used where
    the plan has no tracks to measure it on. cov_pattern: (64, 64) um^2 the camera's fixed
    pattern's errors of the 64 numbers (`lab.fixed_pattern`; None: not stated). start: a
    camera near the answer (a budget's draw: the noise-free data's fit) that the iterative
    fits (the rotation bias's, joint, global, field) start from instead of the analytic
    start: the same answers to their tolerance, in fewer steps; the analytic method has
    no start."""
    for m in methods:
        if m not in ALL_METHODS:
            raise ValueError(f"method {m!r}: expected one of {', '.join(ALL_METHODS)}")
    mags = bc.magnifications(spots, plan) if any(s.step == "stage" for s in plan) else None
    if block_xy_mm is None:
        xy = bc.block_positions(spots, plan, mags, apparatus_cmm,
                                nominal_centre_xy_mm=np.mean(nominal_xy_mm, axis=0))
    else:
        xy = np.asarray(block_xy_mm, float)
    meas = Measurements(data_spots(spots, plan, apparatus_cmm.source_ids))
    rb, rho, rho_sigma = None, rotation_bias_mrad, rotation_bias_sigma_mrad
    if rotation_bias_mrad is None:
        rb = rotation_bias(spots, plan, apparatus_cmm, xy, meas, sensor_code,
                           derivatives=uncertainty, initial=start)
        rho, rho_sigma = rb.rotation_mrad, rb.sigma_mrad
    apparatus = with_sources(apparatus_cmm, xy, rho)
    # a measured rotation's uncertainty is carried from the granite spots (rotation_jacobians
    # below); a given one is an apparatus error like the others
    spec = replace(spec if spec is not None else ApparatusSpec(),
                   rotation_mrad=0.0 if rb is not None else rho_sigma)
    options = {m: dict(o) for m, o in (method_options or {}).items()}
    if start is not None:
        for m in STARTED:
            options.setdefault(m, {}).setdefault("initial", start)
    noise = measured_spot_noise(spots, plan) or spot_noise
    plain = None  # the nine-constant model with only the block's offset: the residuals'
    # model; a budget's draw (no uncertainty, its own joint options) has no use for it
    if uncertainty or noise is None or ("joint" in methods and not options.get("joint")):
        try:
            plain = run_method("joint", apparatus, meas, sensor_code=sensor_code,
                               initial=start)
        except (ValueError, np.linalg.LinAlgError) as e:
            raise ValueError(f"the joint fit failed: {e}") from None
        noise = noise or residual_spot_noise(plain)
    if cov_pattern is not None:  # the share of the spot noise that averaging leaves
        noise = replace(noise, pattern_um=pattern_sigma_um(cov_pattern))
    if uncertainty:
        options.setdefault("joint", {}).update(apparatus_prior=spec,
                                               spot_sigma_um=noise.per_number())
    fits, failed = {}, {}
    for m in methods:
        if m == "joint" and not uncertainty and not options.get("joint"):
            fits[m] = plain
            continue
        try:
            fits[m] = run_method(m, apparatus, meas, sensor_code=sensor_code,
                                 **options.get(m, {}))
        except (ValueError, np.linalg.LinAlgError) as e:
            failed[m] = str(e)
    if "joint" in methods and "joint" not in fits:
        raise ValueError(f"the joint fit failed: {failed['joint']}")
    cov_app = np.zeros((64, 64))
    if uncertainty:
        cov_app = apparatus_covariance(apparatus, plain.camera, plain.block_offset_mm,
                                       replace(spec, rotation_mrad=rho_sigma))
        cov_place = placement_covariance(apparatus, plain.camera, plain.block_offset_mm,
                                         placement_sigmas)
        rotation = None if rb is None else rotation_jacobians(fits, rb, apparatus, meas,
                                                              options)
        assign(fits, noise, cov_app, residual_model=plain.residual_jacobian,
               apparatus=apparatus, measurements=meas, spec=spec,
               rng=np.random.default_rng([seed, 99]), rotation=rotation,
               cov_placement=cov_place, cov_pattern=cov_pattern)
        cov_app = cov_app + cov_place
        if cov_pattern is not None:
            cov_app = cov_app + correlated_part(cov_pattern)
    cal = Calibration(plan, spots if measured is None else measured, taken, mags, xy,
                      float(rho), float(rho_sigma),
                      None if rb is None else rb.measured_track_mrad, apparatus, meas, fits,
                      noise, spec, excluded_spots=excluded, refused=failed,
                      threshold=threshold)
    cal.numbers_covariance = cov_app
    return cal
