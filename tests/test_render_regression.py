"""Regression against stored small renders (regenerate: .venv/bin/python
tests/data/regenerate_renders.py). Tolerances: 3 x the seed-to-seed spread measured when
the renders were stored, for the field's centroid and for the fast centroid."""
import json
import os

import numpy as np
import pytest

from virtual_bench.images import read_image

HERE = os.path.join(os.path.dirname(__file__), "data", "renders")
INDEX = json.load(open(os.path.join(HERE, "index.json")))


@pytest.mark.parametrize("case", sorted(INDEX))
def test_render_reproduces_the_stored_image(case, mitsuba_variant):
    import regenerate_renders as regen  # tests/data on the path (see conftest)
    from scenes.render import BenchRenderer
    from virtual_bench.spots import find_spots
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
    # the same seed gives the same noise: pixels agree but for a few rounding flips
    diff = np.abs(img.pixels[1:].astype(int) - stored.pixels[1:].astype(int))
    assert diff.mean() < 0.01 and diff.max() <= 2
