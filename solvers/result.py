"""What every solver returns: the camera, 1-sigma uncertainties, residuals, diagnostics."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from virtual_bench.camera import Camera

from .projection import constants_vector


@dataclass
class FitResult:
    """One solver's answer.

    camera: the nine constants. sigma: (9,) 1-sigma in CONSTANTS order and units.
    residuals_um: (2, 4, 4, 2) measured minus model (NaN for rejected spots).
    diagnostics: solver-specific values (see each solver's docstring).
    """

    method: str
    camera: Camera
    sigma: np.ndarray
    residuals_um: np.ndarray
    diagnostics: dict = field(default_factory=dict)

    @property
    def rms_residual_um(self) -> float:
        """RMS over the used spot coordinates of measured minus model, um."""
        r = self.residuals_um[np.isfinite(self.residuals_um)]
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")

    def sigma_dict(self) -> dict:
        """sigma keyed as in `fit --json`."""
        s = self.sigma
        return {"pivot_mm": s[0:3].tolist(), "axis_mrad": s[3:5].tolist(),
                "ccd_to_pivot_mm": float(s[5]), "ccd_rotation_mrad": float(s[6]),
                "distortion": s[7:9].tolist()}

    def constants(self) -> np.ndarray:
        """(9,) the fitted constants in CONSTANTS order."""
        return constants_vector(self.camera)


def constants_table_row(label: str, values: np.ndarray) -> str:
    """One row of a note-style table: Px Py Pz tx ty F psi, then Dx Dy x 1e3."""
    v = np.asarray(values, dtype=float)
    cells = [f"{x:10.4f}" for x in v[:7]] + [f"{x * 1e3:10.4f}" for x in v[7:9]]
    return f"{label:<12}" + "".join(cells)


def constants_table_header() -> str:
    names = ["Px mm", "Py mm", "Pz mm", "tx mrad", "ty mrad", "F mm", "psi mrad",
             "Dx e-3", "Dy e-3"]
    return f"{'':<12}" + "".join(f"{n:>10}" for n in names)

