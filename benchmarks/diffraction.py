"""Diffraction in the renders: what it costs, that it keeps the light centroid, what it
does to the field's threshold centroid, and a whole calibration set's time.

Run: .venv/bin/python benchmarks/diffraction.py [--quick]
Prints figures; asserts nothing. Measured on the default bench (thick lens, filter, one
wave of cylinder on mirror 1) and on it with a wave of coma (Z8) on mirror 1:
1. the window's share of the diffraction pattern and the raw shift of its centroid from
   the geometric PSF's against the wings' reach (the centroid theorem: only truncation
   moves it), source 5 near, 0 degrees;
2. the light centroid's move when diffraction is on, for the 8 sources of 0 and 90
   degrees at both ranges: the first moment of the correction the renderer adds (per
   unit flux, um) and the pixel centroid of the whole noise-free spot with and without
   diffraction (the same rays: reference tracer, 2^16 rays, seed 1); a spot whose
   diffracted wings leave the sensor (the near spots at the top edge) is marked;
3. the threshold centroid's bias (the field's "10 #" analysis of a noise-free 8-bit
   exposure minus the rays' light centroid) for a uniform hole and for a brightness
   gradient of +-30 % across it (1 + 0.3 y/mm, block y), geometric and diffracted;
4. the time of a whole calibration set (32 images, 4 orientations x 2 ranges x 4
   sources, Mitsuba forward, the source model, 16 rays per pixel: what `bcam-lab
   calibrate` renders) with diffraction and diffusion, first with an empty kernel cache
   and then again (cached), and without diffraction.
"""
import argparse
import time

import numpy as np

import scenes.diffraction as D
from hardware.simulated import SimulatedCamera
from scenes.rays import gradient_radiance
from scenes.render import BenchRenderer, pixel_centroid_um
from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from virtual_bench.core.bench import default_bench
from virtual_bench.core.images import Image
from virtual_bench.core.spots import find_spots

COMA = {"camera__mirror1__zernike_waves": {"Z8": 1.0}}


def window_shifts(bench, label):
    R = BenchRenderer(bench, tracer="reference", source="uniform")
    wf = D.wavefront(R.optics, R.hole(0, "near", 5).centre)
    print(f"\n1. {label}: the pattern's window (source 5 near, 0 deg)")
    print(f"{'wings px':>8} {'window share':>13} {'raw shift x, y (um)':>22} {'after (um)':>11}")
    for wing in (12, 24, 48, 96):
        old, D.WING_PX = D.WING_PX, wing
        try:
            _, _, _, info = D.psf_pair(wf, [bench.wavelength_nm], [1.0], 2.5)
        finally:
            D.WING_PX = old
        s, left = info["raw_centroid_shift_um"], np.hypot(*info["left_shift_um"])
        print(f"{wing:>8} {info['window_share']:>13.4f} {s[0]:>10.4f},{s[1]:>10.4f} {left:>11.2e}")


def centroid_moves(bench, label, n_rays):
    geo = BenchRenderer(bench, tracer="reference", source="uniform", diffraction=False)
    wave = BenchRenderer(bench, tracer="reference", source="uniform")
    pitch = wave.optics.sensor.pitch_um
    print(f"\n2. {label}: the light centroid with diffraction on ({n_rays} rays, seed 1)")
    print(f"{'pose':<16} {'correction moment (um)':>24} {'pixel centroid move (um)':>26} "
          f"{'s/spot':>7}")
    worst = 0.0
    for o in (0, 90):
        for r in RANGE_NAMES:
            for sid in wave.source_ids:
                a = geo.spot(o, r, sid, n_rays=n_rays, seed=1)
                t0 = time.perf_counter()
                b = wave.spot(o, r, sid, n_rays=n_rays, seed=1)
                dt = time.perf_counter() - t0
                corr = wave.diffraction.correction(wave.hole(o, r, sid), wave.radiance, b.roi)
                t, l, bt, rt = b.roi
                jj, ii = np.mgrid[t:bt + 1, l:rt + 1]
                m = np.array([((ii + 0.5) * corr).sum(), ((jj + 0.5) * corr).sum()]) * pitch
                move = pixel_centroid_um(b.electrons, b.roi, pitch) - pixel_centroid_um(
                    a.electrons, a.roi, pitch)
                edge = " (edge)" if t == 1 or l == 0 else ""
                if not edge:
                    worst = max(worst, np.abs(m).max())
                print(f"{f'{o:03d} {r} s{sid}':<16} {m[0]:>11.5f},{m[1]:>11.5f} "
                      f"{move[0]:>12.5f},{move[1]:>12.5f} {dt:>7.2f}{edge}")
    print(f"largest correction moment of a spot inside the sensor: {worst:.5f} um")


