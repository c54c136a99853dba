"""Closure with the note: many seeds of the virtual bench against the note's own figures.

For each seed (on Dask workers, `lab.parallel`) the default bench's whole calibration as
the main job runs it (every error of the bench's model on, the Freiburg tests) and the
note's repeat (`lab.calibration.run_calibration(repeat_of=...)`: the first's CMM numbers,
block positions and rotation bias kept; camera, cage and block placed again, new noise).
The truth it is checked against is the note's published figures (`lab.note_figures`),
independent of the code: Tables 4 and 5 (each constant's error), 6 (std of analytic minus
global over 8 cameras), 7 (std of repeat minus first over 8 cameras), Freiburg's 4 m
sagitta and absolute RMS, and its 16 m test's errors at 4 and 12 m. Tables 4 and 5's
error lines are compared as the note made them: per camera, the global fit's
|vertical - horizontal| / 2 (the note's Table 3 gives it so: its Error row is half the
difference of its Vertical and Horizontal rows) and the analytic method's stages' internal
scatter (`solvers.analytic`, uncertainty="scatter"; the note does not say how its
analytic errors were made), pooled over 8 cameras as an RMS (a per-camera standard
deviation); beside each, the band of the std of 8 seeds' fit - truth (what the line
estimates) and the lab's stated sigma.

What it prints, per figure and constant: the note's value; the lab's median, 68 % and 95 %
bands; which band the note's value falls outside, if any. A std over 8 cameras
is itself uncertain (~25 %): its band is that of the std of 8 seeds drawn from the seeds
run (resampled, 4000 times); the stated sigma's rows add the std of (fit - truth) / sigma,
whether the sigma is honest (1 is).

It writes results.json under --out (the seeds, every seed's figures, the bands) and
nothing else; the sessions go to a temporary folder. It does not assert anything.
Run: python benchmarks/closure.py [--seeds 20] [--spp 16] [--workers 2] [--bench FILE]
(--from runs/closure/results.json prints an earlier run's table again)
"""
from __future__ import annotations

import contextlib
import os
import tempfile
import time

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_json_atomic
from virtual_bench.core.bench import BenchError, default_bench, load_bench
from virtual_bench.core.reading import load_json
from virtual_bench.lab.calibration import run_calibration
from virtual_bench.lab.fit import run_method
from virtual_bench.lab.note_figures import (FREIBURG_4M, FREIBURG_16M_BY_RANGE, TABLE4_ERROR,
                                            TABLE5_ERROR, TABLE6_STD, TABLE7_STD)
from virtual_bench.lab.parallel import dask_client

from _args import OneLineParser, all_finite, check_out, refuse

SEED_STEP = 100  # seed k's main calibration uses k*100, its repeat k*100+1: no overlap
RESAMPLES = 4000


def one_seed(seed: int, spp: int, folder: str, bench_file: str | None = None) -> dict:
    """One seed's figures: stated sigma and error of analytic and global (9,), analytic
    minus global (9,), repeat minus first analytic (9,), the joint fit's Freiburg figures;
    on the default bench, or bench_file's (a bench TOML: another error model to test)."""
    bench = default_bench() if bench_file is None else load_bench(bench_file)
    main = run_calibration(bench, out_dir=os.path.join(folder, f"s{seed}"), seed=seed,
                           spp=spp)
    again = run_calibration(bench, out_dir=os.path.join(folder, f"s{seed}r"), seed=seed + 1,
                            spp=spp, freiburg=False, repeat_of=main.calibration)
    truth = nine.from_json(main.truth["camera"])
    cal = main.calibration
    fits, fits2 = cal.fits, again.calibration.fits
    out = {"seed": seed}
    for m in ("analytic", "global"):
        out[f"{m}_sigma"] = fits[m].sigma.tolist()
        out[f"{m}_error"] = nine.difference(fits[m].constants(), truth).tolist()
    # the note's own error lines: the global fit's |vertical - horizontal| / 2 (its Table
    # 3), the analytic method's stages' internal scatter (the same data, its D grid)
    out["global_note_error"] = list(fits["global"].diagnostics["rows"]["Error"])
    grid = {"d_method": "successive"} if bench.error_model().is_on("analytic_d_grid") else {}
    out["analytic_note_error"] = run_method(
        "analytic", cal.apparatus, cal.measurements, uncertainty="scatter",
        sensor_code=fits["analytic"].camera.sensor_code, **grid).sigma.tolist()
    out["analytic_minus_global"] = nine.difference(fits["analytic"].constants(),
                                                   fits["global"].constants()).tolist()
    out["repeat_minus_first"] = nine.difference(fits2["analytic"].constants(),
                                                fits["analytic"].constants()).tolist()
    f4 = main.freiburg["freiburg_4m"].methods["joint"]
    f16 = main.freiburg["freiburg_16m"].methods["joint"]
    out["freiburg_4m"] = [f4.sagitta_rms_urad, f4.absolute_rms_urad]
    out["freiburg_16m_stations"] = [list(map(float, s)) for s in f16.station_rms_urad]
    return out


