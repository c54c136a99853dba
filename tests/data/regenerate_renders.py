"""Regenerate the stored renders of tests/test_render_regression.py and their tolerances.

Run: .venv/bin/python tests/data/regenerate_renders.py
For each case it writes CASE.daq (the rendered image, seed 1) and measures the field
centroid's spread over 8 further seeds; index.json records the settings, the centroid of
the stored image and that spread, from which the test derives its tolerance. Run it when a
deliberate change to the renderer moves the spots, and say why in the commit.
"""
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))

from conftest import ideal_bench  # noqa: E402
from scenes.render import BenchRenderer  # noqa: E402
from virtual_bench.core.atomic import write_text_atomic  # noqa: E402
from virtual_bench.core.bench import default_bench  # noqa: E402
from virtual_bench.core.images import write_daq  # noqa: E402
from virtual_bench.core.spots import find_spots  # noqa: E402

CASES = {"ideal_o000_near_s5": ("ideal", 0, "near", 5),
         "default_o090_far_s7": ("default", 90, "far", 7)}
N_RAYS = 2 ** 14
THRESHOLD = "10 #"


def bench_for(name):
    return ideal_bench() if name == "ideal" else default_bench()


def field_centroid(img):
    s = find_spots(img, THRESHOLD).spots[0]
    return [s.x_um, s.y_um]


def main():
    index = {}
    for case, (bname, o, r, sid) in CASES.items():
        R = BenchRenderer(bench_for(bname), source="uniform")
        img, spots = R.image(o, r, [sid], n_rays=N_RAYS, seed=1)
        write_daq(img, os.path.join(HERE, "renders", case + ".daq"))
        more = [R.image(o, r, [sid], n_rays=N_RAYS, seed=s) for s in range(2, 10)]
        spread = np.std([field_centroid(m[0]) for m in more], axis=0, ddof=1)
        fast_spread = np.std([m[1][0].centroid_um for m in more], axis=0, ddof=1)
        index[case] = {"bench": bname, "orientation_deg": o, "range": r, "source_id": sid,
                       "n_rays": N_RAYS, "seed": 1, "threshold": THRESHOLD,
                       "variant": R.variant, "field_centroid_um": field_centroid(img),
                       "fast_centroid_um": spots[0].centroid_um.tolist(),
                       "field_spread_um": spread.tolist(),
                       "fast_spread_um": fast_spread.tolist()}
        print(case, index[case]["field_centroid_um"], "spread", spread)
    write_text_atomic(os.path.join(HERE, "renders", "index.json"),
                      json.dumps(index, indent=1) + "\n")


if __name__ == "__main__":
    main()
