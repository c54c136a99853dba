"""Are the stated sigmas honest? z = (fit - truth) / sigma over many seeds of the ideal bench.

Run: .venv/bin/python benchmarks/sigma_honesty.py [--seeds 20] [--jobs 2] [--spp 16]
         [--errors all,spot_noise] [--out runs/sigma_honesty] [--from FILE]
It writes results.json under --out (the settings, seeds, spp and every seed's figures);
--from FILE [FILE ...] prints the table of earlier runs again, over all their seeds
(renders nothing: two runs of different --first-seed make one of twice the seeds).
Each seed is a whole virtual calibration (`virtual_bench.lab.calibration.run_calibration`:
Mitsuba renders, the field's spot analysis, the block calibration, the three solvers, the
Freiburg tests) of the ideal bench (thin lens, no filter, flat mirrors), whose nine
constants are exact (`scenes.optics.Optics.ideal_camera`): the truth is independent of
the fits. The seeds run on the lab's Dask cluster of --jobs worker processes
(`lab.parallel.dask_client`: one core each, glibc's malloc). Prints, per
error setting, method and constant: mean z (with its standard error), std z, max |z|;
for D, whose truth is 0 and whose solution is folded (Dx >= 0), z is not Gaussian: the
test is instead the mean of the quadratic form D^T C_D^-1 D, which is chi-square with 2
degrees of freedom (mean 2, standard error 2 / sqrt(n)). F = G - |g| in the fits' linear
parameters (solvers.projection) inherits that fold: with a true D of 0, |g| = F |D| / 2 is
biased up, and F down by about sigma_g sqrt(pi / 2). The lab states that bias
(`solvers.fold`, in each fit's diagnostics["fold_bias"]) and does not correct it; the F-fold
row is F's z less the stated bias evaluated at the true D (the test of the statement), and
the G row gives G = F (1 + |D| / 2) in F's sigma, F without the fold. Then the Freiburg
figures: the RMS over seeds of each measured figure against the RMS of its prediction. Targets
(issue 13): std z in 0.8-1.25, |mean z| < 3 standard errors, Freiburg predicted/measured
in 0.67-1.5. Asserts nothing.
"""
import collections
import os
import tempfile
import time

import drjit as dr
import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_json_atomic
from virtual_bench.core.bench import default_bench
from virtual_bench.core.reading import load_json
from virtual_bench.lab.calibration import run_calibration
from virtual_bench.lab.parallel import dask_client
from solvers import METHODS
from solvers.fold import f_bias_at

from _args import OneLineParser, all_finite, check_out, refuse

PROG = "sigma_honesty.py"

SETTINGS = ("all", "spot_noise")


def one_run(setting: str, seed: int, spp: int) -> dict:
    """One calibration's z, D quadratic forms and Freiburg figures (runs on a worker)."""
    dr.set_thread_count(1)  # one core per worker
    # each seed a camera of its own fixed pattern (PRNU, column offsets), as the note's
    # figures are over cameras: one pattern for all would shift every seed alike
    bench = default_bench().with_ideal_optics().with_values(
        camera__ccd__fixed_pattern_seed=seed)
    model = bench.error_model()
    errors = model if setting == "all" else model.only(setting)
    with tempfile.TemporaryDirectory() as d:
        r = run_calibration(bench, out_dir=d, seed=seed, errors=errors, spp=spp)
    truth = nine.from_json(r.truth["camera"])
    out = {"setting": setting, "seed": seed, "z": {}, "z_bias": {}, "d_chi2": {},
           "freiburg": {}}
    for m, f in r.calibration.fits.items():
        if m not in METHODS:  # the seven-constant export for the field (D fixed at 0)
            continue
        out["z"][m] = ((f.constants() - truth) / f.sigma).tolist()
        bias = np.array(f.diagnostics.get("apparatus_bias", np.zeros(9)))
        out["z_bias"][m] = ((f.constants() - bias - truth) / f.sigma).tolist()
        # F = G - |g| (solvers.projection) inherits D's fold: at a true D of 0, |D| is
        # biased up and F down; G = F (1 + |D| / 2), the fits' own linear parameter, is not
        v, t = f.constants(), truth
        G_fit, G_true = v[5] * (1 + np.hypot(*v[7:9]) / 2), t[5] * (1 + np.hypot(*t[7:9]) / 2)
        out.setdefault("z_G", {})[m] = float((G_fit - G_true) / f.sigma[5])
        # the fold's bias of F as the lab states it (solvers.fold), at the true D
        b = f_bias_at(t[7:9], f.camera, f.covariance)
        out.setdefault("z_F_fold", {})[m] = float((v[5] - t[5] - b) / f.sigma[5])
        D, C = f.constants()[7:9], f.covariance[7:9, 7:9]
        out["d_chi2"][m] = float(D @ np.linalg.solve(C, D))
        out.setdefault("d_zero", {})[m] = bool(np.all(D == 0))
        out["freiburg"][m] = {
            name: {"sagitta": (t.methods[m].sagitta_rms_urad, t.predicted[m].sagitta_rms_urad),
                   "absolute": (t.methods[m].absolute_rms_urad,
                                t.predicted[m].absolute_rms_urad)}
            for name, t in r.freiburg.items()}
    return out


