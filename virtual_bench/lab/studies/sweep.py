"""A sweep: every point x seed a resumable calibration session, analysed several ways, one
table, its summary and its figures.

Order of calls: `plan = prepare(spec, out)` checks the spec (`studies.spec`) and the
output folder (new, empty, or this same sweep's: then it resumes; anything else is a
`SweepError`), and only then writes `out/sweep.json` and lists the tasks still to do
(a task is done when its rows of every analysis asked for are stored); `execute(plan,
client=...)` runs them (`studies.runner.run_task`) here, one after the other, or on a
Dask client (`lab.parallel.dask_client`: a LocalCluster or a scheduler), storing each
task's rows as it finishes, with a progress line; `finish(plan)` builds the table from the
stored rows (`studies.table`), its summary and the figures (`studies.plot`).
`run_sweep(spec, out)` chains the three. The folder:

    out/sweep.json                 the spec (bench, swept fields, seeds, settings)
    out/sessions/pNNN_sS/          one calibration session per point x seed (images/, ...)
    out/rows/pNNN_sS_ANALYSIS.json the rows of one task and analysis
    out/results.parquet, .csv      the table; out/summary.csv; out/bias_METHOD.png;
    out/sweep.html

An interrupted sweep, run again with the same command, takes no image again and
re-analyses nothing already stored; the table is built from the stored rows alone.
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field

from .plot import plot_sweep
from .runner import run_task
from .spec import SweepError, SweepSpec, task_name
from .table import (load_rows, results_frame, rows_path, store_rows, summary_frame,
                    write_manifest, write_results, write_summary)

MANIFEST = "sweep.json"


@dataclass
class SweepPlan:
    """A prepared sweep: its spec, folder, every task [(point index, seed)] and those
    still to do {task name: (point index, seed, [analyses missing])}."""

    spec: SweepSpec
    out: str
    tasks: list
    todo: dict = field(default_factory=dict)

    @property
    def sessions_dir(self) -> str:
        return os.path.join(self.out, "sessions")

    @property
    def rows_dir(self) -> str:
        return os.path.join(self.out, "rows")

    def names(self) -> list[str]:
        return [task_name(i, s) for i, s in self.tasks]


def check_out(spec: SweepSpec, out: str) -> bool:
    """True when out holds this same sweep (to resume); False when it is new or empty;
    SweepError when it holds anything else."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise SweepError(f"--out {out}: a file: expected a folder for the sweep")
    if not os.path.isdir(out) or not os.listdir(out):
        return False
    path = os.path.join(out, MANIFEST)
    if not os.path.isfile(path):
        raise SweepError(f"--out {out}: holds something else (no {MANIFEST}): expected a new "
                         "or empty folder, or an earlier run of the same sweep")
    try:
        with open(path, encoding="utf-8") as f:
            old = SweepSpec.from_json(json.load(f))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SweepError(f"--out {out}: unreadable {MANIFEST} ({e}): expected an earlier "
                         "run of the same sweep") from None
    differs = old.same_work(spec)
    if differs:
        raise SweepError(f"--out {out}: holds another sweep (its {differs} differs): expected "
                         "the same settings to resume it, or another --out")
    return True


def prepare(spec: SweepSpec, out: str) -> SweepPlan:
    """Check everything, then write sweep.json and list the tasks to do (module
    docstring)."""
    spec.check()
    out = os.path.abspath(out)
    check_out(spec, out)
    os.makedirs(out, exist_ok=True)
    write_manifest(out, spec.to_json())
    tasks = [(i, s) for i in range(len(spec.points())) for s in spec.seeds]
    plan = SweepPlan(spec, out, tasks)
    for i, s in tasks:
        missing = [a for a in spec.analyses
                   if not os.path.exists(rows_path(plan.rows_dir, task_name(i, s), a))]
        if missing:
            plan.todo[task_name(i, s)] = (i, s, missing)
    return plan


class Progress:
    """Tasks done of the total with the time per task and an ETA: a tqdm bar on a
    terminal, else one plain line per task on the stream."""

    def __init__(self, total: int, done: int, *, stream=None, enabled: bool = True):
        self.stream = stream or sys.stderr
        self.total, self.done, self.enabled = total, done, enabled
        self.start, self.new = time.perf_counter(), 0
        self.bar = None
        if enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=done, desc="sweep", unit="task",
                            file=self.stream)

    def update(self, name: str, seconds: float) -> None:
        self.done += 1
        self.new += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(name)
            self.bar.update(1)
            return
        elapsed = time.perf_counter() - self.start
        eta = elapsed / self.new * (self.total - self.done)
        print(f"sweep: {self.done}/{self.total} {name} done in {seconds:.1f} s; elapsed "
              f"{elapsed:.0f} s, ETA {eta:.0f} s", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _seconds(result: dict) -> float:
    t = result["timings_s"]
    return t["calibrate_s"] + t["reanalysis_s"]


def execute(plan: SweepPlan, *, client=None, progress: bool = True, on_done=None,
            stream=None) -> dict:
    """Run the tasks still to do, here (client None) or on the Dask client, storing each
    one's rows as it finishes. on_done(task name), if given, is called after each.
    Returns {task name: timings_s} of the tasks run."""
    spec_json = plan.spec.to_json()
    bar = Progress(len(plan.tasks), len(plan.tasks) - len(plan.todo), stream=stream,
                   enabled=progress)
    timings = {}

    def done(name: str, result: dict) -> None:
        store_rows(plan.rows_dir, name, result["rows"])
        timings[name] = result["timings_s"]
        bar.update(name, _seconds(result))
        if on_done is not None:
            on_done(name)
    try:
        if client is None:
            for name, (i, s, analyses) in plan.todo.items():
                done(name, run_task(spec_json, i, s, plan.sessions_dir, analyses))
        else:
            from dask.distributed import as_completed  # deferred: a heavy import
            futures = {client.submit(run_task, spec_json, i, s, plan.sessions_dir, analyses,
                                     pure=False): name
                       for name, (i, s, analyses) in plan.todo.items()}
            try:
                for fut in as_completed(list(futures)):
                    done(futures[fut], fut.result())
            except BaseException:
                client.cancel(list(futures))
                raise
    finally:
        bar.close()
    plan.todo = {}
    return timings


def finish(plan: SweepPlan) -> dict:
    """The table, summary and figures from the stored rows: {"frame", "summary",
    "paths"}."""
    swept = [p for p, _ in plan.spec.sets]
    frame = results_frame(load_rows(plan.rows_dir, plan.names(), plan.spec.analyses), swept)
    paths = write_results(frame, plan.out)
    summary = summary_frame(frame, swept)
    paths.append(write_summary(summary, plan.out))
    paths += plot_sweep(frame, summary, swept, plan.out)
    return {"frame": frame, "summary": summary, "paths": paths}


def run_sweep(spec: SweepSpec, out: str, *, client=None, progress: bool = True,
              on_done=None) -> dict:
    """prepare, execute, finish (module docstring); finish's result with "timings_s"."""
    plan = prepare(spec, out)
    timings = execute(plan, client=client, progress=progress, on_done=on_done)
    return {**finish(plan), "timings_s": timings}
