"""Scalar diffraction from the exit pupil, with the wavefront the optics actually have, as
a correction to the geometric spot images.

Order of calls: `Diffraction(optics)` once per renderer; `diffraction.correction(hole,
radiance, roi_px=...)` -> the change (rows, columns) of a spot's pixel irradiance, per
unit of its flux, that turns the geometric image into the diffracted one, over a region
of interest; `wavefront(optics, p_source)` and `psf_pair(...)` are its parts.

How (and why it is cheap): a spot is the source's image S (the hole's radiance mapped
through the camera's local affine map, noise-free) blurred by the point-spread function
of its field point. The ray tracers render S (x) P_g, the geometric PSF; the diffracted
spot is S (x) P_d. So the image is the tracer's render plus S (x) (P_d - P_g), computed
once per field point (cached by the hole's exact position: a kernel is a function of the
optics and the hole alone, never of which holes a process rendered before, so that a
resumed session renders the images of an uninterrupted one) on a
grid PIXEL_CELLS times finer than the pixels, by an FFT convolution (scipy), and
integrated over the pixels. P_d and P_g come from one set of rays: from the source's
centre through a PUPIL_SAMPLES^2 grid of the stop (aimed, `scenes.aim`; the grid along
the image axes, the stop's rim anti-aliased by each cell's covered fraction), traced by
the float64 tracer with their optical paths; W is the optical path to the reference
sphere about the chief ray's image point (through the stop's centre, in the unfolded
frame). P_d = |sum A exp(2 pi i (W / lambda + xi . x / (lambda R)))|^2 (a matrix DFT
onto the chosen grid, numpy), P_g the rays' landings deposited cloud-in-cell. Both are
normalised over the kernel's window (the geometric blur plus WING_PX pixels: P_d's
wings beyond it, ~2 % of an Airy pattern's light, are given back to the window in
proportion) and P_d is centred on P_g's centroid (the DFT evaluated at shifted points):
in paraxial optics the centroid of the diffraction pattern is the mean ray (exact), and
the window's truncation of asymmetric wings is what moves it here (measured in
benchmarks/diffraction.py). So diffraction changes a spot's shape, never its flux or its
light centroid. The LED's bandwidth averages P_d over wavelengths (Gauss-Hermite nodes of
a Gaussian of the bench's FWHM); glass dispersion is not modelled.

It leaves out: the PSF's change across the 2 mm hole (~1.7 mrad of field), polarisation,
the wings beyond the window, the fourth-order remainder of an ideal thin lens's phase.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import fftconvolve

from .aim import aimed_rays, centre_jacobian_inverse
from .optics import Optics
from .rays import Hole, RadianceMap
from .reference import trace_reference

PUPIL_SAMPLES = 48  # grid cells across the exit pupil's diameter
PIXEL_CELLS = 4     # fine cells per pixel side (2.5 um on a TC255P)
WING_PX = 24        # the kernel's reach beyond the geometric blur, pixels
COVERAGE_SUB = 8    # sub-samples per cell side for the rim's covered fraction
#: The aim at the corrected grid starts from the rays aimed at the last one (its targets
#: moved by ~um): two steps reach what four from the straight lines do (to ~1e-12 mm,
#: tests/test_diffraction.py).
WARM = {"iterations": 2}


@dataclass
class Wavefront:
    """The exit pupil of one field point: a grid of cells on the stop, axes along the
    image's x and y. xi_mm: (n,) cell centres along each axis from the stop's centre;
    amplitude: (n, n) [row = y, column = x], 0 outside; opd_mm: (n, n) the optical path
    to the reference sphere minus the chief ray's; landing_um: (n, n, 2) image points of
    the cells' rays; chief_um: (2,); radius_mm: the reference sphere's radius."""

    xi_mm: np.ndarray
    amplitude: np.ndarray
    opd_mm: np.ndarray
    landing_um: np.ndarray
    chief_um: np.ndarray
    radius_mm: float


def _sphere_points(optics: Optics, res: dict, e1: np.ndarray, e2: np.ndarray, c: np.ndarray,
                   d_c: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Where each traced ray's last segment, unfolded, meets the reference sphere (centre
    c, radius): its coordinates (K, 2) mm along e1, e2, and the distance t (K,) back
    from the CCD to it."""
    p_v = optics.unfold(res["p_ccd"])
    d_v = optics.unfold_vector(res["d_ccd"])
    delta = p_v - c
    b = np.einsum("ij,ij->i", delta, d_v)
    t = b + np.sqrt(b * b - np.einsum("ij,ij->i", delta, delta) + radius * radius)
    pts = p_v - t[:, None] * d_v - (c - radius * d_c)  # from the sphere's pole
    return np.stack([pts @ e1, pts @ e2], axis=1), t