def _row(method: str, name: str, z: np.ndarray, why: str) -> None:
    """One row of z (n,) that the constants' loop does not hold, judged as they are."""
    n, mean, std = len(z), z.mean(), z.std(ddof=1)
    ok = 0.8 <= std <= 1.25 and abs(mean) < 3 * max(std / np.sqrt(n), 1 / np.sqrt(n))
    print(f"{method:9s} {name:6s} {mean:+8.2f} {std / np.sqrt(n):6.2f} {std:7.2f} "
          f"{np.abs(z).max():7.2f}  {'ok ' if ok else 'OUT'}      {why}")


def report(results: list[dict]) -> None:
    for setting in SETTINGS:
        rows = [r for r in results if r["setting"] == setting]
        if not rows:
            continue
        n = len(rows)
        print(f"\n== errors: {setting}, {n} seeds ({', '.join(str(r['seed']) for r in rows)})")
        print(f"{'method':9s} {'const':6s} {'mean z':>8s} {'(se)':>6s} {'std z':>7s} "
              f"{'max|z|':>7s}  verdict   mean z less the stated apparatus bias")
        for m in rows[0]["z"]:
            z = np.array([r["z"][m] for r in rows])  # (n, 9)
            zb = np.array([r["z_bias"][m] for r in rows])
            for k, name in enumerate(nine.NAMES[:7]):
                mean, std = z[:, k].mean(), z[:, k].std(ddof=1)
                se = std / np.sqrt(n)
                ok = 0.8 <= std <= 1.25 and abs(mean) < 3 * max(se, 1 / np.sqrt(n))
                print(f"{m:9s} {name:6s} {mean:+8.2f} {se:6.2f} {std:7.2f} "
                      f"{np.abs(z[:, k]).max():7.2f}  {'ok ' if ok else 'OUT'}      "
                      f"{zb[:, k].mean():+.2f}")
            _row(m, "G", np.array([r["z_G"][m] for r in rows]),
                 "(G = F (1 + |D|/2) in F's sigma: F without D's fold)")
            if "z_F_fold" in rows[0]:
                _row(m, "F-fold", np.array([r["z_F_fold"][m] for r in rows]),
                     "(F less the fold's bias the lab states, solvers.fold, at the true D)")
            q = np.array([r["d_chi2"][m] for r in rows])
            ok = abs(q.mean() - 2) < 3 * 2 / np.sqrt(n)
            zero = sum(r.get("d_zero", {}).get(m, False) for r in rows)
            why = ("  (the note's global method averages four folded D's: at a truth of 0 "
                   "their mean is biased away from 0)" if m == "global" else
                   f"  ({zero} of {n} D exactly 0: the note's D grid, analytic_d_grid, puts a "
                   "D below half its step at 0)" if zero else "")
            print(f"{m:9s} {'D':6s} mean D^T C^-1 D {q.mean():.2f} (expect 2 +- "
                  f"{2 / np.sqrt(n):.2f})  {'ok' if ok else 'OUT'}{why}")
        print(f"\n{'method':9s} {'setup':13s} {'figure':9s} {'measured':>9s} {'predicted':>9s} "
              f"{'pred/meas':>9s}  (RMS over seeds, urad)")
        for m in rows[0]["freiburg"]:
            for setup in rows[0]["freiburg"][m]:
                for fig in ("sagitta", "absolute"):
                    v = np.array([r["freiburg"][m][setup][fig] for r in rows])  # (n, 2)
                    meas, pred = np.sqrt(np.mean(v[:, 0] ** 2)), np.sqrt(np.mean(v[:, 1] ** 2))
                    ratio = pred / meas
                    print(f"{m:9s} {setup:13s} {fig:9s} {meas:9.2f} {pred:9.2f} {ratio:9.2f}"
                          f"  {'ok' if 0.67 <= ratio <= 1.5 else 'OUT'}")


