"""Batches that must not change a bit: several bundles traced in one Mitsuba call
(`BenchRenderer.trace_bundles`), several exposures of one light drawn together
(`sensor_model.expose_many`) and several Freiburg sources observed in one task
(`lab.accuracy.observe_sources`) give exactly what one call each gives."""
import numpy as np
import pytest

from conftest import ideal_bench
from scenes.sensor_model import expose, expose_many


def test_exposures_drawn_together_are_the_exposures_one_by_one():
    """Four exposures of a spot on a dark frame (faint tails, a bright core past the
    Normal limit, saturated pixels): the same counts and info as `expose` each."""
    from virtual_bench.core.bench import default_bench
    exposure = default_bench()["exposure"]
    yy, xx = np.mgrid[0:60, 0:80]
    light = np.exp(-((xx - 40.3) ** 2 + (yy - 29.7) ** 2) / 18.0)  # (60, 80)
    light[30, 40] *= 3.0  # a pixel past the full well
    rngs = lambda: [np.random.default_rng([7, k]) for k in range(4)]  # noqa: E731
    together = expose_many(light, exposure, rngs=rngs())
    for (a, info_a), rng in zip(together, rngs()):
        b, info_b = expose(light, exposure, rng=rng)
        assert a.dtype == b.dtype and np.array_equal(a, b)
        assert info_a == info_b
    assert not np.array_equal(together[0][0], together[1][0])  # each its own noise


def test_bundles_traced_together_land_where_each_alone_does(mitsuba_variant, monkeypatch):
    """Three sources of two ranges, of 2048 to 8192 rays, through Mitsuba in one call:
    the same landing points, flux and flags as three calls, and as calls of at most 8192
    rays; spots rendered together have the same pixels; probes counted together the same
    rays."""
    from scenes import render
    from scenes.render import BenchRenderer
    R = BenchRenderer(ideal_bench(), tracer="mitsuba", source="uniform")
    holes = [R.hole(0, "near", 5), R.hole(90, "far", 7), R.hole(0, "near", 8)]
    n, seeds = [2048, 8192, 4096], [3, 4, 5]
    together = R.trace_bundles(holes, n_rays=n, seeds=seeds)
    for h, k, s, out in zip(holes, n, seeds, together):
        alone = R.trace(h, n_rays=k, seed=s)
        assert set(out) == set(alone)
        for key in alone:
            assert np.array_equal(out[key], alone[key]), key
    monkeypatch.setattr(render, "MAX_RAYS_PER_CALL", 8192)
    assert [len(g) for g in render._calls(list(zip(holes, n, seeds)))] == [1, 1, 1]
    for a, b in zip(R.trace_bundles(holes, n_rays=n, seeds=seeds), together):
        assert all(np.array_equal(a[k], b[k]) for k in b)
    monkeypatch.undo()
    spots = R.spots(0, "near", [5, 8], n_rays=4096, seeds=[1, 2])
    for sid, seed, sp in zip([5, 8], [1, 2], spots):
        alone = R.spot(0, "near", sid, n_rays=4096, seed=seed)
        assert sp.roi == alone.roi and np.array_equal(sp.electrons, alone.electrons)
        assert np.array_equal(sp.centroid_um, alone.centroid_um) and sp.source_id == sid
    fresh = BenchRenderer(ideal_bench(), tracer="mitsuba", source="uniform")
    assert fresh.rays_for_holes(holes, 4) == [R.rays_for_hole(h, 4) for h in holes]


@pytest.mark.slow
def test_freiburg_sources_observed_together_are_observed_alone(mitsuba_variant):
    """Three Freiburg sources of the 4.4 m setup, each the mean of 3 exposures: the same
    spots and light centroids in one `observe_sources` call as one `observe_source` each
    (a worker's task holds several)."""
    from scenes.render import BenchRenderer
    from virtual_bench.lab.accuracy import (distinct_sources, freiburg_setups,
                                            observe_source, observe_sources)
    R = BenchRenderer(ideal_bench(), tracer="mitsuba", source="uniform")
    pts = distinct_sources(freiburg_setups()["freiburg_4m"])[:3]
    kw = {"pivot_mount_mm": np.array([10.0, 17.0, -16.0]), "spp": 2, "seed": 9,
          "noisy": True, "images": 3}
    together = observe_sources(R, [4, 5, 6], pts, **kw)
    for i, p, (spot, light) in zip([4, 5, 6], pts, together):
        a_spot, a_light = observe_source(R, i, p, **kw)
        assert np.array_equal(spot, a_spot) and np.array_equal(light, a_light)
