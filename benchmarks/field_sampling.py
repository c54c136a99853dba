"""Where the field's sampled background could round the other way, on its real images.

Run: .venv/bin/python benchmarks/field_sampling.py [--draws 2000] [--seed 12]
Prints figures; asserts nothing. For each sample image of ../shared/data/lwdaq-sample-images
and each threshold ("10 #", "50 %", "20 $", "10 &", "100 *"): the exact statistics over the
analysis bounds (min, max, average, the field's median), the threshold this lab computes,
the first spot (the field's six numbers), and how often a background estimated as the
field does, from 10,000 pseudo-random pixels of the bounds (drawn here with numpy's
generator, seeded; the field's own generator cannot be reproduced), rounds to another
integer: the Monte Carlo fraction over --draws draws and the normal approximation of
`core.thresholds.sampling_risk`.
"""
import argparse
import os

import numpy as np

from virtual_bench.core.images import read_image
from virtual_bench.core.spots import find_spots
from virtual_bench.core.thresholds import (FIELD_SAMPLES, background_statistics, field_median,
                                           parse_threshold, sampling_risk)

SAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data",
                       "lwdaq-sample-images")
THRESHOLDS = ("10 #", "50 %", "20 $", "10 &", "100 *")


def sampled_backgrounds(roi: np.ndarray, symbol: str, rng, draws: int) -> np.ndarray:
    """(draws,) the background as the field estimates it, from FIELD_SAMPLES pixels."""
    v = roi.ravel()
    out = np.empty(draws, int)
    for k in range(draws):
        s = v[rng.integers(0, v.size, FIELD_SAMPLES)]
        out[k] = field_median(s) if symbol == "&" else round(float(s.mean()))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=12)
    a = ap.parse_args()
    if not os.path.isdir(SAMPLES):
        raise SystemExit(f"no sample images at {os.path.abspath(SAMPLES)}")
    rng = np.random.default_rng(a.seed)
    print(f"seed {a.seed}, {a.draws} draws of {FIELD_SAMPLES} pixels per image and symbol")
    for name in sorted(f for f in os.listdir(SAMPLES) if f.endswith(".daq")):
        img = read_image(os.path.join(SAMPLES, name))
        st = background_statistics(img.roi)
        print(f"\n{name}: bounds {img.bounds}, min {st['min']} max {st['max']} average "
              f"{st['average']:.3f} field median {st['median']}")
        for text in THRESHOLDS:
            thr = parse_threshold(text)
            a_ = find_spots(img, thr, num_spots=1)
            spot = " ".join("%.2f %.2f %d %d %.3f %d" % tuple(s.field_values())
                            for s in a_.spots) or "no spot"
            p, other = sampling_risk(img.roi, thr)
            mc = ""
            if text[-1] in "#$&":
                bg = sampled_backgrounds(img.roi, text[-1], rng, a.draws)
                mc = f"  sampled background differs in {np.mean(bg != thr.background(img.roi)):.4f}"
            print(f"  {text:6s} threshold {a_.threshold:3d}  {spot:40s} risk {p:.2e}{mc}")


if __name__ == "__main__":
    main()
