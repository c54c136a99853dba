"""The field's real BCAM images against the lab's sensor and optics models.

Run: .venv/bin/python benchmarks/real_images.py [--quick] [--shared DIR]
Prints figures; asserts nothing. Reads the six TC255P images of
../shared/data/lwdaq-sample-images/ (never copies them) and prints:

1. The dark background of each image (the driver's analysis area, columns 20-343, rows
   1-243, with a 15 px margin around every spot of the field's "10 #" analysis left out):
   median, mean, spread after rounding, the spread before rounding (from the shares of
   pixels one count below and above the median, a Gaussian's), the columns' offsets beyond
   what the noise gives their means, how smooth the column profile is (spread of its
   first differences over its spread: sqrt 2 for independent columns), and the hot
   pixels (3 or more counts above the median, all 8 neighbours within 1 count of it).
   These are the figures of default_bench.toml's [exposure] and [camera.ccd].
2. The spot of BCAM_50cm.daq (defocused: a ring and a central dip) and of
   BCAM_250cm.daq (in focus), each fitted in a 45 x 45 px window (background fixed at the
   image's median) by (a) scalar diffraction of a uniform circular pupil
   (scenes.diffraction.pupil_psf: defocus W20, f-number) with charge diffusion
   (scenes.sensor_model: share, length), and (b) a geometric disk of the same kind with
   the same diffusion; for the data and both fits: the RMS of the fit (counts), the ring
   (radius of the azimuthal profile's maximum), the dip (centre over ring), the halo
   (the share of the light beyond 1.5 x the half-light radius, within 20 px).
3. The same profile figures for the default bench's rendered spots (0 degrees, near and
   far, source 5): geometric only, with diffraction, with diffraction and diffusion
   (noise-free electrons, reference tracer, 2^16 rays, seed 1).
"""
import glob
import os
import time

import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares
from scipy.signal import fftconvolve
from scipy.stats import norm

from scenes.diffraction import pupil_psf
from scenes.render import BenchRenderer
from scenes.sensor_model import diffusion_kernel
from virtual_bench.core.bench import default_bench
from virtual_bench.core.images import read_image
from virtual_bench.core.spots import find_spots

from _args import OneLineParser, refuse

HERE = os.path.dirname(os.path.abspath(__file__))
SHARED = os.path.join(HERE, "..", "..", "shared", "data", "lwdaq-sample-images")
CELL_UM, SUB, HALF_PX = 2.5, 4, 22
PUPIL = 32  # pupil samples of the fits (48 in the renders)


def background(im):
    """The dark background's figures of an image (module docstring, item 1)."""
    px = im.pixels[1:, 20:].astype(float)
    med = float(np.median(px))
    mask = np.zeros(px.shape, bool)
    for s in find_spots(im, "10 #", num_spots=8).spots:
        if s.num_pixels >= 5:
            cx, cy, r = int(s.x_um / 10) - 20, int(s.y_um / 10) - 1, int(np.sqrt(s.num_pixels)) + 15
            mask[max(cy - r, 0):cy + r, max(cx - r, 0):cx + r] = True
    bg = np.where(mask, np.nan, px)
    v = bg[~np.isnan(bg)]
    lo, hi = np.mean(v <= med - 1), np.mean(v >= med + 1)
    sigma = 1.0 / (norm.ppf(1 - hi) - norm.ppf(lo))
    col = np.nanmean(bg, axis=0)
    noise = np.nanstd(bg) / np.sqrt(np.mean(np.sum(~np.isnan(bg), axis=0)))
    nb = ndimage.maximum_filter(np.nan_to_num(bg), footprint=np.array([[1, 1, 1], [1, 0, 1],
                                                                      [1, 1, 1]]))
    hot = (~np.isnan(bg)) & (bg >= med + 3) & (nb <= med + 1)
    return {"median": med, "mean": float(np.nanmean(bg)), "sd": float(np.nanstd(bg)),
            "sigma": float(sigma), "columns": float(np.sqrt(max(np.var(col) - noise ** 2, 0))),
            "smooth": float(np.std(np.diff(col)) / np.std(col)), "hot": float(hot.mean()),
            "hot_excess": float(np.mean(bg[hot] - med)) if hot.any() else 0.0}


