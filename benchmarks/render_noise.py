"""Time per spot and centroid noise of the virtual bench's renders, against rays per spot.

Run: .venv/bin/python benchmarks/render_noise.py [--seeds 8] [--bench FILE] [--quick]
Prints figures; asserts nothing. For each sampler (scrambled Sobol, independent random) and
each bundle size it traces one near-range source of the default bench (thick lens, IR
filter, figured mirror) with Mitsuba, over --seeds seeds, and reports:
  - fast path: the flux-weighted centroid of the landing points (no pixels), its standard
    deviation over seeds (x and y, um) and the time per spot;
  - image: the same bundle binned into a region of interest and exposed, time per spot
    image including the sensor model, and the noiseless binned centroid's deviation;
  - Mitsuba minus the float64 reference tracer on the same rays (mean over seeds, um).
Then the backward renderer (the CCD as a Mitsuba sensor) with the multijitter and
independent samplers against samples per pixel, and the time for a whole calibration set
(4 orientations x 2 ranges x 4 sources) with the forward renderer.
"""
import argparse
import time

import numpy as np

from scenes.reference import centroid_um, trace_reference
from scenes.render import BenchRenderer, pixel_centroid_um
from scenes.rays import source_rays
from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from virtual_bench.core.bench import default_bench, load_bench


def one_sampler(bench, sampler, sizes, seeds):
    R = BenchRenderer(bench, sampler=sampler)
    pitch = R.optics.sensor.pitch_um
    R.spot(0, "near", 5, n_rays=4096, seed=0)  # compile the kernels once
    print(f"\nsampler {sampler} ({R.variant}); near source 5, orientation 0; {len(seeds)} seeds")
    print(f"{'rays':>8} {'fast sx,sy (um)':>20} {'fast s/spot':>11} {'image sx,sy (um)':>20} "
          f"{'image s/spot':>12} {'mitsuba-ref (um)':>20}")
    for n in sizes:
        fast, img, tf, ti, diff = [], [], [], [], []
        for s in seeds:
            t0 = time.perf_counter()
            sp = R.spot(0, "near", 5, n_rays=n, seed=s, pixels=False)
            tf.append(time.perf_counter() - t0)
            fast.append(sp.centroid_um)
            t0 = time.perf_counter()
            im, spots = R.image(0, "near", [5], n_rays=n, seed=s)
            ti.append(time.perf_counter() - t0)
            img.append(pixel_centroid_um(spots[0].electrons, spots[0].roi, pitch))
            rays = source_rays(R.optics, R.hole(0, "near", 5), R.radiance, n_rays=n, seed=s,
                               sampler=sampler)
            diff.append(centroid_um(R._optics_scene().trace(rays))
                        - centroid_um(trace_reference(R.optics, rays)))
        f, g, d = np.std(fast, 0, ddof=1), np.std(img, 0, ddof=1), np.mean(diff, 0)
        print(f"{n:>8} {f[0]:>9.4f},{f[1]:>9.4f} {np.median(tf):>11.3f} {g[0]:>9.4f},{g[1]:>9.4f} "
              f"{np.median(ti):>12.3f} {d[0]:>9.4f},{d[1]:>9.4f}")
    return R


def backward(bench, sampler, spps, seeds):
    R = BenchRenderer(bench, tracer="mitsuba-ccd", sampler=sampler)
    n_px = R._ccd.roi_px ** 2
    name = "multijitter" if sampler == "sobol" else "independent"
    R.spot(0, "near", 5, n_rays=16 * n_px, seed=0)  # compile once
    print(f"\nbackward CCD sensor, {name} sampler, {R._ccd.roi_px} px square region; near "
          f"source 5, orientation 0; {len(seeds)} seeds")
    print(f"{'spp':>6} {'sx,sy (um)':>20} {'s/spot image':>13}")
    for spp in spps:
        c, t = [], []
        for s in seeds:
            t0 = time.perf_counter()
            c.append(R.spot(0, "near", 5, n_rays=spp * n_px, seed=s).centroid_um)
            t.append(time.perf_counter() - t0)
        sd = np.std(c, 0, ddof=1)
        print(f"{spp:>6} {sd[0]:>9.4f},{sd[1]:>9.4f} {np.median(t):>13.3f}")


def calibration_set(R, n_rays):
    t0 = time.perf_counter()
    for o in ORIENTATIONS_DEG:
        for r in RANGE_NAMES:
            for sid in R.source_ids:
                R.image(o, r, [sid], n_rays=n_rays, seed=o + sid)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--bench")
    ap.add_argument("--quick", action="store_true", help="fewer sizes, for a smoke run")
    a = ap.parse_args()
    bench = load_bench(a.bench) if a.bench else default_bench()
    seeds = list(range(1, a.seeds + 1))
    sizes = [2 ** 14, 2 ** 16] if a.quick else [2 ** 14, 2 ** 16, 2 ** 18, 2 ** 20]
    t0 = time.perf_counter()
    R = BenchRenderer(bench)
    print(f"scene load (optics meshes + source model render): {time.perf_counter() - t0:.2f} s")
    one_sampler(bench, "random", sizes[:3], seeds)
    R = one_sampler(bench, "sobol", sizes, seeds)
    spps = [16, 64] if a.quick else [16, 64, 256, 1024]
    backward(bench, "sobol", spps, seeds)
    backward(bench, "random", spps[:3], seeds)
    for n in (2 ** 16, 2 ** 18):
        print(f"whole calibration set (32 images, {n} rays each): {calibration_set(R, n):.1f} s")


if __name__ == "__main__":
    main()