def wavefront(optics: Optics, p_source_optics: np.ndarray, *, n: int = PUPIL_SAMPLES,
              iterations: int = 1) -> Wavefront:
    """The wavefront of a point source at p_source_optics (3,) (module docstring): rays
    aimed so that they meet the reference sphere on a regular n x n grid (the exit pupil
    is the stop seen through the figured mirrors, not the stop itself), each cell's
    amplitude from the light its ray carries per unit of the sphere's area and the share
    of the cell inside the stop."""
    r, b0 = optics.stop_radius_mm, np.asarray(optics.stop_centre_mm, float)
    ex, ey = optics.ccd_ex[:2], optics.ccd_ey[:2]
    p_src = np.asarray(p_source_optics, float)[None]
    jinv = centre_jacobian_inverse(optics, p_src)  # the same for every aim below
    aim0 = aimed_rays(optics, p_src, b0[None], jinv=jinv)
    chief = trace_reference(optics, aim0, clip_stop=False)
    c = optics.unfold(chief["p_ccd"])[0]
    d_c = optics.unfold_vector(chief["d_ccd"])[0]
    radius = abs((optics.stop_z_mm - c[2]) / d_c[2])
    e1 = np.array([*ex, 0.0]) - (np.array([*ex, 0.0]) @ d_c) * d_c
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d_c, e1) * np.sign(np.cross(d_c, e1)[:2] @ ey)
    g = (np.arange(n) - (n - 1) / 2) * (2 * r / n)  # (n,) the sphere's grid
    G = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)  # (n*n, 2) [row = y]
    xi = G.copy()  # stop coordinates along ex, ey
    start = None  # the last rays' lens-plane points: where the next aim starts
    for _ in range(iterations):
        aim = aimed_rays(optics, p_src, b0 + xi @ np.array([ex, ey]), flux=False,
                         start_e=start, jinv=jinv, **({} if start is None else WARM))
        res = trace_reference(optics, aim, clip_stop=False)
        s, t = _sphere_points(optics, res, e1, e2, c, d_c, radius)
        xi, start = xi + (G - s), aim["e"]
    res = trace_reference(optics, aimed_rays(optics, p_src, b0 + xi @ np.array([ex, ey]),
                                             start_e=start, jinv=jinv,
                                             **({} if start is None else WARM)),
                          clip_stop=False)
    s, t = _sphere_points(optics, res, e1, e2, c, d_c, radius)
    XI = xi.reshape(n, n, 2)
    step = g[1] - g[0]
    dx = np.gradient(XI, step, axis=1)  # d xi / d g_x  (n, n, 2)
    dy = np.gradient(XI, step, axis=0)
    jac = np.abs(dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0])
    cover = _coverage(XI, r)
    w = np.where(res["ok"], res["w"], 0.0).reshape(n, n)
    w0 = trace_reference(optics, aim0)["w"][0]
    opl = (res["opl"] - t).reshape(n, n)
    opl0 = chief["opl"][0] - radius
    return Wavefront(g, np.sqrt(cover * jac * w / w0), opl - opl0,
                     res["image_um"].reshape(n, n, 2), chief["image_um"][0], float(radius))


