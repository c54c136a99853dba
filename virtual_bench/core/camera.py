"""The nine-constant BCAM camera (SPEC 2.3): image_of, bearing, distortion, camera string.

Order of calls: build a `Camera` (or `Camera.from_string`), then `camera.image_of(p_mount)`
for the image of sources, `camera.bearing(p_image_um)` for the lines back to them.
Mount coordinates in mm, image coordinates in um (SPEC 2.2), axis and rotation in mrad.

This module knows nothing of roll cages or solvers; it does not model anything the nine
constants do not (no radial distortion, no finite aperture).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .constants import as_vector, to_json
from .sensors import Sensor, sensor_for_code


def distort(T: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Seen image point V = T + (T . D) D_hat of ideal points T.

    T: (..., 2) relative to the sensor centre (any length unit), D: (2,) dimensionless.
    Returns (..., 2). D = 0 returns T unchanged.
    """
    T = np.asarray(T, dtype=float)
    D = np.asarray(D, dtype=float).reshape(2)
    n = np.hypot(D[0], D[1])
    if n == 0:
        return T.copy()
    return T + (T @ D)[..., None] * (D / n)


def undistort(V: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Exact inverse of `distort`: T = V - |D| (V . D_hat) / (1 + |D|) D_hat.

    V: (..., 2), D: (2,). Returns (..., 2).
    """
    V = np.asarray(V, dtype=float)
    D = np.asarray(D, dtype=float).reshape(2)
    n = np.hypot(D[0], D[1])
    if n == 0:
        return V.copy()
    d_hat = D / n
    return V - (n * (V @ d_hat) / (1 + n))[..., None] * d_hat


def ccd_rotation_matrix(psi_rad: float, front: bool) -> np.ndarray:
    """(2, 2) M with q = M @ d: mount-frame CCD offset d -> image axes (SPEC 2.3)."""
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    if front:
        return np.array([[c, s], [-s, c]])
    return np.array([[-c, s], [s, c]])


@dataclass(frozen=True)
class Camera:
    """The nine calibration constants of one BCAM.

    pivot_mm: (3,) pivot point in mount coordinates.
    axis_mrad: (2,) x, y components of the unit axis from the CCD centre to the pivot.
    ccd_to_pivot_mm: F. ccd_rotation_mrad: psi. distortion: (2,) D, dimensionless.
    sensor_code: signed sensor code (SPEC 2.2), negative for a rear-facing camera.
    """

    pivot_mm: np.ndarray
    axis_mrad: np.ndarray
    ccd_to_pivot_mm: float
    ccd_rotation_mrad: float
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(2))
    sensor_code: int = 1
    id: str = "BCAM"

    def __post_init__(self):
        object.__setattr__(self, "pivot_mm", np.asarray(self.pivot_mm, dtype=float).reshape(3))
        object.__setattr__(self, "axis_mrad", np.asarray(self.axis_mrad, dtype=float).reshape(2))
        object.__setattr__(self, "distortion",
                           np.asarray(self.distortion, dtype=float).reshape(2))
        sensor_for_code(self.sensor_code)  # validates the code
        values = np.r_[self.pivot_mm, self.axis_mrad, self.ccd_to_pivot_mm,
                       self.ccd_rotation_mrad, self.distortion]
        if not np.all(np.isfinite(values)):
            raise ValueError(f"the nine constants must be finite numbers, got {values.tolist()}")
        if np.hypot(*self.axis_mrad) >= 1000:
            raise ValueError(f"axis {self.axis_mrad} mrad is not inside the unit circle")
        if not self.ccd_to_pivot_mm > 0:
            raise ValueError(f"ccd_to_pivot_mm must be > 0, got {self.ccd_to_pivot_mm}")

    # --- derived geometry -------------------------------------------------------------
    @property
    def sensor(self) -> Sensor:
        return sensor_for_code(self.sensor_code)

    @property
    def front_facing(self) -> bool:
        return self.sensor_code > 0

    def axis(self) -> np.ndarray:
        """(3,) unit axis a = (ax, ay, s sqrt(1 - ax^2 - ay^2)), s = +1 front-facing."""
        ax, ay = self.axis_mrad * 1e-3
        s = 1.0 if self.front_facing else -1.0
        return np.array([ax, ay, s * np.sqrt(1.0 - ax * ax - ay * ay)])

    def ccd_centre_mm(self) -> np.ndarray:
        """(3,) C = P - F a, mount mm."""
        return self.pivot_mm - self.ccd_to_pivot_mm * self.axis()

    def _M(self) -> np.ndarray:
        return ccd_rotation_matrix(self.ccd_rotation_mrad * 1e-3, self.front_facing)

    # --- projections ------------------------------------------------------------------
    def image_of(self, p_mount: np.ndarray) -> np.ndarray:
        """Image points (um) of sources at p_mount: (..., 3) mm. Returns (..., 2).

        Straight line from the source through the pivot to the CCD plane z = C.z, then
        the CCD rotation, the cylindrical distortion and the sensor centre. Sources on the
        CCD's side of the pivot give meaningless points; no check is made.
        """
        p = np.asarray(p_mount, dtype=float)
        P, a, F = self.pivot_mm, self.axis(), self.ccd_to_pivot_mm
        u = p - P  # (..., 3)
        d = F * (a[:2] - a[2] * u[..., :2] / u[..., 2:3])  # (..., 2) r - C in mount xy
        q_mm = d @ self._M().T
        V_mm = distort(q_mm, self.distortion)
        return V_mm * 1000.0 + np.asarray(self.sensor.centre_um)

    def ccd_point_mm(self, p_image_um: np.ndarray) -> np.ndarray:
        """Mount coordinates (mm) of image points p_image_um: (..., 2). Returns (..., 3)."""
        V_mm = (np.asarray(p_image_um, dtype=float) - np.asarray(self.sensor.centre_um)) / 1000.0
        q = undistort(V_mm, self.distortion)
        d = q @ self._M()  # M is orthogonal: d = M^T q
        C = self.ccd_centre_mm()
        r = np.empty(d.shape[:-1] + (3,))
        r[..., :2] = C[:2] + d
        r[..., 2] = C[2]
        return r

    def bearing(self, p_image_um: np.ndarray, T_global_mount=None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Lines back to the sources of image points p_image_um: (..., 2) um.

        Returns (origin (3,), directions (..., 3) unit): the line through the pivot with
        direction unit(P - r), in mount coordinates, or in global coordinates when
        T_global_mount (a frames.Transform) is given.
        """
        r = self.ccd_point_mm(p_image_um)
        v = self.pivot_mm - r
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        if T_global_mount is None:
            return self.pivot_mm.copy(), v
        return T_global_mount.apply(self.pivot_mm), T_global_mount.apply_vector(v)

    # --- camera string ----------------------------------------------------------------
    def to_string(self, *, with_distortion: bool = False) -> str:
        """The field's one-line camera string (SPEC 2.3).

        The field's string has no distortion: with D != 0 it describes the camera only
        approximately (give the field the seven-constant fit's string instead, the lab's
        `field` method). with_distortion=True appends `Dx Dy` (dimensionless): this lab's
        own 11-field form, which it reads back; the field's software reads its first nine
        fields and silently drops D, so it is never a camera string for the field.
        """
        P, A = self.pivot_mm, self.axis_mrad
        s = (f"{self.id} {P[0]:.6f} {P[1]:.6f} {P[2]:.6f} {A[0]:.6f} {A[1]:.6f} "
             f"{self.sensor_code:d} {self.ccd_to_pivot_mm:.6f} {self.ccd_rotation_mrad:.6f}")
        if with_distortion:
            s += f" {self.distortion[0]:.9e} {self.distortion[1]:.9e}"
        return s

    @classmethod
    def from_string(cls, text: str) -> "Camera":
        """Parse a camera string: 9 tokens, or 11 with `Dx Dy` appended (to_string)."""
        tokens = text.split()
        if len(tokens) not in (9, 11):
            raise ValueError(f"camera string has {len(tokens)} fields, expected 9 "
                             "(id pivot.x pivot.y pivot.z axis.x axis.y code ccd_to_pivot "
                             "ccd_rotation) or 11 (with Dx Dy)")
        names = ["pivot.x", "pivot.y", "pivot.z", "axis.x", "axis.y", "code",
                 "ccd_to_pivot", "ccd_rotation", "Dx", "Dy"]
        values = []
        for name, tok in zip(names, tokens[1:]):
            try:
                values.append(int(tok) if name == "code" else float(tok))
            except ValueError:
                kind = "an integer" if name == "code" else "a number"
                raise ValueError(f"camera string field {name} is {tok!r}, expected {kind}") from None
        D = values[8:10] if len(values) == 10 else [0.0, 0.0]
        return cls(pivot_mm=values[0:3], axis_mrad=values[3:5], ccd_to_pivot_mm=values[6],
                   ccd_rotation_mrad=values[7], distortion=D, sensor_code=values[5],
                   id=tokens[0])

    def with_(self, **changes) -> "Camera":
        """A copy with some constants changed."""
        return replace(self, **changes)

    def constants(self) -> np.ndarray:
        """(9,) the nine constants in `core.constants.NAMES` order and units."""
        return np.array([*self.pivot_mm, *self.axis_mrad, self.ccd_to_pivot_mm,
                         self.ccd_rotation_mrad, *self.distortion])

    def constants_json(self) -> dict:
        """The nine constants keyed as in every JSON file of the lab (`core.constants`)."""
        return to_json(self.constants())

    @classmethod
    def from_constants(cls, v, *, sensor_code: int = 1, id: str = "BCAM") -> "Camera":
        """The camera of a constants vector v: (9,) in `core.constants.NAMES` order."""
        v = as_vector(v)
        return cls(pivot_mm=v[0:3], axis_mrad=v[3:5], ccd_to_pivot_mm=v[5],
                   ccd_rotation_mrad=v[6], distortion=v[7:9], sensor_code=sensor_code, id=id)
