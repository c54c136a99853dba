"""The main job: the note's repeat, the budget on Dask workers, the report's sections."""
import os

import numpy as np
import pytest

from conftest import ideal_bench


@pytest.mark.slow
def test_the_job_repeats_as_the_note_did_and_budgets_on_workers(tmp_path, mitsuba_variant):
    from virtual_bench.lab.job import run_job
    from virtual_bench.lab.results import load_run
    out = str(tmp_path / "run")
    job = run_job(ideal_bench(), out_dir=out, seed=3, spp=4, budget_draws=3, workers=2)
    first, again = job.main.calibration, load_run(os.path.join(out, "repeat")).calibration
    # the repeat kept the CMM numbers, the block's positions and the rotation bias ...
    assert np.array_equal(again.apparatus.to_numbers(), first.apparatus.to_numbers())
    assert again.rotation_bias_mrad == first.rotation_bias_mrad
    # ... so took no stage scan, block images or granite bar, and re-placed the set-up
    assert {s.step for s in again.plan} == {"data"}
    # ... its spot noise the first's tracks measured (the same camera)
    assert np.array_equal(again.spot_noise.sigma_um, first.spot_noise.sigma_um)
    assert again.spot_noise.source == first.spot_noise.source
    assert first.spot_noise.source.startswith("residuals of the stage scans")
    assert len(os.listdir(os.path.join(out, "repeat", "images"))) == 3 * 32  # daq, png, json
    placed = [load_run(p).truth["placements"]["cage"] for p in (out, os.path.join(out, "repeat"))]
    assert placed[0] != placed[1]
    b = job.budget
    assert b["draws"] == 3 and "cage_placement" in b["terms"] and b["total"]
    report = open(os.path.join(out, "report.md")).read()
    for heading in ("## Error budget (joint fit)", "## Closure with the note",
                    "## Repeatability"):
        assert heading in report


@pytest.mark.slow
def test_a_budget_on_a_dask_cluster_is_the_same_as_here():
    from test_budget import make_tiny_clean
    from virtual_bench.lab import budget as bg
    from virtual_bench.lab.calibration import apparatus_spec
    from virtual_bench.lab.parallel import dask_client
    from virtual_bench.lab.uncertainty import SpotNoise
    clean, bench = make_tiny_clean()
    model = bench.error_model().with_switches("none,cmm,cage_placement,freiburg_sources")
    kw = dict(noise=SpotNoise(np.full((2, 2), 0.15), np.full(2, 40.0), "test"),
              spec=apparatus_spec(model), seed=9, draws=2, methods=("joint", "analytic"))
    here = bg.run_budget(clean, model, **kw)
    with dask_client(workers=2) as client:
        there = bg.run_budget(clean, model, client=client, chunks=3, **kw)
    assert here == there
