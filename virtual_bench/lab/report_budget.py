"""The report's error budget and closure sections, from a `results.Job`'s JSON.

Order of calls: `budget_lines(job)` -> the budget's tables (`lab.budget`'s rows: each
error term alone, their quadrature sum against the total, the bias rows);
`closure_lines(job)` -> this run's figures beside the note's published ones
(`lab.note_figures`), with where their bands over seeds come from
(`benchmarks/closure.py`). It computes nothing beyond ratios and sums.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.error_model import BY_NAME

from .note_figures import (FREIBURG_4M, FREIBURG_16M_BY_RANGE, TABLE4_ERROR, TABLE5_ERROR,
                           TABLE6_STD, TABLE7_STD)
from .results import Job

SETUPS = (("freiburg_4m", "4 m"), ("freiburg_16m", "16 m"))


def md_row(cells) -> str:
    """One Markdown table row; a cell's own "|" (|V - H|, |analytic - global|) escaped,
    or it would split the cell."""
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def _md(title: str, header: list, rows: list, note: str = "") -> list:
    out = [f"## {title}", "", md_row(header), "|" + "---|" * len(header)]
    out += [md_row(r) for r in rows]
    return out + ([""] + [note] if note else []) + [""]


def _row_cells(entry: dict) -> list:
    c = [f"{v:.4f}" for v in nine.printed(entry["constants"])]
    for s, _ in SETUPS:
        f = entry.get(s)
        c += [f"{f['sagitta_rms_urad']:.2f}", f"{f['absolute_rms_urad']:.2f}"] if f \
            else ["", ""]
    return c


def _ratio(a, b) -> str:
    """a / b to 2 decimals; "" where either is missing or b is 0 (no ratio to state)."""
    return f"{a / b:.2f}" if a is not None and b else ""


def budget_lines(job: Job, method: str = "joint") -> list:
    """The budget's table for `method` (default the joint fit) and its bias rows."""
    b = job.budget
    if not b or "rows" not in b or not b.get("total") or method not in b["total"] \
            or method not in b.get("quadrature", {}) \
            or any(method not in b["rows"].get(t, {}) for t in b["terms"]):
        return []  # a budget without this method's fits (it was refused)
    header = ["error term", *nine.LABELS] + [f"{n} {k}" for _, n in SETUPS
                                            for k in ("sagitta", "absolute")]
    rows = [[f"{t} ({BY_NAME[t].origin})"] + _row_cells(b["rows"][t][method])
            for t in b["terms"]]
    q, tot = b["quadrature"][method], b["total"][method]
    rows.append(["quadrature sum"] + _row_cells(q))
    pairings = b.get("pairings", 1)  # a budget saved before the pairings had one
    rows.append([f"total (all at once, {pairings * b['draws']} superpositions)"]
                + _row_cells(tot))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.array(q["constants"]) / np.array(tot["constants"])
    rows.append(["sum / total"] + [f"{r:.2f}" if np.isfinite(r) else "" for r in ratio]
                + [_ratio(q.get(s, {}).get(k), tot.get(s, {}).get(k)) for s, _ in SETUPS
                   for k in ("sagitta_rms_urad", "absolute_rms_urad")])
    fit = job.main.calibration.fits.get(method)
    if fit is not None and fit.sigma is not None:
        stated = nine.printed(fit.sigma)
        pred = [job.main.freiburg[s].predicted[method] if job.main.freiburg else None
                for s, _ in SETUPS]
        rows.append(["the calibration's stated sigma"] + [f"{v:.4f}" for v in stated]
                    + [f"{x:.2f}" for p in pred if p is not None
                       for x in (p.sagitta_rms_urad, p.absolute_rms_urad)])
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = nine.printed(np.array(q["constants"])) / stated
        rows.append(["sum / stated"] + [f"{r:.2f}" if np.isfinite(r) else "" for r in r2]
                    + [_ratio(q.get(s, {}).get(k), getattr(p, k)) for (s, _), p in
                       zip(SETUPS, pred) if p is not None
                       for k in ("sagitta_rms_urad", "absolute_rms_urad")])
    out = _md(f"Error budget ({method} fit): each error term alone, RMS over "
              f"{b['draws']} draws (seed {b['seed']})", header, rows,
              "Each row: the term alone at the bench's size, drawn afresh, about noise-free "
              "data of a perfect set-up (`lab.budget`); constants in the note's units, "
              "Freiburg figures in urad (the RMS change of the bearing errors). Origin: "
              "the note's text (note), inferred from its published figures (inferred), or "
              "the lab's assumption (assumed), as core/error_model.py states each. The "
              "total is the same draws at once, superposed in "
              f"{pairings} pairings (each term's draws in an order of its own in each): "
              "the sum in quadrature meets it when the terms act independently and "
              "linearly (two large terms' chance correlation moves it by "
              "~1/sqrt(pairings x draws) of their product). The "
              "stated sigma is the calibration's own (`lab.uncertainty`: spot noise, the "
              "apparatus's Monte Carlo, the placements to first order) and the Freiburg "
              "predictions beside it: computed independently of the budget, so sum / stated "
              "checks one against the other.")
    bias = [[name, m] + [f"{v:+.4f}" for v in nine.printed(e["constants"])]
            for name, entry in b["bias"].items() for m, e in entry.items()
            if m in (method, "analytic", "analytic-global")]
    return out + _md("Error budget: biases (no draws)", ["row", "method", *nine.LABELS],
                     bias, "model and method: the noise-free analysis of a perfect set-up "
                     "with flat mirrors minus its truth; mirror_figure: what the figure adds; "
                     "analytic_d_grid: the successive approximation's D steps.")


