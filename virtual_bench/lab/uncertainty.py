"""What the apparatus's own errors add to a fit's uncertainty: Monte Carlo over its specs.

Order of calls: `apparatus_sigma(method, apparatus, measurements, spec, rng=...)` -> the
standard deviation (9,) of the method's constants over `n` apparatus measurements drawn
about the one used (`core.apparatus_errors.draw_apparatus`); `add_apparatus_sigma(fit,
...)` folds it into a fit's sigma and covariance. A solver's covariance holds only what the
64 spot positions say; this adds what the ball and block measurements leave open, from the
stated specs, never from the truth. It refits the same measurements; it measures nothing.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec, draw_apparatus

from solvers.result import FitResult

from .fit import run_method


def apparatus_sigma(method: str, apparatus: Apparatus, measurements: Measurements,
                    spec: ApparatusSpec, *, rng: np.random.Generator, n: int = 16,
                    sensor_code: int = 1) -> np.ndarray:
    """Std (9,) of method's constants over n apparatus draws about `apparatus`."""
    if spec.is_zero():
        return np.zeros(9)
    kw = {"uncertainty": "scatter"} if method == "analytic" else {}
    out = [run_method(method, draw_apparatus(apparatus, spec, rng), measurements,
                      sensor_code=sensor_code, **kw).constants() for _ in range(n)]
    return np.std(out, axis=0, ddof=1)


def add_apparatus_sigma(fit: FitResult, apparatus: Apparatus, measurements: Measurements,
                        spec: ApparatusSpec, rotation_sigma_mrad: float,
                        rng: np.random.Generator) -> None:
    """Fold what the apparatus's specs leave open into fit.sigma (and its covariance); the
    parts are kept in fit.diagnostics (sigma_fit, sigma_apparatus)."""
    s_app = apparatus_sigma(fit.method, apparatus, measurements, spec, rng=rng,
                            sensor_code=fit.camera.sensor_code)
    fit.diagnostics["sigma_fit"] = fit.sigma.tolist()
    fit.diagnostics["sigma_apparatus"] = s_app.tolist()
    fit.diagnostics["rotation_bias_sigma_mrad"] = rotation_sigma_mrad
    fit.sigma[:] = np.hypot(fit.sigma, s_app)
    if fit.covariance is not None:
        fit.covariance = fit.covariance + np.diag(s_app ** 2)
