"""The README's main job against the clock: `bcam-lab calibrate` (and `--quick`) in a
fresh folder, its wall time, the CPU of this process and of its Dask workers, the seconds
of each stage, and where the workers spent theirs (Dask's task stream).

Run: .venv/bin/python benchmarks/job_time.py [--quick] [--spp 16] [--jobs N] [--keep DIR]
Prints figures; asserts nothing. The issue's targets (2 idle cores): the main job under
60 s, `--quick` under 20 s. On cores that other work shares, the wall time says more
about the machine than about the job; the CPU seconds do not.
1. the job runs as `bcam-lab calibrate` does (`lab.cli`), with Dask's task stream
   recorded on the job's own cluster;
2. the figures: wall, CPU here and in the workers (ended child processes), the job's
   stage timings (job.json), and per kind of task: how many, first start, last end and
   CPU seconds (from the job's start).
"""
import collections
import contextlib
import json
import os
import resource
import sys
import tempfile
import time

import virtual_bench.lab.job as job_module
from virtual_bench.lab import cli
from virtual_bench.lab.parallel import dask_client

from _args import OneLineParser, refuse

PROG = "job_time.py"

STREAM: list = []


@contextlib.contextmanager
def _recorded(**kw):
    """The job's Dask client with its task stream recorded into STREAM."""
    from dask.distributed import get_task_stream
    with dask_client(**kw) as client:
        with get_task_stream(client) as ts:
            yield client
        STREAM.extend(ts.data)


def _tasks(t0: float) -> dict:
    """{task kind: (count, first start s, last end s, CPU s)} from STREAM."""
    by = collections.defaultdict(list)
    for t in STREAM:
        for s in t["startstops"]:
            if s["action"] == "compute":
                kind = str(t["key"]).split("-")[0].strip("('\"")
                by[kind].append((s["start"] - t0, s["stop"] - t0))
    return {k: (len(v), min(a for a, _ in v), max(b for _, b in v), sum(b - a for a, b in v))
            for k, v in sorted(by.items(), key=lambda kv: min(a for a, _ in kv[1]))}


def main() -> None:
    p = OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--jobs", type=int)
    p.add_argument("--keep", help="run in this (new) folder and keep it")
    a = p.parse_args()
    if a.keep is not None and (not a.keep or (os.path.exists(a.keep) and (
            not os.path.isdir(a.keep) or os.listdir(a.keep)))):
        refuse(PROG, f"--keep {a.keep!r}: expected a new or empty folder")
    for flag, v, lo, hi in (("--spp", a.spp, 1, 4096), ("--jobs", a.jobs, 1, 256)):
        if v is not None and not lo <= v <= hi:
            refuse(PROG, f"{flag} {v}: expected {lo} to {hi}")
    job_module.dask_client = _recorded
    with tempfile.TemporaryDirectory() as tmp:
        out = a.keep or os.path.join(tmp, "job")
        argv = ["calibrate", "--out", out, "--spp", str(a.spp)] + (["--quick"] if a.quick
                                                                  else [])
        argv += ["--jobs", str(a.jobs)] if a.jobs else []
        t0 = time.time()
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            try:
                code = cli.main(argv)
            except SystemExit as e:  # the CLI's own exit
                code = e.code
        wall = time.time() - t0
        if code != 0:  # the CLI said why in its one line
            sys.exit(code)
        here = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        with open(os.path.join(out, "job.json"), encoding="utf-8") as f:
            timings = json.load(f)["timings_s"]
    print(f"bcam-lab {' '.join(argv[:1] + argv[3:])}: exit {code}, wall {wall:.1f} s; CPU "
          f"here {here.ru_utime + here.ru_stime:.1f} s, workers "
          f"{kids.ru_utime + kids.ru_stime:.1f} s")
    print("stages (job.json): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    print(f"{'tasks':<16} {'n':>4} {'first s':>8} {'last s':>8} {'CPU s':>7}")
    for kind, (n, first, last, cpu) in _tasks(t0).items():
        print(f"{kind:<16} {n:>4} {first:>8.1f} {last:>8.1f} {cpu:>7.1f}")


if __name__ == "__main__":
    sys.exit(main())
