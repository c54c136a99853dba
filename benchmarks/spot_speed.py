"""Time to analyse one TC255P and one ICX424 image (two spots, threshold '10 #').

Run: .venv/bin/python benchmarks/spot_speed.py [--repeat 50] [--seed 3]
Prints figures; asserts nothing. Images: the real sample BCAM_tape.daq when ../shared is
present, and seeded synthetic images with two Gaussian spots and read noise for both sizes.
"""
import argparse
import os
import time

import numpy as np

from virtual_bench.core.images import Image, read_image
from virtual_bench.core.spots import find_spots

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data",
                      "lwdaq-sample-images", "BCAM_tape.daq")


def synthetic(rows, cols, rng):
    jj, ii = np.mgrid[0:rows, 0:cols]
    v = 40 + rng.normal(0, 2, (rows, cols))
    for cx, cy in ((cols * 0.3, rows * 0.4), (cols * 0.7, rows * 0.6)):
        v += 150 * np.exp(-((ii - cx) ** 2 + (jj - cy) ** 2) / (2 * 6.0**2))
    return Image(np.clip(v, 0, 255).astype(np.uint8))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=50)
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cases = [("TC255P synthetic 344x244", synthetic(244, 344, rng)),
             ("ICX424 synthetic 700x520", synthetic(520, 700, rng))]
    if os.path.exists(SAMPLE):
        cases.insert(0, ("TC255P real BCAM_tape.daq", read_image(SAMPLE)))
    print(f"seed {a.seed}, {a.repeat} repeats, median time per image")
    for name, im in cases:
        find_spots(im, "10 #", num_spots=2)
        ts = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            find_spots(im, "10 #", num_spots=2)
            ts.append(time.perf_counter() - t)
        print(f"{name:28s} {np.median(ts) * 1e3:7.2f} ms")


if __name__ == "__main__":
    main()
