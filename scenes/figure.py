"""Surface figures: the sag of a nominally flat surface as a function of its in-plane
coordinates, with exact first and second derivatives.

Order of calls: build the terms (`Quadratic`, `Zernike`, `HeightMap`) and sum them in a
`SurfaceFigure`; then `figure.sag(a, b)` -> (z, dz/da, dz/db) and `figure.hessian(a, b)`
-> (d2z/da2, d2z/dadb, d2z/db2), all mm, at in-plane coordinates a, b (mm, any shape).
Both tracers use `sag` (the reference for its Newton intersection and analytic normals,
the meshes for their vertices and normals); the first-order theory uses `hessian`.

Zernike terms follow Noll (1976): index j >= 1, RMS-normalised over the unit circle, even
j with cos(m theta), odd j with sin(m theta); theta runs from the surface's a axis to its
b axis, and the polynomials are evaluated as polynomials in (a, b) / radius, also
outside the circle (a square mirror's corners). A height map is a bicubic interpolating
spline (scipy's RectBivariateSpline) through the measured grid: its derivatives are the
spline's own, so the surface and its normals agree exactly. Nothing here traces rays.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import polynomial as P
from scipy.interpolate import RectBivariateSpline
from scipy.signal import convolve2d
from scipy.special import comb, factorial


def noll_nm(j: int) -> tuple[int, int]:
    """(n, m) of Noll index j >= 1; m > 0 for cos(m theta), m < 0 for sin, 0 radial."""
    if j < 1:
        raise ValueError(f"Noll index {j}: expected j >= 1")
    n, rest = 0, j - 1
    while rest > n:
        n += 1
        rest -= n
    m = (n % 2) + 2 * ((rest + (n + 1) % 2) // 2)
    return n, (m if j % 2 == 0 or m == 0 else -m)


def _xy_power(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Re and Im of (x + i y)^m as 2-D coefficient arrays C[i, k] of x^i y^k."""
    re, im = np.zeros((m + 1, m + 1)), np.zeros((m + 1, m + 1))
    for k in range(m + 1):
        c = comb(m, k, exact=True)  # x^(m-k) (i y)^k
        if k % 2 == 0:
            re[m - k, k] = c * (-1) ** (k // 2)
        else:
            im[m - k, k] = c * (-1) ** ((k - 1) // 2)
    return re, im


def zernike_coefficients(j: int) -> np.ndarray:
    """The Noll Zernike Z_j as a 2-D coefficient array C[i, k] of x^i y^k (unit circle)."""
    n, m = noll_nm(j)
    am = abs(m)
    norm = np.sqrt(n + 1) if m == 0 else np.sqrt(2 * (n + 1))
    re, im = _xy_power(am)
    angular = re if m >= 0 else im
    r2 = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # x^2 + y^2
    out = np.zeros((n + 1, n + 1))
    for k in range((n - am) // 2 + 1):
        c = (-1) ** k * factorial(n - k, exact=True) / (
            factorial(k, exact=True) * factorial((n + am) // 2 - k, exact=True)
            * factorial((n - am) // 2 - k, exact=True))
        term = angular
        for _ in range((n - 2 * k - am) // 2):
            term = convolve2d(term, r2)
        out[:term.shape[0], :term.shape[1]] += c * term
    return norm * out


@dataclass(frozen=True)
class Quadratic:
    """The bench's quadratic figure: sag = [sph (a^2 + b^2) + cyl w^2] / h^2 with
    w = -a sin(axis) + b cos(axis) across the cylinder's axis (mm)."""

    sph_mm: float
    cyl_mm: float
    axis_rad: float
    half_mm: float

    def _h(self):
        h2 = self.half_mm ** 2
        s, c = np.sin(self.axis_rad), np.cos(self.axis_rad)
        haa = 2 * (self.sph_mm + self.cyl_mm * s * s) / h2
        hab = -2 * self.cyl_mm * s * c / h2
        hbb = 2 * (self.sph_mm + self.cyl_mm * c * c) / h2
        return haa, hab, hbb

    def sag(self, a, b):
        haa, hab, hbb = self._h()
        return (0.5 * haa * a * a + hab * a * b + 0.5 * hbb * b * b,
                haa * a + hab * b, hab * a + hbb * b)

    def hessian(self, a, b):
        haa, hab, hbb = self._h()
        one = np.ones_like(np.asarray(a, dtype=float))
        return haa * one, hab * one, hbb * one


@dataclass(frozen=True)
class Zernike:
    """A sum of Noll Zernike terms: coefficients {j: sag mm} over a circle of radius_mm."""

    coefficients_mm: dict
    radius_mm: float
    _c: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        size = max([noll_nm(j)[0] for j in self.coefficients_mm] + [0]) + 1
        c = np.zeros((size, size))
        for j, v in self.coefficients_mm.items():
            z = zernike_coefficients(int(j))
            c[:z.shape[0], :z.shape[1]] += v * z
        object.__setattr__(self, "_c", c)

    def sag(self, a, b):
        r = self.radius_mm
        x, y = np.asarray(a, float) / r, np.asarray(b, float) / r
        c = self._c
        return (P.polyval2d(x, y, c), P.polyval2d(x, y, P.polyder(c, axis=0)) / r,
                P.polyval2d(x, y, P.polyder(c, axis=1)) / r)

    def hessian(self, a, b):
        r = self.radius_mm
        x, y = np.asarray(a, float) / r, np.asarray(b, float) / r
        c = self._c
        cx, cy = P.polyder(c, axis=0), P.polyder(c, axis=1)
        return (P.polyval2d(x, y, P.polyder(cx, axis=0)) / r ** 2,
                P.polyval2d(x, y, P.polyder(cx, axis=1)) / r ** 2,
                P.polyval2d(x, y, P.polyder(cy, axis=1)) / r ** 2)


class HeightMap:
    """A measured grid of heights (rows along b, columns along a, centred), mm, spacing
    spacing_mm, as a bicubic interpolating spline. Outside the grid the spline is held at
    its edge (coordinates are clipped to the grid)."""

    def __init__(self, heights_mm: np.ndarray, spacing_mm: float):
        h = np.asarray(heights_mm, dtype=float)  # (rows, columns)
        self.shape = h.shape
        self.b = (np.arange(h.shape[0]) - (h.shape[0] - 1) / 2) * spacing_mm  # (rows,)
        self.a = (np.arange(h.shape[1]) - (h.shape[1] - 1) / 2) * spacing_mm  # (columns,)
        self.spline = RectBivariateSpline(self.b, self.a, h, kx=3, ky=3, s=0)

    def _ev(self, a, b, da, db):
        a = np.clip(np.asarray(a, float), self.a[0], self.a[-1])
        b = np.clip(np.asarray(b, float), self.b[0], self.b[-1])
        return self.spline.ev(b, a, dx=db, dy=da)

    def sag(self, a, b):
        return self._ev(a, b, 0, 0), self._ev(a, b, 1, 0), self._ev(a, b, 0, 1)

    def hessian(self, a, b):
        return self._ev(a, b, 2, 0), self._ev(a, b, 1, 1), self._ev(a, b, 0, 2)


@dataclass(frozen=True)
class SurfaceFigure:
    """The sum of figure terms (module docstring); no terms: a flat surface."""

    terms: tuple = ()

    @property
    def is_flat(self) -> bool:
        return not self.terms

    def _summed(self, part: str, a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The three arrays of every term's `part` (sag or hessian), added, in term order."""
        z = [np.zeros_like(np.asarray(a, dtype=float)) for _ in range(3)]
        for t in self.terms:
            for acc, v in zip(z, getattr(t, part)(a, b)):
                acc += v
        return z[0], z[1], z[2]

    def sag(self, a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, dz/da, dz/db), mm, each of the shape of a and b."""
        return self._summed("sag", a, b)

    def hessian(self, a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d2z/da2, d2z/dadb, d2z/db2), 1/mm, each of the shape of a and b."""
        return self._summed("hessian", a, b)


def zernike_mm(table: dict, lam_mm: float) -> dict:
    """{Noll j: sag mm} of a bench Zernike table {"Z<j>": waves} (zero terms left out)."""
    return {int(k[1:]): v * lam_mm for k, v in table.items() if v}
