"""`bcam-lab sweep`: from the command's arguments to a finished sweep (the CLI's wrapper
stays thin).

Order of calls: `spec_from_args(args)` (the base bench, every `--set`, `--grid`/`--zip`,
`--seeds`, `--errors`, `--analyses`, the render settings; `SweepError` for bad input,
before anything is written) -> `run_from_args(args)`: `studies.sweep.prepare`, then the
tasks on Dask (`lab.parallel.dask_client`: a LocalCluster of `--jobs` workers, default
the cores, never more than the tasks; or `--scheduler ADDRESS`), then `finish` ->
the lines to print.
"""
from __future__ import annotations

from virtual_bench.core.bench import BenchError, default_bench, load_bench

from .. import inputs
from ..parallel import dask_client, default_workers
from .spec import SweepError, SweepSpec, parse_analyses, parse_seeds, parse_set
from .sweep import execute, finish, prepare


def spec_from_args(a) -> SweepSpec:
    """The checked spec of the command's arguments."""
    try:
        bench = load_bench(a.bench) if a.bench else default_bench()
    except BenchError as e:
        raise SweepError(f"--bench: {e}") from None
    if a.jobs is not None:
        inputs.bounded(a.jobs, "--jobs", 1, 256)
    inputs.spp(a.spp)
    spec = SweepSpec(bench.to_dict(), [parse_set(t) for t in (a.set or [])],
                     "zip" if a.zip else "grid", parse_seeds(a.seeds), a.errors or "",
                     parse_analyses(a.analyses), a.spp, a.tracer, a.source,
                     not a.no_diffraction, not a.no_freiburg, a.bench or "default_bench.toml")
    return spec.check()


def run_from_args(a, *, progress: bool = True) -> list[str]:
    """The sweep of the arguments, run; the lines that say what was done and written."""
    plan = prepare(spec_from_args(a), a.out)
    try:
        return _run(plan, a, progress)
    finally:
        plan.release()


def _run(plan, a, progress: bool) -> list[str]:
    """The prepared sweep executed (on Dask when there is work) and finished."""
    lines = [f"sweep: {len(plan.tasks)} tasks ({len(plan.spec.points())} points x "
             f"{len(plan.spec.seeds)} seeds), {len(plan.todo)} to do"]
    if plan.todo:
        workers = min(a.jobs or default_workers(), len(plan.todo))
        with dask_client(workers=None if a.scheduler else workers,
                         address=a.scheduler) as client:
            timings = execute(plan, client=client, progress=progress)
        render = sum(t["render_s"] for t in timings.values())
        other = sum(t["calibrate_s"] - t["render_s"] + t["reanalysis_s"]
                    for t in timings.values())
        lines.append(f"sweep: ran {len(timings)} tasks: {render:.1f} s rendering, "
                     f"{other:.1f} s analysis (task seconds, summed over workers)")
    done = finish(plan)
    lines.append(f"written to {plan.out}: " + ", ".join(
        p[len(plan.out) + 1:] for p in done["paths"]))
    return lines


def cmd_sweep(a) -> int:
    """`bcam-lab sweep`: bad input and a missing renderer are SweepErrors (exit 2)."""
    from scenes.render_backend import RenderBackendError
    try:
        lines = run_from_args(a)
    except RenderBackendError as e:
        raise SweepError(f"rendering: {e}") from None
    print("\n".join(lines))
    return 0
