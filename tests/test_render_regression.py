"""Regression against stored small renders (regenerate: .venv/bin/python
tests/data/regenerate_renders.py). Tolerances: 3 x the seed-to-seed spread measured when
the renders were stored, for the field's centroid and for the fast centroid.

The same seed draws the same rays and the same noise, but Mitsuba traces in float32 with
code compiled for the CPU at hand: on a CPU with other vector instructions a few rays
that land within ~1e-6 of a pixel border fall in the neighbouring pixel (measured: 10 of
16384 rays between an AVX-512 and an AVX2 machine, each moving ~5 counts). So the test
asks for the same image but for a few such moves: almost every pixel identical, and the
moves conserve the counts."""
import json
import os

import numpy as np
import pytest

from virtual_bench.core.images import read_image

HERE = os.path.join(os.path.dirname(__file__), "data", "renders")
INDEX = json.load(open(os.path.join(HERE, "index.json")))


@pytest.mark.parametrize("case", sorted(INDEX))
def test_render_reproduces_the_stored_image(case, mitsuba_variant):
    import regenerate_renders as regen  # tests/data on the path (see conftest)
    from scenes.render import BenchRenderer
    from virtual_bench.core.spots import find_spots
    e = INDEX[case]
    R = BenchRenderer(regen.bench_for(e["bench"]), source="uniform")
    img, spots = R.image(e["orientation_deg"], e["range"], [e["source_id"]],
                         n_rays=e["n_rays"], seed=e["seed"])
    stored = read_image(os.path.join(HERE, case + ".daq"))
    assert stored.bounds == img.bounds
    s = find_spots(img, e["threshold"]).spots[0]
    assert np.all(np.abs(np.array([s.x_um, s.y_um]) - e["field_centroid_um"])
                  <= 3 * np.array(e["field_spread_um"]))
    assert np.all(np.abs(spots[0].centroid_um - e["fast_centroid_um"])
                  <= 3 * np.array(e["fast_spread_um"]))
    # the same seed gives the same noise: pixels agree but for rays moved across a border
    diff = img.pixels[1:].astype(int) - stored.pixels[1:].astype(int)
    moved_at_most = 2 * 0.002 * e["n_rays"]  # each moved ray changes two pixels
    assert np.count_nonzero(diff) <= moved_at_most, np.count_nonzero(diff)
    assert abs(diff.sum()) <= 0.001 * (stored.pixels[1:].astype(int) - s.threshold).clip(0).sum()
