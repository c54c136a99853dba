"""The true nine constants of any bench's camera, figured or not, by two independent
routes, and the part of the camera's map the nine constants cannot hold (its model error).

Order of calls: `camera_truth(optics, ranges_mm=..., field_um=...)` -> `Truth`:
1. route A, first-order theory (`scenes.first_order`): the pivot, axis, F, psi and D of
   the paraxial system with the mirrors and the filter as phase screens;
2. route B, a local fit of the float64 tracer's map: point sources on a grid over the
   field (images of `grid` x `grid` points over field_um at every range), the light
   centroid of each by an exact quadrature of the stop (`scenes.aim`: rays aimed at a
   polar Gauss grid of the stop, traced by `scenes.reference`), and the nine-constant
   model fitted to them by least squares (scipy's Levenberg-Marquardt) from route A;
3. the comparison: the constants' differences, and the RMS over the grid of the two
   cameras' images (um), beside the fit's residual RMS (the model error).
`truth.to_json()` is what `truth.json` and a session's truth hold. For an ideal camera
(thin lens, flat aligned mirrors, no filter) route A is `Optics.ideal_camera` to
rounding and route B agrees to the light's weighting over the pupil (~1e-3 um).

Route B's centroids are a point source's, not a 2 mm hole's (the map's curvature over
the hole, ~1e-5 um, is left out); the fit has no noise to weigh and weighs every point
alike. Neither route fits to rendered images: the renders are what the truth judges.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from virtual_bench.core.camera import Camera, ccd_rotation_matrix
from virtual_bench.core.constants import difference, to_json

from .aim import aimed_rays, disk_nodes
from .first_order import FirstOrder, camera_from_map, first_order_camera
from .optics import Optics
from .reference import trace_reference

#: Points per side of the field grid, and the stop quadrature (radial x angular).
GRID, NODES = 5, (12, 24)


def point_centroids_um(optics: Optics, p_sources_mount: np.ndarray, *, nodes=NODES
                       ) -> np.ndarray:
    """Light centroids (S, 2) um of point sources at p_sources_mount (S, 3) (Lambertian,
    facing the camera along mount -z), by the stop quadrature (module docstring), on the
    CCD's plane whether or not within the sensor's edges; light that misses a mirror's
    edge is lost (vignetting: the quadrature is then less exact). Raises ValueError if
    a source's light misses entirely."""
    p = optics.mount_to_optics(np.atleast_2d(p_sources_mount))
    pts, w = disk_nodes(optics, *nodes)
    rays = aimed_rays(optics, p, pts, weights=w)
    res = trace_reference(optics, rays, clip_sensor=False)
    wt = res["w"].reshape(len(p), -1)  # (S, K)
    if not np.all(wt.sum(axis=1) > 0):
        raise ValueError("point_centroids_um: a source's light misses the CCD: it lies "
                         "outside the camera's field")
    img = res["image_um"].reshape(len(p), -1, 2)  # (S, K, 2)
    return np.einsum("sk,skj->sj", wt, img) / wt.sum(axis=1)[:, None]


def field_sources_mount(camera: Camera, ranges_mm, field_um, grid: int = GRID) -> np.ndarray:
    """Sources (len(ranges) * grid^2, 3) mount mm whose images under camera fall on a
    grid x grid grid over field_um (x_min, y_min, x_max, y_max) um, at each range
    (mm along the mount z from the pivot)."""
    x0, y0, x1, y1 = field_um
    gx, gy = np.meshgrid(np.linspace(x0, x1, grid), np.linspace(y0, y1, grid))
    img = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (G, 2)
    P, d = camera.bearing(img)
    return np.concatenate([P + d * (R / d[:, 2:3]) for R in ranges_mm])


def _model_um(theta: np.ndarray, p_mount: np.ndarray, centre_um) -> np.ndarray:
    """Images (S, 2) um of the model in its fitted parameters theta (9,): pivot (3), the
    axis's x, y (2), K (4, row-major, mm)."""
    P, axy, K = theta[:3], theta[3:5], theta[5:9].reshape(2, 2)
    az = np.sqrt(1 - axy @ axy)
    u = p_mount - P
    w = axy - az * u[:, :2] / u[:, 2:3]
    return 1000.0 * w @ K.T + np.asarray(centre_um)


def fit_map(p_mount: np.ndarray, images_um: np.ndarray, start: Camera) -> tuple[Camera,
                                                                              np.ndarray]:
    """The nine-constant camera that best maps p_mount (S, 3) to images_um (S, 2) (least
    squares from start), and its residuals (S, 2) um. Front-facing cameras only."""
    a, D = start.axis(), start.distortion
    A0 = start.ccd_to_pivot_mm * (np.eye(2) + np.outer(D, D) / max(np.linalg.norm(D), 1e-300))
    K0 = A0 @ ccd_rotation_matrix(start.ccd_rotation_mrad * 1e-3, start.front_facing)
    theta0 = np.concatenate([start.pivot_mm, a[:2], K0.ravel()])
    centre = start.sensor.centre_um

    def res(th):
        return (_model_um(th, p_mount, centre) - images_um).ravel()
    sol = least_squares(res, theta0, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15, max_nfev=2000)
    th = sol.x
    axy = th[3:5]
    axis = np.array([*axy, np.sqrt(1 - axy @ axy)])
    cam = camera_from_map(th[:3], axis, th[5:9].reshape(2, 2), sensor_code=start.sensor_code,
                          id=start.id)
    return cam, sol.fun.reshape(-1, 2)