def profile(img, c=None, r_max=20.0):
    """(ring radius px, dip, halo share, half-light radius px) of a background-free spot
    image (centre: its centroid)."""
    jj, ii = np.indices(img.shape)
    w = np.clip(img, 0, None)
    cy, cx = (np.array([(jj * w).sum(), (ii * w).sum()]) / w.sum()) if c is None else c
    r = np.hypot(ii - cx, jj - cy)
    inside = r <= r_max
    bins = np.arange(0, r_max + 1)
    prof = np.array([img[(r >= a) & (r < a + 1)].mean() for a in bins[:-1]])
    ring = int(np.argmax(prof))
    order = np.argsort(r[inside])
    cum = np.cumsum(img[inside][order]) / img[inside].sum()
    r_half = r[inside][order][np.searchsorted(cum, 0.5)]
    halo = img[inside & (r > 1.5 * r_half)].sum() / img[inside].sum()
    return ring + 0.5, prof[0] / prof[ring], halo, r_half


def _model(p, kind, n, bg):
    w20, f_num, frac, length, amp, x0, y0 = p
    hc = (n // 2) * SUB + SUB // 2 + 8
    if kind == "diffraction":
        P = pupil_psf(w20, f_num, CELL_UM, hc, n=PUPIL)
    else:  # a geometric disk of radius w20 um, anti-aliased
        o = np.arange(-hc, hc + 1) * CELL_UM
        X, Y = np.meshgrid(o, o)
        P = np.clip(0.5 - (np.hypot(X, Y) - abs(w20)) / CELL_UM, 0, 1)
        P /= P.sum()
    P = fftconvolve(P, diffusion_kernel(min(max(frac, 0), 1), max(length, 0.5), CELL_UM),
                    mode="same")
    fy, fx = np.fft.fftfreq(P.shape[0])[:, None], np.fft.fftfreq(P.shape[1])[None, :]
    P = np.real(np.fft.ifft2(np.fft.fft2(P) * np.exp(-2j * np.pi * (fx * x0 + fy * y0) / CELL_UM)))
    c0 = hc - (n // 2) * SUB - SUB // 2
    cut = P[c0:c0 + n * SUB, c0:c0 + n * SUB]
    return bg + amp * cut.reshape(n, SUB, n, SUB).sum(axis=(1, 3))


def fit_spot(data, bg, kind, p0, max_nfev):
    """Least-squares fit of a model to a spot window; (parameters, model image, RMS)."""
    n = data.shape[0]
    lo = [-3, 5, 0, 0.5, 0, -15, -15] if kind == "diffraction" else [1, 5, 0, 0.5, 0, -15, -15]
    hi = [3, 200, 1, 200, 1e7, 15, 15] if kind == "diffraction" else [300, 200, 1, 200, 1e7, 15, 15]
    sol = least_squares(lambda p: (_model(p, kind, n, bg) - data).ravel(), p0, bounds=(lo, hi),
                        x_scale="jac", max_nfev=max_nfev)
    m = _model(sol.x, kind, n, bg)
    return sol.x, m, float(np.sqrt(np.mean((m - data) ** 2)))


def real_spots(folder, max_nfev):
    starts = {"BCAM_50cm": ([0.8, 45, 0.5, 10, 2.7e4, 0, 0], [87, 6, 1, 40, 2.4e4, 0, 0]),
              "BCAM_250cm": ([0.1, 28, 0.2, 20, 990, 0, 0], [14, 6, 1, 12, 900, 0, 0])}
    print("\n2. real spots: fits in a 45 x 45 px window (background fixed at the median)")
    print(f"{'image':<12} {'what':<24} {'rms':>6} {'ring px':>8} {'dip':>6} {'halo':>6} "
          f"{'r_half':>7}  parameters")
    for name, (p_wave, p_geo) in starts.items():
        im = read_image(os.path.join(folder, name + ".daq"))
        s = find_spots(im, "10 #").spots[0]
        ci, cj = int(s.x_um / 10), int(s.y_um / 10)
        data = im.pixels[cj - HALF_PX:cj + HALF_PX + 1, ci - HALF_PX:ci + HALF_PX + 1].astype(float)
        bg = float(np.median(im.pixels[1:, 20:]))
        ring, dip, halo, rh = profile(data - bg)
        print(f"{name:<12} {'data (peak %d counts)' % (data.max() - bg):<24} {'':>6} "
              f"{ring:>8.1f} {dip:>6.2f} {halo:>6.3f} {rh:>7.2f}")
        for kind, p0 in (("diffraction", p_wave), ("geometric disk", p_geo)):
            t0 = time.perf_counter()
            p, m, rms = fit_spot(data, bg, kind, p0, max_nfev)
            ring, dip, halo, rh = profile(m - bg)
            names = ("W20 waves", "f/", "diffusing", "L um") if kind == "diffraction" else (
                "radius um", "-", "diffusing", "L um")
            par = ", ".join(f"{a} {v:.3g}" for a, v in zip(names, p[:4]) if a != "-")
            print(f"{'':<12} {kind + ' fit':<24} {rms:>6.2f} {ring:>8.1f} {dip:>6.2f} "
                  f"{halo:>6.3f} {rh:>7.2f}  {par} ({time.perf_counter() - t0:.0f} s)")


def rendered_spots(n_rays):
    print(f"\n3. the default bench's rendered spots (source 5, 0 deg; {n_rays} rays, seed 1, "
          "reference tracer, noise-free electrons)")
    print(f"{'range':<6} {'what':<28} {'ring px':>8} {'dip':>6} {'halo':>6} {'r_half':>7}")
    bench = default_bench()
    geo = BenchRenderer(bench, tracer="reference", diffraction=False,
                        source="uniform")
    wave = BenchRenderer(bench, tracer="reference", source="uniform")
    for r in ("near", "far"):
        images = (("geometric", geo.spot(0, r, 5, n_rays=n_rays, seed=1).electrons),
                  ("+ diffraction", _undiffused(wave, r, n_rays)),
                  ("+ diffraction + diffusion", wave.spot(0, r, 5, n_rays=n_rays,
                                                          seed=1).electrons))
        for what, img in images:
            ring, dip, halo, rh = profile(img)
            print(f"{r:<6} {what:<28} {ring:>8.1f} {dip:>6.2f} {halo:>6.3f} {rh:>7.2f}")


def _undiffused(renderer, range_name, n_rays):
    """The spot's electrons with diffraction and without diffusion."""
    keep = renderer.diffusion
    renderer.diffusion = np.ones((1, 1))
    try:
        return renderer.spot(0, range_name, 5, n_rays=n_rays, seed=1).electrons
    finally:
        renderer.diffusion = keep


def main():
    ap = OneLineParser(prog="real_images.py")
    ap.add_argument("--quick", action="store_true", help="fewer fit iterations and rays")
    ap.add_argument("--shared", default=SHARED, help="the folder of the real images")
    a = ap.parse_args()
    if not os.path.isdir(a.shared):
        refuse("real_images.py", f"--shared {a.shared}: not a folder (expected the folder "
               "of the real BCAM images, ../shared/data)")
    print("1. dark background (module docstring for the method)")
    print(f"{'image':<26} {'median':>6} {'mean':>7} {'sd':>6} {'sigma':>6} {'columns':>8} "
          f"{'smooth':>7} {'hot share':>10} {'excess':>7}")
    for p in sorted(glob.glob(os.path.join(a.shared, "*.daq"))):
        b = background(read_image(p))
        print(f"{os.path.basename(p):<26} {b['median']:>6.0f} {b['mean']:>7.3f} {b['sd']:>6.3f} "
              f"{b['sigma']:>6.3f} {b['columns']:>8.3f} {b['smooth']:>7.2f} {b['hot']:>10.2e} "
              f"{b['hot_excess']:>7.1f}")
    real_spots(a.shared, 15 if a.quick else 60)
    rendered_spots(2 ** 14 if a.quick else 2 ** 16)


if __name__ == "__main__":
    main()