def noise_free_counts(R, spot, exposure):
    """An 8-bit image of one spot without noise or fixed pattern (peak at the bench's
    peak_electrons), for the threshold analysis."""
    full, bounds = R.full_frame([spot])
    e = full * exposure["peak_electrons"] / full.max()
    counts = np.clip(np.rint(exposure["dark_counts"] + e / exposure["gain_electrons_per_count"]),
                     0, 255).astype(np.uint8)
    return Image(counts, pitch_um=R.optics.sensor.pitch_um, bounds=bounds)


def threshold_bias(n_rays):
    bench = default_bench()
    print(f"\n3. the threshold centroid's bias ('10 #' minus the light centroid, um; "
          f"default bench, source 6 near and far, 90 deg, {n_rays} rays, noise-free)")
    print(f"{'source':<26} {'range':<5} {'geometric x, y':>20} {'diffracted x, y':>20}")
    for label, radiance in (("uniform hole", None),
                            ("gradient 1 + 0.3 y/mm", gradient_radiance(0.0, 0.3))):
        for r in RANGE_NAMES:
            out = []
            for diffract in (False, True):
                R = BenchRenderer(bench, tracer="reference", source="uniform", diffraction=diffract)
                sp = R.spot(90, r, 6, n_rays=n_rays, seed=1, radiance=radiance)
                s = find_spots(noise_free_counts(R, sp, bench["exposure"]), "10 #").spots[0]
                out.append(np.array([s.x_um, s.y_um]) - sp.centroid_um)
            print(f"{label:<26} {r:<5} {out[0][0]:>9.3f},{out[0][1]:>9.3f} "
                  f"{out[1][0]:>9.3f},{out[1][1]:>9.3f}")


def calibration_set(diffraction: bool, spp: int = 16) -> float:
    cam = SimulatedCamera(default_bench(), seed=1, spp=spp)
    if not diffraction:
        cam.renderer.diffraction = None
    t0 = time.perf_counter()
    for r in RANGE_NAMES:
        for o in ORIENTATIONS_DEG:
            for sid in cam.renderer.source_ids:
                cam.take_image(shot=f"data_{r}_o{o:03d}_s{sid}", orientation_deg=o,
                               range_name=r, source_ids=[sid])
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer rays, one bench")
    a = ap.parse_args()
    n = 2 ** 14 if a.quick else 2 ** 16
    benches = [("default bench", default_bench())]
    if not a.quick:
        benches.append(("default bench + a wave of coma on mirror 1",
                        default_bench().with_values(**COMA)))
    for label, bench in benches:
        window_shifts(bench, label)
        centroid_moves(bench, label, n)
    threshold_bias(n)
    D._KERNELS.clear()
    print("\n4. a whole calibration set (32 images, Mitsuba forward, source model, 16 spp)")
    print(f"with diffraction and diffusion, empty kernel cache: {calibration_set(True):.1f} s")
    print(f"the same again, kernels cached:                       {calibration_set(True):.1f} s")
    print(f"without diffraction (diffusion on):                   {calibration_set(False):.1f} s")


if __name__ == "__main__":
    main()