@dataclass
class Truth:
    """Both routes' cameras and how they compare (module docstring)."""

    first_order: FirstOrder
    local_fit: Camera
    p_grid_mount: np.ndarray  # (S, 3) the grid's sources
    residuals_um: np.ndarray  # (S, 2) the local fit's, over the grid
    routes_rms_um: float      # RMS over the grid of the two cameras' images' difference
    ranges_mm: tuple
    field_um: tuple
    grid: int

    @property
    def camera(self) -> Camera:
        """The truth: the local fit of the exact map (route B)."""
        return self.local_fit

    def image_rms_um(self, camera: Camera) -> float:
        """RMS (per coordinate) over the grid's sources of camera's images minus the
        truth's: how far apart two cameras are where it matters, in um."""
        d = camera.image_of(self.p_grid_mount) - self.local_fit.image_of(self.p_grid_mount)
        return float(np.sqrt(np.mean(d ** 2)))

    @property
    def model_error_um(self) -> float:
        """RMS over the grid (per coordinate) of what the nine constants cannot hold."""
        return float(np.sqrt(np.mean(self.residuals_um ** 2)))

    def to_json(self) -> dict:
        a, b = self.first_order.camera.constants(), self.local_fit.constants()
        from_first = difference(a, b)
        return {"camera": self.local_fit.constants_json(),
                "camera_string": self.local_fit.to_string(with_distortion=True),
                "first_order": self.first_order.camera.constants_json(),
                "local_fit": self.local_fit.constants_json(),
                "first_order_minus_local_fit": to_json(from_first),
                "routes_rms_um": self.routes_rms_um,
                "model_error_rms_um": self.model_error_um,
                "model_error_max_um": float(np.abs(self.residuals_um).max()),
                "pupil_astigmatism_mm": self.first_order.pupil_astigmatism_mm,
                "ranges_mm": list(self.ranges_mm), "field_um": list(self.field_um),
                "grid": self.grid, "quadrature": list(NODES),
                "method": "camera = local fit of the float64 tracer's light centroids of "
                          "point sources over the field (route B); first_order = paraxial "
                          "theory with phase screens (route A)"}


def field_of(camera: Camera, p_sources_mount: np.ndarray, *, margin: float = 0.1
             ) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) um of the images of p_sources_mount (N, 3) under
    camera, widened by margin x its size on each side."""
    img = camera.image_of(np.asarray(p_sources_mount, float))
    lo, hi = img.min(axis=0), img.max(axis=0)
    pad = margin * (hi - lo)
    return (*(lo - pad), *(hi + pad))


def ranges_of(p_sources_mount: np.ndarray, pivot_mm: np.ndarray, *, bin_mm: float = 100.0
              ) -> tuple[float, ...]:
    """The distinct ranges (mm along mount z from pivot_mm) of sources (N, 3): their
    distances grouped within bin_mm, each group's mean."""
    z = np.sort(np.asarray(p_sources_mount, float)[:, 2] - pivot_mm[2])
    groups = np.split(z, np.flatnonzero(np.diff(z) > bin_mm) + 1)
    return tuple(float(g.mean()) for g in groups)


def truth_for_sources(optics: Optics, p_sources_mount: np.ndarray, *, grid: int = GRID
                      ) -> Truth:
    """`camera_truth` over the field and the ranges of a calibration's sources (N, 3),
    mount mm: the grid covers their images (widened by 10 %) at each of their ranges."""
    fo = first_order_camera(optics)
    ranges = ranges_of(p_sources_mount, fo.camera.pivot_mm)
    fo = first_order_camera(optics, ranges_mm=ranges)
    return camera_truth(optics, ranges_mm=ranges, field_um=field_of(fo.camera, p_sources_mount),
                        grid=grid)


def camera_truth(optics: Optics, *, ranges_mm=(1200.0, 2600.0), field_um=None,
                 grid: int = GRID) -> Truth:
    """Both routes for optics (module docstring). ranges_mm: source distances along the
    mount z from the pivot; field_um: (x_min, y_min, x_max, y_max) of the images the
    grid covers (default: the sensor's middle half)."""
    fo = first_order_camera(optics, ranges_mm=ranges_mm)
    if field_um is None:
        w, h = optics.sensor.size_um
        field_um = (w / 4, h / 4, 3 * w / 4, 3 * h / 4)
    p = field_sources_mount(fo.camera, ranges_mm, field_um, grid)
    img = point_centroids_um(optics, p)
    cam, res = fit_map(p, img, fo.camera)
    diff = fo.camera.image_of(p) - cam.image_of(p)
    return Truth(fo, cam, p, res, float(np.sqrt(np.mean(diff ** 2))), tuple(ranges_mm),
                 tuple(float(v) for v in field_um), grid)