def _coverage(XI: np.ndarray, r: float) -> np.ndarray:
    """(n, n) share of each sphere cell whose stop point lies inside the stop (radius r
    about its centre): the cell's sub-samples' stop points by bilinear interpolation of
    the cells' XI (n, n, 2)."""
    n = XI.shape[0]
    sub = (np.arange(COVERAGE_SUB) + 0.5) / COVERAGE_SUB - 0.5
    pad = np.pad(XI, ((1, 1), (1, 1), (0, 0)), mode="reflect", reflect_type="odd")
    out = np.zeros((n, n))
    for fy in sub:
        for fx in sub:
            iy, ix = (1 if fy >= 0 else -1), (1 if fx >= 0 else -1)
            ay, ax = abs(fy), abs(fx)
            c00 = pad[1:-1, 1:-1]
            c10 = pad[1 + iy:n + 1 + iy, 1:-1]
            c01 = pad[1:-1, 1 + ix:n + 1 + ix]
            c11 = pad[1 + iy:n + 1 + iy, 1 + ix:n + 1 + ix]
            p = (c00 * (1 - ay) * (1 - ax) + c10 * ay * (1 - ax) + c01 * (1 - ay) * ax
                 + c11 * ay * ax)
            out += (np.hypot(p[..., 0], p[..., 1]) <= r)
    return out / COVERAGE_SUB ** 2


def _dft(wf: Wavefront, lam_mm: float, ox_um: np.ndarray, oy_um: np.ndarray) -> np.ndarray:
    """|U|^2 (len(oy), len(ox)) at offsets ox (image x, columns) and oy (image y, rows)
    um from the chief ray's point: a matrix DFT of the pupil field. The phase W / lambda
    - xi . x / (lambda R) is stationary where x = R grad W, the ray's landing."""
    field = wf.amplitude * np.exp(2j * np.pi * wf.opd_mm / lam_mm)  # (n, n) [y, x]
    k = -2j * np.pi / (lam_mm * wf.radius_mm)
    Ex = np.exp(k * np.outer(ox_um * 1e-3, wf.xi_mm))  # (mx, n)
    Ey = np.exp(k * np.outer(oy_um * 1e-3, wf.xi_mm))  # (my, n)
    return np.abs(Ey @ field @ Ex.T) ** 2


def _cic(points_um: np.ndarray, weights: np.ndarray, cell_um: float, half: int) -> np.ndarray:
    """Cloud-in-cell deposit of points (K, 2) (offsets, um) on the lattice of offsets
    j cell_um, j = -half .. half: (2 half + 1, 2 half + 1) [y, x]; keeps the centroid."""
    m = 2 * half + 1
    out = np.zeros((m, m))
    g = points_um / cell_um + half
    i0 = np.floor(g).astype(int)
    f = g - i0
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        wx = f[:, 0] if dx else 1 - f[:, 0]
        wy = f[:, 1] if dy else 1 - f[:, 1]
        ix, iy = i0[:, 0] + dx, i0[:, 1] + dy
        good = (ix >= 0) & (ix < m) & (iy >= 0) & (iy < m)
        np.add.at(out, (iy[good], ix[good]), (weights * wx * wy)[good])
    return out


