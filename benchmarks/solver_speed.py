"""Time of each solver with its honest sigma, beside a fixed numpy baseline of the same run.

Run: .venv/bin/python benchmarks/solver_speed.py [--n 200] [--seed 1]
Prints figures; asserts nothing. Data: cameras like the note's Table 5, 0.3 um spot noise,
a random block offset, on the default bench (virtual_bench.core.note_bench). Each solver
returns its sigma by linear propagation through its Jacobian (solvers.linear); "analytic
(scatter)" is the note's internal scatter of each stage, for comparison. The lab's joint
method is the errors-in-variables fit (the apparatus's errors as nuisances), whose
nuisance model is built once per apparatus (`solvers.nuisance.apparatus_nuisance`): it is
timed with one apparatus for all, as a lab's day has, and with the model built anew for
each calibration. The baseline is a
fixed numpy workload (500 least-squares solutions of 64 x 11 and 500 2 x 2 solves), so
that a loaded machine shows in both: compare ratios, not milliseconds, across runs. The
field's own calibrator (Pascal, seven constants) was measured at 3.6 ms on this machine
(issue 13): the target is every method within 2x of 4 ms. Everything is timed with BLAS on
one thread (`lab.parallel.one_blas_thread`), as `bcam-lab` and Dask's workers run the fits;
--blas-threads default leaves the library's own thread count (the machine's cores).
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from solver_data import table5_like_camera  # noqa: E402

from solvers.analytic import fit_analytic  # noqa: E402
from solvers.global_fit import fit_global  # noqa: E402
from solvers.joint import fit_joint  # noqa: E402
from solvers.nuisance import _BUILT, _MOUNT_COV  # noqa: E402
from virtual_bench.core.apparatus_errors import ApparatusSpec  # noqa: E402
from virtual_bench.core.database import calibration_text  # noqa: E402
from virtual_bench.core.note_bench import note_apparatus  # noqa: E402
from virtual_bench.core.synthetic import synthetic_measurements  # noqa: E402
from virtual_bench.lab.parallel import one_blas_thread  # noqa: E402


def baseline() -> None:
    """The fixed numpy workload."""
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(64, 11)), rng.normal(size=64)
    M, v = np.eye(2) + 0.1, np.ones(2)
    for _ in range(500):
        np.linalg.lstsq(A, b, rcond=None)
        np.linalg.solve(M, v)


def median_ms(f, items, repeat: int = 1) -> float:
    ts = []
    for _ in range(repeat):
        for m in items:
            t = time.perf_counter()
            f(m)
            ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1e3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--blas-threads", choices=("one", "default"), default="one")
    a = ap.parse_args()
    if a.blas_threads == "one":
        with one_blas_thread():
            run(a)
    else:
        run(a)


def run(a) -> None:
    rng = np.random.default_rng(a.seed)
    app = note_apparatus()
    data = [synthetic_measurements(table5_like_camera(rng), app, seed=int(rng.integers(2**31)),
                                   spot_sigma_um=0.3, block_offset_sigma_mm=0.5)[0]
            for _ in range(a.n)]
    print(f"seed {a.seed}, {a.n} calibrations, 0.3 um spot noise, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}, BLAS threads: {a.blas_threads}")
    for _ in range(20):  # warm: the first second of a run here is up to 1.6x slower
        baseline()
    base = median_ms(lambda _: baseline(), range(20))
    print(f"{'numpy baseline':32s} median {base:7.2f} ms")
    spec = ApparatusSpec(rotation_mrad=0.05)

    def cold_eiv(m):  # its apparatus's nuisance model built again, as for a new apparatus
        _BUILT.clear()  # (its mounts' covariances too: a new apparatus has new balls)
        _MOUNT_COV.clear()
        return fit_joint(app, m, apparatus_prior=spec, spot_sigma_um=0.3)

    cases = [("analytic (sigma: propagated)", lambda m: fit_analytic(app, m)),
             ("analytic (sigma: scatter)", lambda m: fit_analytic(app, m, uncertainty="scatter")),
             ("global (sigma: propagated)", lambda m: fit_global(app, m)),
             ("plain joint (sigma: propagated)", lambda m: fit_joint(app, m)),
             ("joint: the lab's (EIV)", lambda m: fit_joint(
                 app, m, apparatus_prior=spec, spot_sigma_um=0.3)),
             ("joint (EIV), a new apparatus", cold_eiv)]
    for name, f in cases:
        f(data[0])  # warm
        ms = median_ms(f, data)
        print(f"{name:32s} median {ms:7.2f} ms over {a.n}  ({ms / base:.2f} x the baseline; "
              f"{ms / 4.0:.2f} x 4 ms)")
    again = median_ms(lambda _: baseline(), range(20))
    print(f"{'numpy baseline, again':32s} median {again:7.2f} ms (a machine that changed "
          "speed during the run shows here)")
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "cal.txt")
        with open(p, "w") as f:
            f.write(calibration_text(app, data[0], device_id="B1",
                                     calibration_type="black_polar_fc", time_s=0,
                                     operator_name="bench"))
        exe = os.path.join(os.path.dirname(sys.executable), "bcam-lab")
        for method in ("joint", "analytic", "global"):
            ts = []
            for _ in range(5):
                t = time.perf_counter()
                subprocess.run([exe, "fit", p, "--method", method, "--json"], check=True,
                               capture_output=True)
                ts.append(time.perf_counter() - t)
            print(f"bcam-lab fit --method {method:8s} import-to-answer: median "
                  f"{np.median(ts) * 1e3:.0f} ms over 5 runs")


if __name__ == "__main__":
    main()