def print_earlier(paths: list[str]) -> None:
    """The table over the seeds of earlier runs' results.json files (one spp; a seed
    given twice for a setting is an error)."""
    results, spps, seen = [], set(), set()
    for path in paths:
        try:
            old = load_json(path)  # a FIFO or a device refused, not read
            spps.add(old["spp"])
            rows = list(old["results"])
            for r in rows:  # each a setting's seed: every method's 9 z
                if r["setting"] not in SETTINGS or not r["z"] or \
                        any(len(z) != 9 for z in r["z"].values()) or \
                        not all_finite([r["z"], r["z_bias"]]):
                    raise ValueError(f"a row of setting {r['setting']!r}: expected one of "
                                     f"{', '.join(SETTINGS)}, each method's 9 finite z")
        except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError,
                RecursionError) as e:
            refuse(PROG, f"--from {path}: not a results.json of this benchmark "
                   f"({type(e).__name__}: {str(e)[:120]})")
        for r in rows:
            if (r["setting"], r["seed"]) in seen:
                refuse(PROG, f"{path}: seed {r['seed']} ({r['setting']}) is in an earlier file")
            seen.add((r["setting"], r["seed"]))
            results.append(r)
    if len(spps) != 1:
        refuse(PROG, f"--from: the files were run at different spp ({sorted(spps)})")
    if min(collections.Counter(r["setting"] for r in results).values(), default=0) < 2:
        refuse(PROG, "--from: expected at least 2 seeds of each setting (a std)")
    print(f"sigma honesty (from {', '.join(paths)}): ideal bench, spp {spps.pop()}")
    try:
        report(results)
    except (KeyError, TypeError, IndexError, ValueError) as e:  # a row short of a figure
        refuse(PROG, f"--from {', '.join(paths)}: a row lacks a figure of this benchmark's "
               f"({type(e).__name__}: {str(e)[:120]})")


def main():
    ap = OneLineParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--errors", default=",".join(SETTINGS))
    ap.add_argument("--out", default="runs/sigma_honesty", help="where results.json goes")
    ap.add_argument("--from", dest="from_files", nargs="+", default=None,
                    help="print earlier results.json files' table again, over all their "
                    "seeds (renders nothing)")
    a = ap.parse_args()
    if a.from_files is not None:
        print_earlier(a.from_files)
        return
    settings = [s for s in a.errors.split(",") if s]
    bad = [s for s in settings if s not in SETTINGS]
    if bad or not settings:
        refuse(PROG, f"--errors {(bad or [a.errors])[0]!r}: expected a list of "
               f"{', '.join(SETTINGS)}")
    for flag, v, lo, hi in (("--seeds", a.seeds, 2, 10000), ("--jobs", a.jobs, 1, 256),
                            ("--spp", a.spp, 1, 4096), ("--first-seed", a.first_seed, 0,
                                                        2**31)):
        if not lo <= v <= hi:  # checked before a worker starts
            refuse(PROG, f"{flag} {v}: expected {lo} to {hi}")
    check_out("sigma_honesty.py", a.out)
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    t0 = time.perf_counter()
    with dask_client(workers=a.jobs) as client:
        futures = [client.submit(one_run, s, seed, a.spp, pure=False)
                   for s in settings for seed in seeds]
        results = client.gather(futures)
    print(f"sigma honesty: ideal bench, spp {a.spp}, seeds {seeds.start}-{seeds.stop - 1}, "
          f"{a.jobs} Dask workers, {time.perf_counter() - t0:.0f} s")
    report(results)
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "results.json")
    write_json_atomic(path, {"settings": settings, "seeds": list(seeds), "spp": a.spp,
                             "results": results})
    print(f"\nresults in {path}")


if __name__ == "__main__":
    main()
