"""A sweep's figures: the bias of each constant against the swept value, per method, with
the seeds' scatter and bands; the fit residual and Freiburg's absolute errors beside them;
one self-contained HTML page with every figure and the summary.

Order of calls: `plot_sweep(frame, summary, swept, out)` -> the paths written:
`bias_METHOD.png` for each method (12 panels: the nine constants' bias, in the printed
scale (D x 1e3); the rms residual; Freiburg 4 m and 16 m absolute errors, measured and as
predicted), then `sweep.html`. Each analysis is one colour: its seeds as dots, their mean
as a line with the standard error as bars, and the band of +-1 stated sigma (the seeds'
mean sigma) about the mean. The x axis is the first swept field (the point's index when
it is not a number); the other swept fields, if any, make separate lines.
"""
from __future__ import annotations

import base64
import html
import io
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from virtual_bench.core import constants as nine  # noqa: E402
from virtual_bench.core.atomic import write_bytes_atomic, write_text_atomic  # noqa: E402

COLOURS = {"field": "tab:red", "light": "tab:blue", "model": "tab:green"}


def _x(frame: pd.DataFrame, swept: list[str]) -> tuple[pd.Series, str]:
    if swept:
        x = pd.to_numeric(frame[swept[0]], errors="coerce")
        if x.notna().all():
            return x.astype(float), swept[0]
    return frame["point"].astype(float), "point"


def _series(frame: pd.DataFrame, swept: list[str]):
    """(label, colour, rows) per analysis and combination of the other swept fields."""
    others = swept[1:]
    keys = ["analysis", *others]
    for key, g in frame.groupby(keys, sort=False):
        key = key if isinstance(key, tuple) else (key,)
        label = key[0] + "".join(f", {f.split('.')[-1]}={v}" for f, v in zip(others, key[1:]))
        yield label, COLOURS.get(key[0], None), g


def _panel(ax, g: pd.DataFrame, x: pd.Series, y: str, sigma: str | None, scale: float,
           colour, label: str) -> None:
    xs = x.loc[g.index]
    ax.plot(xs, g[y] * scale, ".", color=colour, alpha=0.5, ms=4)
    by = pd.DataFrame({"x": xs, "y": g[y] * scale,
                       "s": g[sigma] * scale if sigma else np.nan}).groupby("x")
    mean, n = by["y"].mean(), by["y"].count()
    sem = by["y"].std(ddof=1) / np.sqrt(n)
    ax.errorbar(mean.index, mean.values, yerr=sem.values, color=colour, lw=1.2, capsize=2,
                label=label)
    if sigma:
        s = by["s"].mean()
        ax.fill_between(mean.index, (mean - s).values, (mean + s).values, color=colour,
                        alpha=0.15, lw=0)


def _method_figure(frame: pd.DataFrame, swept: list[str], method: str, path: str) -> None:
    g_all = frame[frame["method"] == method]
    x, xlabel = _x(frame, swept)
    fig, axes = plt.subplots(3, 4, figsize=(15, 9.5), constrained_layout=True)
    panels = [(f"bias_{c}", f"sigma_{c}", s, f"bias {lab}")
              for c, s, lab in zip(nine.NAMES, nine.PRINT_SCALE, nine.LABELS)]
    panels.append(("rms_residual_um", None, 1.0, "rms residual um"))
    for setup in ("4m", "16m"):
        panels.append((f"freiburg_{setup}_absolute_rms_urad", None, 1.0,
                       f"Freiburg {setup} absolute rms urad"))
    for ax, (col, sig, scale, title) in zip(axes.ravel(), panels):
        for label, colour, g in _series(g_all, swept):
            if g[col].notna().any():
                _panel(ax, g, x, col, sig, scale, colour, label)
            if col.startswith("freiburg") and g[f"{col}_predicted"].notna().any():
                xs = x.loc[g.index]
                p = pd.DataFrame({"x": xs, "p": g[f"{col}_predicted"]}).groupby("x")["p"].mean()
                ax.plot(p.index, p.values, "--", color=colour, lw=1,
                        label=f"{label} predicted")
        if col.startswith("bias"):
            ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(xlabel.split(".")[-1], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in (axes.ravel()[0], axes.ravel()[-1]):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(f"{method}: bias (fit minus truth) against {xlabel}; dots: seeds, bars: "
                 "standard error, bands: +-1 stated sigma", fontsize=10)
    buf = io.BytesIO()  # written atomically, as every file of the lab
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


def plot_sweep(frame: pd.DataFrame, summary: pd.DataFrame, swept: list[str], out: str
               ) -> list[str]:
    """The figures and the HTML page (module docstring); their paths."""
    paths = []
    for method in sorted(frame["method"].unique()):
        paths.append(os.path.join(out, f"bias_{method}.png"))
        _method_figure(frame, swept, method, paths[-1])
    paths.append(write_html(paths, summary, out))
    return paths


def write_html(pngs: list[str], summary: pd.DataFrame, out: str) -> str:
    """sweep.html: every figure embedded (base64) and the summary table."""
    parts = ["<!doctype html><meta charset='utf-8'><title>bcam-lab sweep</title>",
             "<h1>bcam-lab sweep</h1><p>Bias = fit minus the bench's true constants; "
             "D in units of 1e-3 in the figures.</p>"]
    for p in pngs:
        with open(p, "rb") as f:
            data = base64.b64encode(f.read()).decode("ascii")
        parts.append(f"<h2>{html.escape(os.path.basename(p))}</h2>"
                     f"<img style='max-width:100%' src='data:image/png;base64,{data}'>")
    parts.append("<h2>Summary over seeds</h2>")
    parts.append(summary.to_html(index=False, na_rep="-",  # a std of 1 seed: none
                                 float_format=lambda v: f"{v:.4g}"))
    path = os.path.join(out, "sweep.html")
    write_text_atomic(path, "\n".join(parts) + "\n")
    return path