def bands(x: np.ndarray) -> np.ndarray:
    """(5, ...) the 2.5, 16, 50, 84, 97.5 % points of x (k, ...) over its first axis."""
    return np.percentile(x, [2.5, 16, 50, 84, 97.5], axis=0)


def std_of_8_bands(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(5, 9) the bands of the std of 8 seeds drawn without replacement from x (k, 9)."""
    k = len(x)
    idx = np.array([rng.choice(k, size=min(8, k), replace=False) for _ in range(RESAMPLES)])
    return bands(np.std(x[idx], axis=1, ddof=1))


def rms_of_8_bands(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(5, 9) the bands of the RMS of 8 seeds drawn without replacement from x (k, 9):
    a per-camera error line pooled over the note's 8 cameras."""
    k = len(x)
    idx = np.array([rng.choice(k, size=min(8, k), replace=False) for _ in range(RESAMPLES)])
    return bands(np.sqrt(np.mean(x[idx] ** 2, axis=1)))


def _cell(b: np.ndarray, note: float, scale: float) -> str:
    """'median [68 %] {95 %}' with the note's place, printed at scale."""
    if not np.isfinite(note):
        return f"{b[2] * scale:.3g}"
    flag = " OUTSIDE 95 %" if not b[0] <= note <= b[4] else \
        " outside 68 %" if not b[1] <= note <= b[3] else ""
    return (f"{b[2] * scale:.3g} [{b[1] * scale:.3g}-{b[3] * scale:.3g}] "
            f"{{{b[0] * scale:.3g}-{b[4] * scale:.3g}}}{flag}")


def summarise(rows: list[dict], rng: np.random.Generator) -> dict:
    """The bands of every figure (module docstring)."""
    get = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
    out = {}
    for m, note in (("analytic", TABLE4_ERROR), ("global", TABLE5_ERROR)):
        sig, err = get(f"{m}_sigma"), get(f"{m}_error")
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(sig > 0, err / sig, np.nan)
        out[f"{m}_sigma"] = {"note": note, "bands": bands(sig),
                             "std_z": np.nanstd(z, axis=0, ddof=1),
                             "rms_error": np.sqrt(np.mean(err ** 2, axis=0))}
        if f"{m}_note_error" in rows[0]:  # results.json of an earlier lab lack it
            out[f"{m}_note_error"] = {"note": note,
                                      "bands": rms_of_8_bands(get(f"{m}_note_error"), rng),
                                      "true_bands": std_of_8_bands(err, rng)}
    for key, note in (("analytic_minus_global", TABLE6_STD), ("repeat_minus_first", TABLE7_STD)):
        x = get(key)
        out[key] = {"note": note, "bands": std_of_8_bands(x, rng),
                    "std_all": np.std(x, axis=0, ddof=1)}
    f4 = get("freiburg_4m")
    out["freiburg_4m"] = {"note": np.array([FREIBURG_4M["sagitta_rms_urad"],
                                            FREIBURG_4M["absolute_rms_urad"]]),
                          "bands": bands(f4)}
    st = np.array([[s[1] for s in r["freiburg_16m_stations"]] for r in rows])
    ranges = [s[0] for s in rows[0]["freiburg_16m_stations"]]
    out["freiburg_16m"] = {"ranges_m": ranges, "bands": bands(st),
                           "note": np.array([_note_16m(r) for r in ranges])}
    return out


def _note_16m(r: float) -> float:
    """The note's 16 m figure at the station's range (within 0.5 m), else NaN."""
    near = min(FREIBURG_16M_BY_RANGE, key=lambda x: abs(x - r))
    return FREIBURG_16M_BY_RANGE[near] if abs(near - r) < 0.5 else np.nan


def _note_text(note: float, scale: float) -> str:
    """The note's figure at scale, or '-' where the note gives none (its Table 4 has no D)."""
    return f"{note * scale:.3g}" if np.isfinite(note) else "-"


def print_summary(s: dict, n: int, spp: int) -> None:
    print(f"\n{n} seeds, {spp} rays per pixel. Cells: median [68 %] {{95 %}}; where the "
          "note's value falls outside a band, which.")
    for key, title in (("analytic_note_error", "Table 4 error: the analytic method's stage "
                        "scatter, RMS of 8 (beside it: the std of 8 of fit - truth)"),
                       ("global_note_error", "Table 5 error: the global fit's |vertical - "
                        "horizontal| / 2, RMS of 8 (beside it: the std of 8 of fit - truth)"),
                       ("analytic_sigma", "The lab's stated sigma, analytic (against Table 4)"),
                       ("global_sigma", "The lab's stated sigma, global (against Table 5)"),
                       ("analytic_minus_global", "Table 6 std of analytic - global (std of 8)"),
                       ("repeat_minus_first", "Table 7 std of repeat - first (std of 8)")):
        if key not in s:
            continue
        e = s[key]
        print(f"\n{title}")
        for i, label in enumerate(nine.LABELS):
            sc = nine.PRINT_SCALE[i]
            extra = ""
            if "std_z" in e:
                extra = f"  std z {e['std_z'][i]:.2f}, rms error {e['rms_error'][i] * sc:.3g}"
            if "true_bands" in e:
                extra = "  true " + _cell(e["true_bands"][:, i], e["note"][i], sc)
            print(f"  {label:>5}: note {_note_text(e['note'][i], sc)}  lab "
                  f"{_cell(e['bands'][:, i], e['note'][i], sc)}{extra}")
    print("\nFreiburg 4 m (joint fit), urad")
    for i, label in enumerate(("sagitta RMS", "absolute RMS")):
        print(f"  {label}: note {s['freiburg_4m']['note'][i]:.3g}  lab "
              f"{_cell(s['freiburg_4m']['bands'][:, i], s['freiburg_4m']['note'][i], 1)}")
    print("Freiburg 16 m, each station's RMS about its mean (joint fit), urad")
    for i, r in enumerate(s["freiburg_16m"]["ranges_m"]):
        note = s["freiburg_16m"]["note"][i]
        print(f"  {r:5.2f} m: note {_note_text(note, 1)}  lab "
              f"{_cell(s['freiburg_16m']['bands'][:, i], note, 1)}")


def _refuse(line: str) -> None:
    refuse("closure.py", line)


def _check_options(a) -> None:
    """The options of a run, checked before a worker starts: at least 2 seeds (a std),
    rays 1 to 4096, workers >= 1, and an --out that is a writable folder or can be one."""
    for flag, v, lo, hi in (("--seeds", a.seeds, 2, 10000), ("--spp", a.spp, 1, 4096),
                            ("--workers", a.workers, 1, 256)):
        if v is not None and not lo <= v <= hi:
            _refuse(f"{flag} {v}: expected {lo} to {hi}")
    if a.bench is not None:
        try:
            load_bench(a.bench)
        except BenchError as e:
            _refuse(f"--bench: {e}")
        a.bench = os.path.abspath(a.bench)  # the workers' own folder may be another
    check_out("closure.py", a.out)


#: The figures of a row (`one_seed`) and their lengths.
ROW_LENGTHS = {**{k: 9 for k in ("analytic_sigma", "analytic_error", "global_sigma",
                                 "global_error", "analytic_minus_global",
                                 "repeat_minus_first")}, "freiburg_4m": 2}


def _check_rows(rows: list) -> None:
    """ValueError unless every row has `one_seed`'s figures, each of its length, finite,
    and as many 16 m stations as the first."""
    for r in rows:
        if not all_finite(r):
            raise ValueError(f"the row of seed {r.get('seed')} holds a number not finite")
        for k, n in ROW_LENGTHS.items():
            if len(r[k]) != n:
                raise ValueError(f"{k} of seed {r.get('seed')}: expected {n} numbers")
        if len(r["freiburg_16m_stations"]) != len(rows[0]["freiburg_16m_stations"]) or \
                any(len(st) != 2 for st in r["freiburg_16m_stations"]):
            raise ValueError(f"the 16 m stations of seed {r.get('seed')}: expected "
                             "(range, RMS) of each station of the first row's")


def _from_file(path: str) -> None:
    """--from: an earlier results.json's table again, or one line naming the file."""
    try:
        old = load_json(path)  # a FIFO or a device refused, not read
        rows = old["rows"]
        if not isinstance(rows, list) or len(rows) < 2:
            raise ValueError("expected at least 2 rows (seeds)")
        _check_rows(rows)
        with np.errstate(all="ignore"):
            summary = summarise(rows, np.random.default_rng(old["resample_seed"]))
        n, spp = len(rows), int(old["spp"])
        if not 1 <= spp <= 4096:
            raise ValueError(f"spp {spp}: expected 1 to 4096")
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError,
            RecursionError, OverflowError) as e:
        _refuse(f"--from {path}: not a closure results.json ({type(e).__name__}: "
                f"{str(e)[:120]})")
    print_summary(summary, n, spp)


