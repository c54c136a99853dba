"""The camera's optical prescription as geometry, in the optics frame, and its ideal truth.

Order of calls: `Optics.from_bench(bench)` -> the surfaces (filter plate, lens, stop, two
mirrors, CCD) with their poses; `optics.image_um(p_ccd_optics)` maps points on the
physical CCD to image coordinates; `optics.ideal_camera()` gives the exact nine constants
of an ideal camera (thin lens, flat mirrors), with an offset stop the primed constants of
Appendix I. Both tracers (`scenes.reference`, numpy float64, and `scenes.mitsuba_optics`)
build on this one description.

The optics frame is the mount frame translated to the lens centre (`T_mount_optics` is a
pure translation), so that every surface lies within ~60 mm of the origin: Mitsuba works
in float32 and offsets its rays by ~1e-4 (1 + |p|). The unfolded axis runs along -z from
the lens; mirror 1 folds it to +y, mirror 2 back to +z. This module traces nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from virtual_bench.core.bench import Bench
from virtual_bench.core.camera import Camera
from virtual_bench.core.frames import rotation_about
from virtual_bench.core.height_map import read_height_map
from virtual_bench.core.sensors import Sensor, sensor_by_name

from .figure import HeightMap, Quadratic, SurfaceFigure, Zernike, zernike_mm

SQRT_HALF = np.sqrt(0.5)


def reflect_point(p: np.ndarray, centre: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Points p (..., 3) reflected through the plane (centre, unit normal)."""
    return p - 2.0 * ((p - centre) @ normal)[..., None] * normal


