"""Time of each solver on one calibration and on 1000, and bcam-lab fit's import-to-answer.

Run: .venv/bin/python benchmarks/solver_speed.py [--n 1000] [--seed 1]
Prints figures; asserts nothing. Data: cameras like the note's Table 5, 0.3 um spot noise,
a random block offset, on the default bench (virtual_bench.core.note_bench).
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
from virtual_bench.core.database import calibration_text  # noqa: E402
from virtual_bench.core.note_bench import note_apparatus  # noqa: E402
from virtual_bench.core.synthetic import synthetic_measurements  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    app = note_apparatus()
    data = [synthetic_measurements(table5_like_camera(rng), app, seed=int(rng.integers(2**31)),
                                   spot_sigma_um=0.3, block_offset_sigma_mm=0.5)[0]
            for _ in range(a.n)]
    print(f"seed {a.seed}, {a.n} calibrations, 0.3 um spot noise, {os.cpu_count()} cores")
    cases = [("analytic (sigma: scatter)", lambda m: fit_analytic(app, m, uncertainty="scatter")),
             ("analytic (sigma: propagate)", lambda m: fit_analytic(app, m)),
             ("global", lambda m: fit_global(app, m)),
             ("joint", lambda m: fit_joint(app, m))]
    for name, f in cases:
        f(data[0])  # warm
        t = time.perf_counter()
        f(data[0])
        one = time.perf_counter() - t
        n = a.n if "propagate" not in name else min(a.n, 100)
        t = time.perf_counter()
        for m in data[:n]:
            f(m)
        many = time.perf_counter() - t
        print(f"{name:30s} one: {one * 1e3:7.2f} ms   {n}: {many:7.2f} s "
              f"({many / n * 1e3:.2f} ms each)")
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "cal.txt")
        with open(p, "w") as f:
            f.write(calibration_text(app, data[0], device_id="B1"))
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
