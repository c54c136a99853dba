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
from virtual_bench.core.reading import open_regular

from .. import inputs
from ..parallel import dask_client, default_workers
from .spec import SweepError, SweepSpec, parse_analyses, parse_seeds, parse_set
from .sweep import execute, finish, prepare


def spec_from_args(a) -> SweepSpec:
    """The checked spec of the command's arguments."""
    try:
        bench = load_bench(a.bench) if a.bench is not None else default_bench()
    except BenchError as e:
        raise SweepError(f"--bench: {e}") from None
    if a.jobs is not None:
        inputs.bounded(a.jobs, "--jobs", 1, 256)
    inputs.spp(a.spp)
    if a.errors is not None and not a.errors.strip():
        raise SweepError(f"--errors {a.errors!r}: expected a comma list of all, none, names "
                         "and -names, as calibrate --errors (leave it out for the bench's "
                         "own switches)")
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
    if a.json:
        import json
        print(json.dumps({"out": a.out, "lines": lines}))
    else:
        print("\n".join(lines))
    return 0


def cmd_plot(a) -> int:
    """`bcam-lab plot SWEEP`: the table's summary and figures drawn again from the stored
    rows (`studies.sweep.finish`) under the sweep's lock (not while a sweep works there); a
    folder that holds no sweep, or a manifest that is no checked spec, is a SweepError."""
    import json
    import os

    from ..outdir import OutDirError, claim
    from .sweep import MANIFEST, SweepPlan
    path = os.path.join(a.sweep, MANIFEST)
    try:
        with open_regular(path, "r", encoding="utf-8") as f:
            spec = SweepSpec.from_json(json.load(f)).check()
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as e:
        raise SweepError(f"{path}: not a sweep's manifest ({str(e)[:200]})") from None
    try:
        lock = claim(a.sweep, "sweep", option="SWEEP")
    except OutDirError as e:
        raise SweepError(str(e)) from None
    plan = SweepPlan(spec, os.path.abspath(a.sweep),
                     [(i, s) for i in range(len(spec.points())) for s in spec.seeds], lock=lock)
    try:
        done = finish(plan)
    except FileNotFoundError as e:
        raise SweepError(f"{a.sweep}: the sweep is not finished ({e.filename} missing): "
                         "run the same bcam-lab sweep again to resume it") from None
    finally:
        plan.release()
    if a.json:
        print(json.dumps({"written": done["paths"]}))
    else:
        print("\n".join(f"wrote {p}" for p in done["paths"]))
    return 0


def cmd_reanalyse(a) -> int:
    """`bcam-lab reanalyse SESSION`: each analysis's constants, bias against the truth and
    z, one line per method (or --json)."""
    import numpy as np

    from virtual_bench.core import constants as nine

    from ..results import ResultsError, load_run
    from .reanalysis import reanalyse
    analyses = parse_analyses(a.analyses)
    try:
        run = load_run(a.session)
    except (ResultsError, OSError, ValueError) as e:
        raise SweepError(f"{a.session}: not a finished calibration session ({e})") from None
    truth = run.truth.get("camera") if run.truth else None
    if not truth:
        raise SweepError(f"{a.session}: a real camera's session (no truth): reanalyse is for "
                         "the virtual bench's sessions")
    out = {}
    for analysis in analyses:
        cal = reanalyse(a.session, analysis, run=run)
        out[analysis] = {}
        for m, f in cal.fits.items():
            bias = nine.difference(f.constants(), nine.from_json(truth))
            with np.errstate(invalid="ignore", divide="ignore"):
                z = np.where(f.sigma > 0, bias / f.sigma, np.nan)
            out[analysis][m] = {"constants": nine.to_json(f.constants()),
                                "sigma": nine.to_json(f.sigma), "bias": nine.to_json(bias),
                                "z": [None if not np.isfinite(x) else float(x) for x in z]}
    if a.json:  # one line, a non-finite number as null (never NaN)
        from ..exits import print_json
        print_json(out)
        return 0
    print("  " + nine.table_header(label_width=22))
    for analysis, methods in out.items():
        for m, e in methods.items():
            print("  " + nine.table_row(f"{analysis} {m} bias", nine.from_json(e["bias"]),
                                        label_width=22))
    return 0