def reflect_vector(v: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Directions v (..., 3) reflected by a plane of unit normal."""
    return v - 2.0 * (v @ normal)[..., None] * normal


@dataclass(frozen=True)
class FiguredPlane:
    """A nominally flat surface: centre, unit normal n (the figure's + direction), in-plane
    unit axes u, v (optics frame) and its figure, a sag along n at in-plane (a, b) mm."""

    centre: np.ndarray  # (3,)
    n: np.ndarray       # (3,)
    u: np.ndarray       # (3,)
    v: np.ndarray       # (3,)
    figure: SurfaceFigure = SurfaceFigure()

    def sag(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sag (mm) and its derivatives d/da, d/db at in-plane coordinates a, b (mm)."""
        return self.figure.sag(a, b)

    def surface(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (..., 3) and unit normals (..., 3, on n's side) at in-plane (a, b)."""
        z, du, dv = self.sag(a, b)
        p = self.centre + a[..., None] * self.u + b[..., None] * self.v + z[..., None] * self.n
        nrm = self.n - du[..., None] * self.u - dv[..., None] * self.v
        return p, nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)

    def local(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """In-plane coordinates (a, b) of points p (..., 3)."""
        rel = p - self.centre
        return rel @ self.u, rel @ self.v


@dataclass(frozen=True)
class Mirror:
    """A square front-surface mirror. centre, n (facing the incoming light), u, v: its
    nominal pose, where the design puts it (the fold, the CCD's pose and `unfold` use
    it); `plane`: the surface as built, turned by tilt_rad about u and v and moved by
    decentre_mm along them, with its figure (see `scenes.figure`). half_mm: from the
    centre to each edge, in the plane's own axes. sph_mm, cyl_mm, axis_rad: the
    quadratic terms of the figure, kept by name."""

    centre: np.ndarray  # (3,)
    n: np.ndarray       # (3,)
    u: np.ndarray       # (3,)
    v: np.ndarray       # (3,)
    half_mm: float
    plane: FiguredPlane
    sph_mm: float = 0.0
    cyl_mm: float = 0.0
    axis_rad: float = 0.0
    tilt_rad: tuple = (0.0, 0.0)
    decentre_mm: tuple = (0.0, 0.0)
    grid: int = 201

    @property
    def is_flat(self) -> bool:
        return self.plane.figure.is_flat

    @property
    def is_aligned(self) -> bool:
        """No tilt (a decentre of a flat mirror changes nothing but where its edges are)."""
        return not any(self.tilt_rad)

    def sag(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sag (mm) and its derivatives at the built surface's in-plane (a, b) (mm)."""
        return self.plane.sag(a, b)

    def surface(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (..., 3) and unit normals (..., 3) of the built, figured surface."""
        return self.plane.surface(a, b)


@dataclass(frozen=True)
class Optics:
    """One BCAM's optics in the optics frame (mm). See the module docstring."""

    sensor: Sensor
    lens_mount_mm: np.ndarray  # (3,) T_mount_optics translation
    lens: dict                 # the bench's camera.lens table
    filter: dict | None        # camera.filter with z_back_mm, z_front_mm, n_front added,
                               # and its faces as FiguredPlane "front" and "back"
    stop_z_mm: float
    stop_centre_mm: np.ndarray  # (2,) x, y
    stop_radius_mm: float
    mirrors: tuple[Mirror, Mirror]
    ccd_virtual_mm: np.ndarray  # (3,) sensor centre on the unfolded CCD
    ccd_ex: np.ndarray         # (3,) image x axis, unfolded
    ccd_ey: np.ndarray         # (3,) image y axis, unfolded
    wavelength_nm: float
    camera_id: str

    @classmethod
    def from_bench(cls, bench: Bench) -> "Optics":
        """The surfaces of bench's camera (see the module docstring for the layout)."""
        cam, lens, stop, fold = (bench["camera"], bench["camera.lens"], bench["camera.stop"],
                                 bench["camera.fold"])
        lam_mm = bench.wavelength_nm * 1e-6
        filt = bench["camera.filter"]
        if filt["present"]:
            front = lens["centre_thickness_mm"] / 2 if lens["kind"] == "thick" else 0.0
            filt["z_back_mm"] = front + filt["gap_mm"]
            filt["z_front_mm"] = filt["z_back_mm"] + filt["thickness_mm"]
            w = filt["wedge_mrad"] * 1e-3
            filt["n_front"] = [0.0, -np.sin(w), np.cos(w)]
            filt["front"] = _filter_face(filt["z_front_mm"], np.array(filt["n_front"]),
                                         filt["front_zernike_waves"], lam_mm, filt["radius_mm"])
            filt["back"] = _filter_face(filt["z_back_mm"], np.array([0.0, 0.0, 1.0]),
                                        filt["back_zernike_waves"], lam_mm, filt["radius_mm"])
        else:
            filt = None
        m1 = fold["mirror1_distance_mm"]
        c1, n1 = np.array([0.0, 0.0, -m1]), np.array([0.0, SQRT_HALF, SQRT_HALF])
        c2 = np.array([0.0, fold["mirror_separation_mm"], -m1])
        n2 = np.array([0.0, -SQRT_HALF, SQRT_HALF])
        mirrors = tuple(_mirror(c, n, bench[f"camera.mirror{k}"], lam_mm)
                        for k, (c, n) in enumerate(((c1, n1), (c2, n2)), start=1))
        psi = fold["ccd_rotation_mrad"] * 1e-3
        ex = np.array([np.cos(psi), np.sin(psi), 0.0])
        ey = np.array([-np.sin(psi), np.cos(psi), 0.0])
        a_v = np.array([*fold["ccd_shift_mm"], -fold["ccd_path_mm"]])
        return cls(sensor_by_name(cam["sensor"]), np.array(lens["centre_mount_mm"]), lens,
                   filt, -stop["distance_behind_lens_mm"], np.array(stop["offset_mm"]),
                   stop["diameter_mm"] / 2, mirrors, a_v, ex, ey,
                   bench.wavelength_nm, cam["id"])

    def mount_to_optics(self, p_mount: np.ndarray) -> np.ndarray:
        """Points (..., 3) mount -> optics frame (a translation)."""
        return np.asarray(p_mount, dtype=float) - self.lens_mount_mm

    def fold(self, p_virtual: np.ndarray) -> np.ndarray:
        """Points (..., 3) of the unfolded space -> the folded path after mirror 2 (through
        mirror 1's nominal plane, then mirror 2's): the inverse of `unfold`."""
        m1, m2 = self.mirrors
        return reflect_point(reflect_point(p_virtual, m1.centre, m1.n), m2.centre, m2.n)

    def fold_vector(self, v_virtual: np.ndarray) -> np.ndarray:
        """Directions (..., 3) of the unfolded space -> the folded path after mirror 2."""
        m1, m2 = self.mirrors
        return reflect_vector(reflect_vector(v_virtual, m1.n), m2.n)

    @property
    def ccd_centre_mm(self) -> np.ndarray:
        """(3,) the physical sensor centre: the virtual one, folded."""
        return self.fold(self.ccd_virtual_mm)

    @property
    def ccd_normal(self) -> np.ndarray:
        """(3,) the physical CCD's normal, facing the light: the virtual +z, folded."""
        return self.fold_vector(np.array([0.0, 0.0, 1.0]))

    def unfold(self, p_optics: np.ndarray) -> np.ndarray:
        """Points (..., 3) of the folded path after mirror 2 -> the unfolded (virtual) space,
        through the nominal (flat) mirror planes."""
        m1, m2 = self.mirrors
        return reflect_point(reflect_point(p_optics, m2.centre, m2.n), m1.centre, m1.n)

    def unfold_vector(self, v_optics: np.ndarray) -> np.ndarray:
        """Directions (..., 3) of the folded path after mirror 2 -> the unfolded space (the
        inverse of `fold_vector`)."""
        m1, m2 = self.mirrors
        return reflect_vector(reflect_vector(v_optics, m2.n), m1.n)

    def image_um(self, p_ccd_optics: np.ndarray) -> np.ndarray:
        """Image coordinates (..., 2) um of points on the physical CCD (..., 3)."""
        d = self.unfold(p_ccd_optics) - self.ccd_virtual_mm
        q = np.stack([d @ self.ccd_ex, d @ self.ccd_ey], axis=-1)
        return np.asarray(self.sensor.centre_um) + 1000.0 * q

    def ideal_camera(self) -> Camera:
        """The exact nine constants of this camera if it is ideal; Appendix I's primed
        constants for an offset stop (b, gamma). Raises ValueError for a thick lens or a
        figured mirror (their constants are found by calibration, not by formula)."""
        if self.lens["kind"] != "thin":
            raise ValueError("ideal_camera: the lens is thick: only a thin lens has exact "
                             "constants (camera.lens.kind = 'thin')")
        if not all(m.is_flat and m.is_aligned for m in self.mirrors) or (
                self.filter is not None):
            raise ValueError("ideal_camera: needs flat, untilted mirrors and no IR filter "
                             "plate (scenes.truth gives the constants of any other camera)")
        f, g = self.lens["focal_length_mm"], -self.stop_z_mm
        alpha = -self.ccd_virtual_mm[2]
        b, s = self.stop_centre_mm, self.ccd_virtual_mm[:2]
        r0, hp = g * f / (f - g), b * f / (f - g)
        yc, fz = b * (f - alpha) / (f - g), f * (alpha - g) / (f - g)
        L = self.lens_mount_mm
        P = np.array([L[0] + hp[0], L[1] + hp[1], L[2] - r0])
        C = np.array([L[0] + hp[0] - yc[0] + s[0], L[1] + hp[1] - yc[1] + s[1], P[2] - fz])
        F = float(np.linalg.norm(P - C))
        a = (P - C) / F
        psi = np.arctan2(self.ccd_ex[1], self.ccd_ex[0])
        return Camera(pivot_mm=P, axis_mrad=a[:2] * 1e3, ccd_to_pivot_mm=F,
                      ccd_rotation_mrad=psi * 1e3, distortion=np.zeros(2),
                      sensor_code=self.sensor.code, id=self.camera_id)


def mirror_figure(table: dict, lam_mm: float) -> SurfaceFigure:
    """The figure of a bench mirror table: quadratic, Zernike and height-map terms."""
    terms = []
    h = table["half_size_mm"]
    if table["sag_spherical_waves"] or table["sag_cylindrical_waves"]:
        terms.append(Quadratic(table["sag_spherical_waves"] * lam_mm,
                               table["sag_cylindrical_waves"] * lam_mm,
                               np.radians(table["cylinder_axis_deg"]), h))
    zern = zernike_mm(table["zernike_waves"], lam_mm)
    if zern:
        terms.append(Zernike(zern, table["zernike_radius_mm"]))
    if table["height_map_file"]:
        heights_nm = read_height_map(table["height_map_file"], where="height_map_file")
        terms.append(HeightMap(heights_nm * 1e-6, table["height_map_spacing_mm"]))
    return SurfaceFigure(tuple(terms))


def _mirror(centre, n, table, lam_mm) -> Mirror:
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(n, u)
    tilt = tuple(t * 1e-3 for t in table["tilt_mrad"])
    dec = tuple(table["decentre_mm"])
    R = rotation_about(v, tilt[1]) @ rotation_about(u, tilt[0])
    plane = FiguredPlane(centre + dec[0] * u + dec[1] * v, R @ n, R @ u, R @ v,
                         mirror_figure(table, lam_mm))
    return Mirror(centre, n, u, v, table["half_size_mm"], plane,
                  table["sag_spherical_waves"] * lam_mm, table["sag_cylindrical_waves"] * lam_mm,
                  np.radians(table["cylinder_axis_deg"]), tilt, dec, table["grid"])


def _filter_face(z_mm: float, n: np.ndarray, table: dict, lam_mm: float, radius_mm: float
                 ) -> FiguredPlane:
    """One face of the IR filter plate: through (0, 0, z_mm), normal n (towards +z), u
    along x, its figure (sag along n) from a Zernike table over the plate's radius."""
    u = np.array([1.0, 0.0, 0.0])
    zern = zernike_mm(table, lam_mm)
    fig = SurfaceFigure((Zernike(zern, radius_mm),) if zern else ())
    return FiguredPlane(np.array([0.0, 0.0, z_mm]), n, u, np.cross(n, u), fig)
