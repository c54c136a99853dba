"""Accuracy of the solvers: noise-free floors, and predicted sigma against seeded scatter.

Run: .venv/bin/python benchmarks/solver_accuracy.py [--trials 300] [--seed 2]
Prints figures; asserts nothing. Cameras like the note's Table 5 on the default bench with
a random 3-mrad tilt of the cage and a random block offset (0.5 mm per axis).
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from solver_data import table5_like_camera  # noqa: E402

from solvers.analytic import fit_analytic  # noqa: E402
from solvers.global_fit import fit_global  # noqa: E402
from solvers.joint import fit_joint  # noqa: E402
from virtual_bench.core.note_bench import note_apparatus  # noqa: E402
from virtual_bench.core.synthetic import synthetic_measurements  # noqa: E402

NAMES = ["Px", "Py", "Pz", "tx", "ty", "F", "psi", "Dx", "Dy"]
FITS = {"analytic": fit_analytic, "global": fit_global, "joint": fit_joint}


def trial(rng, noise):
    cam = table5_like_camera(rng)
    app = note_apparatus(tilt_mrad=rng.normal(0, 3, 3))
    meas, _ = synthetic_measurements(cam, app, seed=int(rng.integers(2**31)),
                                     spot_sigma_um=noise, block_offset_sigma_mm=0.5)
    return cam, app, meas


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    print(f"seed {a.seed}; units mm, mrad, D dimensionless")
    print("noise-free: max |error| over 50 cameras")
    worst = {k: np.zeros(9) for k in FITS}
    for _ in range(50):
        cam, app, meas = trial(rng, 0.0)
        for k, f in FITS.items():
            worst[k] = np.maximum(worst[k], np.abs(f(app, meas).constants() - cam.constants()))
    print(f"{'':10}" + "".join(f"{n:>10}" for n in NAMES))
    for k, w in worst.items():
        print(f"{k:10}" + "".join(f"{v:10.1e}" for v in w))
    for noise in (0.1, 1.0):
        print(f"\nspot noise {noise} um, {a.trials} trials: RMS error / RMS predicted sigma, "
              "and RMS error")
        err = {k: [] for k in FITS}
        sig = {k: [] for k in FITS}
        for _ in range(a.trials):
            cam, app, meas = trial(rng, noise)
            for k, f in FITS.items():
                r = f(app, meas)
                err[k].append(r.constants() - cam.constants())
                sig[k].append(r.sigma)
        for k in FITS:
            e, s = np.array(err[k]), np.array(sig[k])
            ratio = np.sqrt((e**2).mean(0)) / np.sqrt((s**2).mean(0))
            print(f"{k:10}" + "".join(f"{v:10.3f}" for v in ratio) + "   ratio")
            print(f"{'':10}" + "".join(f"{v:10.2e}" for v in np.sqrt((e**2).mean(0))) + "   rms err")


if __name__ == "__main__":
    main()
