"""The sweep's throughput: seconds per point (rendering against analysis), the re-analysis of
a rendered session, and points per minute for 1 and 2 workers, on a local Dask cluster
and through a Dask scheduler's address.

Run: .venv/bin/python benchmarks/sweep_throughput.py [--tracer mitsuba] [--spp 16]
     [--no-diffraction] [--no-freiburg] [--errors LIST] [--points-per-worker 2]
Prints figures; asserts nothing. Defaults: the issue's point (the default bench, every
error term, Mitsuba forward tracing, the source model, 16 rays per pixel, diffraction,
Freiburg: 93 images and three analyses). The issue's targets (one idle core): a point
under 10 s, a re-analysis under 2 s, 2 workers at least 1.8 times 1 worker's points per
minute; on a machine whose cores other work shares, the throughput says more about the
machine than about the sweep.
1. one point, here, in this process: its calibration (render: set-up, images and Freiburg;
   the run's own analysis) and its other analyses, then the session re-analysed all
   three ways (`studies.reanalysis`);
2. for 1 and 2 workers, a sweep of `points-per-worker` x workers points (seeds) on a
   LocalCluster, then the same on a LocalCluster reached through its scheduler's
   address (as `bcam-lab sweep --scheduler` does): points per minute, wall clock.
"""
import argparse
import tempfile
import time

from dask.distributed import Client, LocalCluster

from virtual_bench.core.bench import default_bench
from virtual_bench.lab.parallel import _worker_setup
from virtual_bench.lab.studies.reanalysis import reanalyse
from virtual_bench.lab.studies.runner import run_task, session_dir
from virtual_bench.lab.studies.spec import ANALYSES, SweepSpec
from virtual_bench.lab.studies.sweep import execute, prepare


def spec_of(a, seeds) -> SweepSpec:
    return SweepSpec(default_bench().to_dict(), [], "grid", list(seeds), a.errors or "",
                     list(ANALYSES), a.spp, a.tracer, a.source, not a.no_diffraction,
                     not a.no_freiburg).check()


def one_point(a) -> None:
    spec = spec_of(a, [1])
    with tempfile.TemporaryDirectory() as tmp:
        r = run_task(spec.to_json(), 0, 1, tmp, list(ANALYSES))
        t = r["timings_s"]
        print(f"one point: {t['calibrate_s']:.1f} s calibration ({t['render_s']:.1f} s "
              f"rendering: set-up, images, Freiburg; {t['run_analysis_s']:.1f} s its own "
              f"analysis) + {t['reanalysis_s']:.1f} s the other analyses")
        folder = session_dir(tmp, 0, 1)
        for analysis in ANALYSES:
            t0 = time.perf_counter()
            reanalyse(folder, analysis)
            print(f"  re-analysis of the rendered session, {analysis}: "
                  f"{time.perf_counter() - t0:.2f} s")


def throughput(a, workers: int, via_address: bool) -> float:
    """Points per minute of a sweep of points_per_worker x workers seeds."""
    spec = spec_of(a, range(100, 100 + a.points_per_worker * workers))
    with tempfile.TemporaryDirectory() as tmp, \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                         dashboard_address=":0") as cluster, \
            Client(cluster.scheduler_address if via_address else cluster) as client:
        client.run(_worker_setup)
        plan = prepare(spec, tmp)
        t0 = time.perf_counter()
        execute(plan, client=client, progress=False)
        wall = time.perf_counter() - t0
    return len(plan.tasks) / wall * 60


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tracer", default="mitsuba", choices=("mitsuba", "mitsuba-ccd", "reference"))
    p.add_argument("--source", default="model", choices=("model", "uniform"))
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--errors", default="")
    p.add_argument("--no-diffraction", action="store_true")
    p.add_argument("--no-freiburg", action="store_true")
    p.add_argument("--points-per-worker", type=int, default=2)
    a = p.parse_args()
    print(f"settings: tracer {a.tracer}, source {a.source}, spp {a.spp}, errors "
          f"{a.errors or 'the bench'}, diffraction {not a.no_diffraction}, Freiburg "
          f"{not a.no_freiburg}")
    one_point(a)
    for via in (False, True):
        rates = {w: throughput(a, w, via) for w in (1, 2)}
        how = "through the scheduler's address" if via else "LocalCluster"
        print(f"{how}: 1 worker {rates[1]:.1f} points/min, 2 workers {rates[2]:.1f} "
              f"points/min ({rates[2] / rates[1]:.2f}x)")


if __name__ == "__main__":
    main()