def _note_row(label: str, lab: np.ndarray, note: np.ndarray) -> list:
    cells = []
    for a, n in zip(nine.printed(lab), nine.printed(note)):
        cells.append("" if not np.isfinite(n) else f"{a:.4f} ({n:.3f})")
    return [label, *cells]


def closure_lines(job: Job) -> list:
    """This run's figures beside the note's (in brackets)."""
    run = job.main
    fits = run.calibration.fits
    rows = []
    if "analytic" in fits:
        rows.append(_note_row("Table 4 error: analytic sigma", fits["analytic"].sigma,
                              TABLE4_ERROR))
    if "global" in fits:
        rows.append(_note_row("Table 5 error: global sigma", fits["global"].sigma,
                              TABLE5_ERROR))
        note_line = fits["global"].diagnostics.get("rows", {}).get("Error")
        if note_line is not None:  # the note's own estimator (its Table 3's Error row)
            rows.append(_note_row("Table 5 error as the note made it: global |V - H| / 2",
                                  np.asarray(note_line, float), TABLE5_ERROR))
    if {"analytic", "global"} <= set(fits):
        d = np.abs(nine.difference(fits["analytic"].constants(), fits["global"].constants()))
        rows.append(_note_row("Table 6: |analytic - global| (std)", d, TABLE6_STD))
    if job.repeatability and "analytic" in job.repeatability:
        rows.append(_note_row("Table 7: |repeat - first|, analytic (std)",
                              np.abs(job.repeatability["analytic"]), TABLE7_STD))
    out = _md("Closure with the note: this run beside the note's figures (in brackets)",
              ["figure", *nine.LABELS], rows,
              "One run is one draw: Tables 6 and 7 are the note's standard deviations over "
              "8 cameras, beside this run's absolute difference. Their bands over 20 seeds, "
              "and the inferred sizes of the error model, are benchmarks/closure.py's "
              "(README, \"Error model and closure\").") if rows else []
    if run.freiburg and "joint" in fits:
        f4 = run.freiburg["freiburg_4m"].methods["joint"]
        cells = [["4 m sagitta RMS", f"{f4.sagitta_rms_urad:.2f}",
                  f"{FREIBURG_4M['sagitta_rms_urad']:.1f}"],
                 ["4 m absolute RMS", f"{f4.absolute_rms_urad:.2f}",
                  f"{FREIBURG_4M['absolute_rms_urad']:.1f}"]]
        f16 = run.freiburg["freiburg_16m"].methods["joint"]
        for r, rms in f16.station_rms_urad:
            note = min(FREIBURG_16M_BY_RANGE, key=lambda x: abs(x - r))
            cells.append([f"16 m: station at {r:.1f} m, RMS about its mean", f"{rms:.2f}",
                          f"{FREIBURG_16M_BY_RANGE[note]:.1f} at {note:.1f} m"
                          if abs(note - r) < 0.5 else ""])
        out += _md("Closure with the note: Freiburg (joint fit), urad",
                   ["figure", "this run", "note"], cells,
                   "The 16 m test's note figures are the moving sources' RMS error at 4 m "
                   "(EI to EE) and 12 m (EO to EE); the lab's camera sees stations at both.")
    return out
