"""The render-ahead camera (`lab.render_ahead`): its images, rendered on Dask workers, are
the pixels the simulated camera renders here; a shot it was not asked for is rendered
here, and a resumed session's shots are withdrawn."""
import numpy as np
import pytest

from conftest import ideal_bench
from virtual_bench.lab.calibration import camera_options
from virtual_bench.lab.plan import acquisition_plan


def _pose(shot) -> dict:
    return {"shot": shot.name, "orientation_deg": shot.orientation_deg,
            "range_name": shot.range_name, "source_ids": [shot.source_id],
            "stage_mm": shot.stage_mm}


@pytest.mark.slow
def test_workers_render_the_images_this_process_would(mitsuba_variant):
    """Three shots (a stage scan's, the granite bar's, a data image) from workers whose
    Dr.Jit runs one thread, against the camera here (two threads): the same 8-bit pixels,
    16-bit twin and seed; a shot withdrawn by a later prefetch, or never submitted, is
    rendered here as the same image; a second set-up's camera, built on the workers from
    the first's renderer (`shared_camera`), renders what a camera of its own does."""
    from hardware.simulated import SimulatedCamera
    from virtual_bench.lab.parallel import dask_client
    from virtual_bench.lab.render_ahead import RenderAhead
    bench = ideal_bench()
    b, _, options = camera_options(bench, bench.error_model(), 3, spp=2, tracer="mitsuba",
                                   source="uniform")
    plan = acquisition_plan()
    shots = [plan[0], plan[50], plan[-1]]
    here = SimulatedCamera(b, **options)
    with dask_client(workers=2) as client:
        ahead = RenderAhead(client, b, options)
        ahead.prefetch(shots)
        ahead.prefetch(shots[:2])  # the last one withdrawn: a resumed session has it
        assert set(ahead._futures) == {s.name for s in shots[:2]}
        for s in shots:
            a, h = ahead.take_image(**_pose(s)), here.take_image(**_pose(s))
            assert np.array_equal(a.pixels, h.pixels)
            assert np.array_equal(a.pixels16, h.pixels16)
            assert a.metadata["seed"] == h.metadata["seed"]
        assert not ahead._futures
        # another set-up's camera on the same workers shares the first's renderer there
        b4, _, options4 = camera_options(bench, bench.error_model(), 4, spp=2,
                                         tracer="mitsuba", source="uniform")
        again = RenderAhead(client, b4, options4)
        again.prefetch(shots[1:])
        fresh = SimulatedCamera(b4, **options4)
        for s in shots[1:]:
            assert np.array_equal(again.take_image(**_pose(s)).pixels16,
                                  fresh.take_image(**_pose(s)).pixels16)


def test_a_render_ahead_camera_must_be_the_calibrations_own(tmp_path):
    """`run_calibration` refuses a render-ahead camera of another set-up (another seed)
    before it writes anything."""
    from virtual_bench.lab.calibration import run_calibration
    from virtual_bench.lab.render_ahead import RenderAhead
    bench = ideal_bench()
    b, _, options = camera_options(bench, bench.error_model(), 4, spp=2, tracer="reference",
                                   source="uniform")
    other = RenderAhead(None, b, options)
    with pytest.raises(ValueError, match="not this calibration's"):
        run_calibration(bench, out_dir=str(tmp_path / "s"), seed=5, spp=2,
                        tracer="reference", source="uniform", ahead=other)
    assert not (tmp_path / "s").exists()


def _environ_of_worker() -> dict:
    import os

    import dask
    return {**{k: os.environ.get(k) for k in ("MALLOC_TRIM_THRESHOLD_", "OPENBLAS_NUM_THREADS")},
            "profile": dask.config.get("distributed.worker.profile.enabled")}


def test_local_workers_keep_one_blas_thread_but_not_dasks_malloc_trim():
    """The lab's local workers: one BLAS thread (distributed's own environment), but not
    its MALLOC_TRIM_THRESHOLD_, under which the renders took 1.6-1.8x the CPU
    (`lab.parallel._worker_environ`), and no profiler; distributed's settings here are
    left as they were."""
    import dask
    import dask.distributed  # noqa: F401 (its configuration's defaults)

    from virtual_bench.lab.parallel import dask_client
    before = dask.config.get("distributed.nanny.pre-spawn-environ")
    with dask_client(workers=1) as client:
        seen = list(client.run(_environ_of_worker).values())
    assert seen == [{"MALLOC_TRIM_THRESHOLD_": None, "OPENBLAS_NUM_THREADS": "1",
                     "profile": False}]
    assert dask.config.get("distributed.nanny.pre-spawn-environ") == before