@contextlib.contextmanager
def _client(a):
    """The run's Dask client, or one line when --scheduler cannot be reached."""
    try:
        stack = contextlib.ExitStack()
        client = stack.enter_context(dask_client(workers=a.workers, address=a.scheduler))
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        _refuse(f"--scheduler {a.scheduler}: no Dask scheduler there ({type(e).__name__}: "
                f"{str(e)[:100]})")
    with stack:
        yield client


def main() -> None:
    ap = OneLineParser(prog="closure.py", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="how many seeds (default 20)")
    ap.add_argument("--spp", type=int, default=16, help="rays per pixel (the main job's 16)")
    ap.add_argument("--workers", type=int, default=None, help="Dask workers (default: cores)")
    ap.add_argument("--scheduler", default=None, help="a Dask scheduler's address")
    ap.add_argument("--out", default="runs/closure", help="where results.json goes")
    ap.add_argument("--bench", default=None,
                    help="a bench TOML to run instead of the default (e.g. other error sizes)")
    ap.add_argument("--from", dest="from_file", default=None,
                    help="summarise an earlier results.json again (renders nothing)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    if a.from_file is not None:
        return _from_file(a.from_file)
    _check_options(a)
    seeds = [SEED_STEP * (k + 1) for k in range(a.seeds)]
    with tempfile.TemporaryDirectory() as tmp, _client(a) as client:
        futures = [client.submit(one_seed, s, a.spp, tmp, a.bench, pure=False) for s in seeds]
        rows = client.gather(futures)
    summary = summarise(rows, np.random.default_rng(20001))
    print_summary(summary, len(rows), a.spp)
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "results.json")
    write_json_atomic(path, {"seeds": seeds, "spp": a.spp, "resample_seed": 20001,
                             "bench": a.bench or "default",
                             "rows": rows, "summary": summary})
    print(f"\n{time.perf_counter() - t0:.0f} s; results in {path}")


if __name__ == "__main__":
    main()
