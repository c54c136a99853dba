"""What every solver returns: the camera, its uncertainties, residuals, diagnostics.

Order of calls: a solver builds a `FitResult`; `result.constants()` is the (9,) vector
(`virtual_bench.core.constants` order), `result.to_json()` the JSON-ready record that a
session saves and `FitResult.from_json` reads back (nothing is lost: a report can be
redrawn from it). It computes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import jsonable
from virtual_bench.core.camera import Camera


class MissingSpotsError(ValueError):
    """A solver that needs every spot was given one left out (NaN); names it."""


@dataclass
class FitResult:
    """One solver's answer.

    camera: the nine constants. sigma: (9,) 1-sigma in `core.constants` order and units.
    residuals_um: (2, 4, 4, 2) measured minus model (NaN for rejected spots).
    covariance: (9, 9) of the constants, where the solver has one.
    spot_sigma_um: the spot noise per axis the solver's residuals imply.
    block_offset_mm: (2,) the block's transverse offset the solver found.
    rejected_spots: names of the spots left out of the fit.
    observability: the weakest parameter combinations (joint fit).
    diagnostics: solver-specific values (see each solver's docstring).
    jacobian_spots: (11, 64) d(the nine constants, the block offset (2,) mm) / d(the 64
    numbers, in `Measurements.to_numbers` order), at the solution; zero columns for spots
    the fit left out. residual_jacobian: (64, 64) d residuals / d numbers (the joint fit's).
    rows_jacobian: (4, 9, 64) each orientation's constants' (the global fit's rows).
    These are kept in memory only (`to_json` leaves them out): `solvers.linear` carries any
    covariance of the numbers through them.
    """

    method: str
    camera: Camera
    sigma: np.ndarray
    residuals_um: np.ndarray
    covariance: np.ndarray | None = None
    spot_sigma_um: float | None = None
    block_offset_mm: np.ndarray | None = None
    rejected_spots: list[str] = field(default_factory=list)
    observability: dict | None = None
    diagnostics: dict = field(default_factory=dict)
    jacobian_spots: np.ndarray | None = field(default=None, repr=False)
    residual_jacobian: np.ndarray | None = field(default=None, repr=False)
    rows_jacobian: np.ndarray | None = field(default=None, repr=False)

    @property
    def rms_residual_um(self) -> float:
        """RMS over the used spot coordinates of measured minus model, um."""
        r = self.residuals_um[np.isfinite(self.residuals_um)]
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")

    def constants(self) -> np.ndarray:
        """(9,) the fitted constants in `core.constants` order."""
        return self.camera.constants()

    def to_json(self) -> dict:
        """Everything of the result as JSON-ready data (NaN residuals as null)."""
        return jsonable({
            "method": self.method, "id": self.camera.id, "sensor_code": self.camera.sensor_code,
            "constants": self.camera.constants_json(), "sigma": nine.to_json(self.sigma),
            "covariance": self.covariance, "residuals_um": self.residuals_um,
            "spot_sigma_um": self.spot_sigma_um, "block_offset_mm": self.block_offset_mm,
            "rejected_spots": list(self.rejected_spots), "observability": self.observability,
            "diagnostics": self.diagnostics})

    @classmethod
    def from_json(cls, d: dict, *, where: str = "fit") -> "FitResult":
        """The result of `to_json`; ValueError naming `where` and the field if malformed."""
        try:
            cam = Camera.from_constants(nine.from_json(d["constants"], where=f"{where}: constants"),
                                        sensor_code=int(d["sensor_code"]), id=str(d["id"]))
            res = np.array(d["residuals_um"], dtype=float)  # null -> NaN
            if res.shape != (2, 4, 4, 2):
                raise ValueError(f"residuals_um has shape {res.shape}, expected (2, 4, 4, 2)")
            cov = None if d.get("covariance") is None else np.array(d["covariance"], float)
            if cov is not None and cov.shape != (9, 9):
                raise ValueError(f"covariance has shape {cov.shape}, expected (9, 9)")
            off = None if d.get("block_offset_mm") is None else np.array(d["block_offset_mm"],
                                                                         float)
            if off is not None and off.shape != (2,):
                raise ValueError(f"block_offset_mm has shape {off.shape}, expected (2,)")
            return cls(str(d["method"]), cam, nine.from_json(d["sigma"], where=f"{where}: sigma"),
                       res, cov, d.get("spot_sigma_um"), off, list(d.get("rejected_spots", [])),
                       d.get("observability"), dict(d.get("diagnostics", {})))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{where}: not a fit result: {e}") from None
