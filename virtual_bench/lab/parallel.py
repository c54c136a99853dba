"""The lab's Dask clusters: a local one for `--jobs N`, or a scheduler's address.

Order of calls: `with dask_client(workers=N) as client:` (or `address="tcp://..."`, a
scheduler whose workers have the lab installed) -> `client.submit(...)`; the results do
not depend on which worker ran what (every task is seeded by its own arguments). Local
workers are processes with one thread each, and Dr.Jit's own thread pool set to one
thread in them, so that N workers use N cores; a local cluster's scheduler, workers and
dashboard (a free port) listen on 127.0.0.1 only. `with one_blas_thread():` gives this
process's BLAS one thread too (`bcam-lab` runs every command so). This module runs no lab
code itself.
"""
from __future__ import annotations

import contextlib
import logging
import os


def _worker_setup() -> None:
    """In a worker: Dr.Jit's LLVM thread pool to one thread (if Dr.Jit is there), Ctrl-C
    left to the main process, and the warnings as `bcam-lab` has them
    (`lab.exits.guarded`): numpy's floating-point ones silenced (results are checked
    instead), any other one line on stderr."""
    import warnings

    import numpy as np

    from .exits import _show_warning
    try:  # Ctrl-C reaches the terminal's whole process group: the main process ends the
        # command in one line and stops the cluster; a worker's traceback would add dozens
        import signal
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the worker's main thread: leave its handler
        pass
    np.seterr(all="ignore")
    warnings.simplefilter("ignore", RuntimeWarning)
    warnings.showwarning = _show_warning
    try:
        import drjit as dr
        dr.set_thread_count(1)
    except ImportError:  # the numpy tracer needs no Dr.Jit
        pass


@contextlib.contextmanager
def one_blas_thread():
    """BLAS (numpy's and scipy's linear algebra) on one thread in this process, as Dask's
    workers run it (distributed's pre-spawn environment sets OPENBLAS_NUM_THREADS=1): the
    lab's matrices are at most about 120 x 50, where a second thread only adds its
    hand-over, and while the workers hold the cores it waits for one (the lab's joint fit
    took 14 ms with one thread and 48 ms with two, the cores busy rendering)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _worker_environ() -> dict:
    """Distributed's environment for its worker processes without its
    MALLOC_TRIM_THRESHOLD_ (65536), which fixes glibc's thresholds: every block of more
    than 128 kB (a spot's rays, a frame) is then mapped afresh and its pages zeroed by the
    kernel, and the lab's renders and Freiburg sources took 1.6-1.8x the CPU of the same
    code in a plain process (measured here: a setup's sources 2.9-3.4 s a group of six
    against 1.6-2.2 s; in a plain process with the variable set, the same 2.6-3.6 s).
    The workers' memory is returned as any Python process's is."""
    import dask
    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return env


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


@contextlib.contextmanager
def dask_client(*, workers: int | None = None, address: str | None = None):
    """A Dask distributed client: on a LocalCluster of `workers` processes (default: the
    cores), or on the scheduler at `address`. Closed (and a local cluster stopped) on
    exit."""
    from dask.distributed import Client, LocalCluster  # deferred: a heavy import
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if address:
        with Client(address) as client:
            yield client
        return
    import dask
    # every task goes to a worker when submitted, so that the workers run them by their
    # priority (Dask's queue of root tasks would let a later, lower task jump ahead); the
    # workers' malloc as glibc has it (_worker_environ); no statistical profiler in the
    # workers (it samples their stacks every 10 ms: no lab task reads it); Dask's own
    # logs silenced: a task's error reaches this process as its exception and ends the
    # command in one line (`lab.exits`), not as the workers' tracebacks
    with dask.config.set({"distributed.scheduler.worker-saturation": float("inf"),
                          "distributed.nanny.pre-spawn-environ": _worker_environ(),
                          "distributed.worker.profile.enabled": False}), \
            LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                         processes=True, dashboard_address="127.0.0.1:0",
                         silence_logs=logging.CRITICAL + 1) as cluster, \
            Client(cluster) as client:
        client.run(_worker_setup)
        yield client
