"""A sweep's results table and its summary over seeds, from the rows its tasks stored.

Order of calls: `load_rows(rows_dir, tasks, analyses)` reads every task's stored rows
(`rows/pNNN_sS_ANALYSIS.json`) in the sweep's order -> `results_frame(rows, swept)`, a
pandas DataFrame (one row per point x seed x analysis x method, its columns in a fixed
order; a swept value that is an array or a table is written as its JSON text); then
`write_results(frame, out)` (results.parquet and results.csv) and `summary_frame(frame,
swept)` (per point x analysis x method and constant: the mean bias, its standard error,
the std over seeds, the mean stated sigma, the seeds, and the RMS over seeds of the
global fit's |vertical - horizontal| / 2, the note's own error line pooled as the closure
pools it) -> `write_summary`. The table is
built from the stored rows alone, so it is byte for byte the same whoever ran the tasks
and however often the sweep was interrupted.
"""
from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_bytes_atomic, write_json_atomic, write_text_atomic
from virtual_bench.core.reading import load_json

from .rows import constant_columns, freiburg_columns, pairs_columns
from .spec import ANALYSES, SweepError

RESULTS_PARQUET, RESULTS_CSV, SUMMARY_CSV = "results.parquet", "results.csv", "summary.csv"


def rows_path(rows_dir: str, task: str, analysis: str) -> str:
    """Where one task's rows of one analysis are stored."""
    return os.path.join(rows_dir, f"{task}_{analysis}.json")


def store_rows(rows_dir: str, task: str, rows: dict) -> None:
    """Write each analysis's rows of one task (atomically; a stored file is final)."""
    os.makedirs(rows_dir, exist_ok=True)
    for analysis, r in rows.items():
        write_json_atomic(rows_path(rows_dir, task, analysis), r)


def load_rows(rows_dir: str, tasks: list[str], analyses: list[str]) -> list[dict]:
    """Every stored row of tasks x analyses, in that order."""
    out = []
    for task in tasks:
        for analysis in analyses:
            path = rows_path(rows_dir, task, analysis)
            try:
                rows = load_json(path, finite=True)  # the sweep writes null, never NaN
            except FileNotFoundError:
                raise  # a task not run yet: the sweep says it is not finished
            except (OSError, ValueError, RecursionError) as e:
                raise SweepError(f"{path}: unreadable rows ({str(e)[:200]})") from None
            if not isinstance(rows, list) or not all(
                    isinstance(r, dict) and isinstance(r.get("method"), str) for r in rows):
                raise SweepError(f"{path}: expected a JSON list of rows (objects with a "
                                 "method), as the sweep writes them")
            out += rows
    return out


def _cell(v):
    return json.dumps(v, sort_keys=True) if isinstance(v, (list, dict)) else v


def results_frame(rows: list[dict], swept: list[str]) -> pd.DataFrame:
    """The results table (module docstring); missing numbers (stored as null) are NaN."""
    head = ["point", *swept, "seed", "analysis", "method"]
    tail = [*constant_columns(), *pairs_columns(), "rms_residual_um", "n_rejected",
            "model_error_rms_um", *freiburg_columns()]
    keys = list(rows[0]) if rows else head + tail
    rest = [k for k in keys if k not in head and k not in tail]
    cols = head + tail + rest
    frame = pd.DataFrame([{k: _cell(r.get(k)) for k in cols} for r in rows], columns=cols)
    for c in tail + [k for k in rest if k.startswith("field_minus_light")]:
        frame[c] = pd.to_numeric(frame[c], errors="coerce").astype(float)
    order = {a: i for i, a in enumerate(ANALYSES)}
    frame["_a"] = frame["analysis"].map(order)
    frame = frame.sort_values(["point", "seed", "_a", "method"], kind="stable")
    return frame.drop(columns="_a").reset_index(drop=True)


def write_results(frame: pd.DataFrame, out: str) -> list[str]:
    """results.parquet and results.csv in out (each atomically); their paths."""
    import io
    buf = io.BytesIO()
    frame.to_parquet(buf, index=False, engine="pyarrow")
    paths = [os.path.join(out, RESULTS_PARQUET), os.path.join(out, RESULTS_CSV)]
    write_bytes_atomic(paths[0], buf.getvalue())
    write_text_atomic(paths[1], frame.to_csv(index=False, float_format="%.10g"))
    return paths


def summary_frame(frame: pd.DataFrame, swept: list[str]) -> pd.DataFrame:
    """Per point x analysis x method x constant, over the seeds: n, the mean bias, its
    standard error (std / sqrt(n)), the std over seeds (ddof 1; NaN for one seed), the
    mean stated sigma, the mean bias over the mean sigma, and rms_pairs (the RMS of
    pairs_c over the seeds; NaN where a seed has none: the methods but the global fit)."""
    out = []
    keys = ["point", *swept, "analysis", "method"]
    for key, g in frame.groupby(keys, sort=False, dropna=False):
        n = len(g)
        for c in nine.NAMES:
            b = g[f"bias_{c}"].to_numpy(float)
            s = g[f"sigma_{c}"].to_numpy(float)
            std = float(np.std(b, ddof=1)) if n > 1 else float("nan")
            mean_sigma = float(np.mean(s))
            p = g[f"pairs_{c}"].to_numpy(float)  # NaN but for the global fit
            out.append({**dict(zip(keys, key)), "constant": c, "n_seeds": n,
                        "mean_bias": float(np.mean(b)),
                        "sem_bias": std / np.sqrt(n) if n > 1 else float("nan"),
                        "std_over_seeds": std, "mean_sigma": mean_sigma,
                        "mean_bias_over_sigma": float(np.mean(b)) / mean_sigma
                        if mean_sigma > 0 else float("nan"),
                        "rms_pairs": float(np.sqrt(np.mean(p ** 2)))
                        if np.isfinite(p).all() else float("nan")})
    return pd.DataFrame(out)


def write_summary(summary: pd.DataFrame, out: str) -> str:
    """summary.csv in out (atomically); its path."""
    path = os.path.join(out, SUMMARY_CSV)
    write_text_atomic(path, summary.to_csv(index=False, float_format="%.6g"))
    return path


def write_manifest(out: str, data: dict) -> str:
    """sweep.json (atomically)."""
    path = os.path.join(out, "sweep.json")
    write_json_atomic(path, data)
    return path