def _centroid(img: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return np.array([(img.sum(0) * offsets).sum(), (img.sum(1) * offsets).sum()]) / img.sum()


def gauss_wavelengths(lam_nm: float, fwhm_nm: float, samples: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Wavelengths (k,) nm and weights (k,) (sum 1): Gauss-Hermite nodes of a Gaussian
    spectrum of FWHM fwhm_nm about lam_nm; fwhm 0 gives lam_nm alone."""
    if fwhm_nm <= 0 or samples <= 1:
        return np.array([lam_nm]), np.array([1.0])
    x, w = np.polynomial.hermite_e.hermegauss(samples)
    sigma = fwhm_nm / (2 * np.sqrt(2 * np.log(2)))
    return lam_nm + sigma * x, w / w.sum()


def psf_pair(wf: Wavefront, wavelengths_nm, weights, cell_um: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(P_d, P_g, offsets (m,) um, info) on the lattice of offsets j cell_um from the chief
    ray's point, the window the geometric blur plus WING_PX pixels; both sum to 1 and
    P_d is centred on P_g (module docstring). info: the window's half-width (cells), the
    share of P_d's light in the window before normalising, and the centroid shift (um)
    that centring took out."""
    w2 = (wf.amplitude ** 2).ravel()
    rel = wf.landing_um.reshape(-1, 2) - wf.chief_um
    reach = np.abs(rel[w2 > 0]).max() if np.any(w2 > 0) else 0.0
    half = int(np.ceil((reach + WING_PX * PIXEL_CELLS * cell_um) / cell_um))
    offsets = np.arange(-half, half + 1) * cell_um
    Pg = _cic(rel, w2, cell_um, half)
    Pg /= Pg.sum()
    cg = _centroid(Pg, offsets)
    d_xi = wf.xi_mm[1] - wf.xi_mm[0]

    def pattern(shift):
        out, share = np.zeros_like(Pg), 0.0
        for lam, wt in zip(np.asarray(wavelengths_nm, float), weights):
            lam_mm = lam * 1e-6
            one = _dft(wf, lam_mm, offsets + shift[0], offsets + shift[1])
            # Parseval: one period (lambda R / d_xi) of the pattern holds sum |A|^2 times
            # (lambda R / (d_xi d_x))^2 on a grid of spacing d_x
            period = (lam_mm * wf.radius_mm / (d_xi * cell_um * 1e-3)) ** 2
            share += wt * one.sum() / (w2.sum() * period)
            out += wt * one / one.sum()
        return out, share
    shift = np.zeros(2)
    Pd, share = pattern(shift)
    raw = _centroid(Pd, offsets) - cg
    for _ in range(2):  # evaluate the pattern where its centroid sits on P_g's
        shift = shift + (_centroid(Pd, offsets) - cg)
        Pd, _ = pattern(shift)
    return Pd, Pg, offsets, {"half_cells": half, "window_share": float(share),
                             "raw_centroid_shift_um": raw.tolist(),
                             "left_shift_um": (_centroid(Pd, offsets) - cg).tolist()}


def pupil_psf(defocus_waves: float, f_number: float, cell_um: float, half_cells: int, *,
              lam_nm: float = 875.0, n: int = PUPIL_SAMPLES) -> np.ndarray:
    """P_d (2 h + 1, 2 h + 1), sum 1, of a uniform circular pupil with defocus W20 (waves at
    the rim) at f-number f_number, on the lattice of offsets j cell_um: the pattern of an
    ideal point source, by the same DFT as the renders (for fitting real spots)."""
    r, R = 1.0, 2.0 * f_number  # any pupil radius; R / D = f_number
    xi = (np.arange(n) - (n - 1) / 2) * (2 * r / n)
    X, Y = np.meshgrid(xi, xi)
    pupil = np.stack([X, Y], -1)
    amp = np.sqrt(_coverage(pupil, r))
    opd = defocus_waves * lam_nm * 1e-6 * (X ** 2 + Y ** 2) / r ** 2
    wf = Wavefront(xi, amp, opd, np.zeros((n, n, 2)), np.zeros(2), R)
    offsets = np.arange(-half_cells, half_cells + 1) * cell_um
    P = _dft(wf, lam_nm * 1e-6, offsets, offsets)
    return P / P.sum()


#: Kernels shared by every renderer of the same optics in a process (a source seen from
#: the same pose in several images, a budget's runs of an unmoved set-up): key -> (P_d -
#: P_g as float32, info).
_KERNELS: dict = {}
CACHE_SIZE = 600  # ~160 MB of float32 kernels: a calibration, its repeat and budget


class Diffraction:
    """The diffraction correction of one camera's spots (module docstring). cache_key:
    a string naming the optics (and the LED's spectrum): renderers with the same key
    share kernels; "" shares nothing."""

    def __init__(self, optics: Optics, wavelengths_nm=None, weights=None, *,
                 cache_key: str = ""):
        self.optics = optics
        lam = optics.wavelength_nm
        self.wavelengths_nm = np.array([lam]) if wavelengths_nm is None else np.asarray(
            wavelengths_nm, float)
        self.weights = np.array([1.0]) if weights is None else np.asarray(weights, float)
        self.cell_um = optics.sensor.pitch_um / PIXEL_CELLS
        self.cache_key = cache_key or f"renderer-{id(self)}"
        self.last_info: dict = {}

    def kernel(self, hole: Hole) -> tuple[np.ndarray, dict]:
        """(P_d - P_g (m, m), info) of the hole's centre, cached by its exact position (a
        hole near a cached one gets its own kernel: a shared one would make the image
        depend on the order the holes came in)."""
        key = (self.cache_key, np.asarray(hole.centre, float).tobytes())
        if key not in _KERNELS:
            wf = wavefront(self.optics, hole.centre)
            Pd, Pg, _, info = psf_pair(wf, self.wavelengths_nm, self.weights, self.cell_um)
            if len(_KERNELS) >= CACHE_SIZE:
                _KERNELS.pop(next(iter(_KERNELS)))
            _KERNELS[key] = ((Pd - Pg).astype(np.float32), info)
        return _KERNELS[key]

    def reach_px(self, hole: Hole) -> int:
        """How far (pixels) the kernel reaches from the chief ray's point: the padding a
        spot's geometric region of interest needs to hold its diffracted light."""
        return int(np.ceil(((self.kernel(hole)[0].shape[0] - 1) // 2) / PIXEL_CELLS)) + 1

    def source_image(self, hole: Hole, radiance: RadianceMap
                     ) -> tuple[np.ndarray, tuple[int, int]]:
        """S (rows, columns) on the fine cells of the hole's image, normalised to 1, and
        its first cell (row, column) on the sensor's fine lattice: the radiance over the
        hole through the local affine map of the chief rays (aimed at the stop's centre
        from the hole's centre and 0.1 mm along its x and y); 2 x 2 samples per cell."""
        op, dx = self.optics, self.cell_um
        p = hole.centre + np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]]) @ np.array(
            [hole.ex, hole.ey])
        q = trace_reference(op, aimed_rays(op, p, op.stop_centre_mm[None]))["image_um"]
        M = np.column_stack([(q[1] - q[0]) / 0.1, (q[2] - q[0]) / 0.1])  # (2, 2) um per mm
        reach = np.abs(M).sum(axis=1) * hole.radius_mm + 2 * dx  # (2,) um, x and y
        lo = np.floor((q[0] - reach) / dx).astype(int)  # first cell, x and y
        hi = np.ceil((q[0] + reach) / dx).astype(int)
        sub = (np.arange(2) + 0.5) / 2
        xs = ((np.arange(lo[0], hi[0])[:, None] + sub).ravel()) * dx
        ys = ((np.arange(lo[1], hi[1])[:, None] + sub).ravel()) * dx
        X, Y = np.meshgrid(xs, ys)
        h = np.linalg.solve(M, np.stack([X.ravel() - q[0, 0], Y.ravel() - q[0, 1]]))  # (2, K)
        inside = np.hypot(h[0], h[1]) <= hole.radius_mm
        L = np.zeros(h.shape[1])
        L[inside] = radiance(h[0][inside], h[1][inside])
        rows, cols = hi[1] - lo[1], hi[0] - lo[0]
        L = L.reshape(rows, 2, cols, 2).mean(axis=(1, 3))
        return L / L.sum(), (int(lo[1]), int(lo[0]))

    def correction(self, hole: Hole, radiance: RadianceMap, roi) -> np.ndarray:
        """The change (rows, columns) of the pixels of roi (top, left, bottom, right), per
        unit of the spot's flux, from the geometric image to the diffracted one (sums to
        0 where roi holds the kernel's whole reach)."""
        C, info = self.kernel(hole)
        S, (r0, c0) = self.source_image(hole, radiance)
        half = (C.shape[0] - 1) // 2
        full = fftconvolve(S, C.astype(float), mode="full")  # starts at (r0, c0) - half
        c = PIXEL_CELLS
        t, l, b, r = roi
        out = np.zeros(((b - t + 1) * c, (r - l + 1) * c))
        R0, C0 = r0 - half - t * c, c0 - half - l * c  # full's first cell in out
        rs, cs = max(R0, 0), max(C0, 0)
        re, ce = min(R0 + full.shape[0], out.shape[0]), min(C0 + full.shape[1], out.shape[1])
        if re > rs and ce > cs:
            out[rs:re, cs:ce] = full[rs - R0:re - R0, cs - C0:ce - C0]
        self.last_info = info
        return out.reshape(b - t + 1, c, r - l + 1, c).sum(axis=(1, 3))
