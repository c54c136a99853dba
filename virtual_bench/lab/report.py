"""The session's report: Markdown tables like the note's, with the figures of `lab.figures`.

Order of calls: `write_report(session_dir, job)` with a `results.Job` (as `load_job` reads
it from the folder: the report is always drawn from the folder alone, so `bcam-lab report
SESSION` redraws the same report) -> report.md and figures/*.png. It computes nothing new
beyond the tables' differences and ratios.
"""
from __future__ import annotations

import os

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_text_atomic

from .figures import draw_figures, truth_vector
from .fit import compare_table, result_table
from .results import CalibrationRun, Job
from .session import Session, SessionError

#: The image of the spot figure: the first source of the 0-degree near-range data.
SPOT_SHOT = "data_near_o000_s"


def _cells(v) -> str:
    return " | ".join(f"{x:.4f}" for x in v)


def constants_table(run: CalibrationRun) -> str:
    """Each method's constants and sigma (the note's Table 5 layout) beside the truth,
    with fit minus truth and its ratio to sigma for all nine constants."""
    rows = ["| | " + " | ".join(nine.LABELS) + " |", "|---" * (len(nine.LABELS) + 1) + "|"]
    truth = truth_vector(run.truth)
    routes = run.truth.get("constants_truth") or {}
    if run.truth.get("camera"):
        rows.append(f"| truth (local fit of the exact map) | {_cells(truth)} |")
        if routes.get("first_order"):
            first = nine.printed(nine.from_json(routes["first_order"], where="first_order"))
            rows.append(f"| truth (first-order theory) | {_cells(first)} |")
    elif run.truth.get("entrance_pupil_mount_mm") is not None:
        rows.append(f"| entrance pupil | {_cells(truth[:3])} |" + " |" * 6)
    for m, f in run.calibration.fits.items():
        v, s = nine.printed(f.constants()), nine.printed(f.sigma)
        rows.append(f"| {m} | {_cells(v)} |")
        rows.append(f"| {m} sigma | {_cells(s)} |")
        if np.all(~np.isfinite(truth)):
            continue
        raw = truth / nine.PRINT_SCALE  # the truth in the lab's units
        d = nine.printed(nine.difference(f.constants(), raw) if np.all(np.isfinite(raw))
                         else f.constants() - raw)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = d / s
        rows.append(f"| {m} minus truth | " + " | ".join(
            "" if not np.isfinite(x) else f"{x:+.4f}" for x in d) + " |")
        rows.append(f"| {m} (minus truth) / sigma | " + " | ".join(
            "" if not np.isfinite(x) else f"{x:+.2f}" for x in z) + " |")
    return "\n".join(rows)


def truth_lines(run: CalibrationRun) -> list:
    """What the truth is and how far its two routes agree (a paragraph), if it has them."""
    t = run.truth.get("constants_truth")
    if not t:
        return []
    return [f"The truth's camera is the nine-constant model fitted to the float64 tracer's "
            f"light centroids of point sources on a {t['grid']} x {t['grid']} grid over the "
            f"calibration's field at each range ({', '.join(f'{r:.0f}' for r in t['ranges_mm'])}"
            f" mm); what the model cannot hold there, the bench's model error, is "
            f"{t['model_error_rms_um']:.4f} um RMS ({t['model_error_max_um']:.4f} um at most). "
            f"First-order theory (the lens and the filter as phase screens, each mirror's "
            f"figure to first order in the reflection law, cascaded through the fold) gives "
            f"images {t['routes_rms_um']:.4f} um RMS from it over that field.", ""]


def _md_table(title: str, header: list, rows: list, note: str = "") -> list:
    """A Markdown section: title, an optional sentence, a table of rows (lists of cells)."""
    out = [f"## {title}", ""] + ([note, ""] if note else [])
    out += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def _block_lines(run: CalibrationRun) -> list:
    truth_xy = run.truth.get("sources_xy_true_mm")
    if truth_xy is None:
        return []
    m, t = np.asarray(run.calibration.block_xy_mm), np.asarray(truth_xy)
    m, t = m - m.mean(axis=0), t - t.mean(axis=0)
    rows = [[i + 1, f"{a[0]:.4f}", f"{a[1]:.4f}", f"{b[0]:.4f}", f"{b[1]:.4f}"]
            for i, (a, b) in enumerate(zip(m, t))]
    return _md_table("Source block calibration (the note's Table 1): positions about their "
                     "centroid, mm", ["source", "measured x", "measured y", "true x", "true y"],
                     rows)


def _note_tables(run: CalibrationRun) -> list:
    fits = run.calibration.fits
    out = []
    for title, table in (("The global fit per orientation (the note's Table 3)",
                          result_table(fits["global"])),
                         ("Analytic minus global (the note's Table 6)",
                          compare_table(fits["analytic"], fits["global"]))):
        out += [f"## {title}", "", "```", table, "```", ""]
    return out


def _freiburg_lines(run: CalibrationRun) -> list:
    if not run.freiburg:
        return []
    note = {"freiburg_4m": "note: 7.2, 42", "freiburg_16m": "note: 2-6"}
    rows = [[f"{name} ({note[name]})", m, f"{t.methods[m].sagitta_rms_urad:.2f}",
             f"{t.methods[m].absolute_rms_urad:.2f}",
             f"{t.predicted_joint.sagitta_rms_urad:.2f}",
             f"{t.predicted_joint.absolute_rms_urad:.2f}"]
            for name, t in run.freiburg.items() for m in run.calibration.fits]
    return _md_table("Freiburg tests (note 5.2): RMS errors, urad",
                     ["setup", "method", "sagitta", "absolute", "predicted sagitta",
                      "predicted absolute"], rows,
                     "Predicted: from the joint fit's covariance (scaled by its residuals) "
                     "and the spot noise, to first order.")


def _budget_lines(job: Job) -> list:
    if not job.budget:
        return []
    rows = [[name] + [f"{b[s][k]:.2f}" for s in ("freiburg_4m", "freiburg_16m")
                      for k in ("sagitta_rms_urad", "absolute_rms_urad")]
            for name, b in job.budget.items()]
    return _md_table("Error budget: each error source alone (joint fit), urad",
                     ["error source", "4 m sagitta", "4 m absolute", "16 m sagitta",
                      "16 m absolute"], rows)


def _repeat_lines(job: Job) -> list:
    if not job.repeatability:
        return []
    rows = [[m] + [f"{v:.4f}" for v in nine.printed(d)] for m, d in job.repeatability.items()]
    return _md_table("Repeatability (the note's Table 7): second calibration minus first",
                     ["method", *nine.LABELS], rows)


def spot_image(session_dir: str, run: CalibrationRun) -> np.ndarray | None:
    """The analysis area of the spot figure's image, read from the session (None when the
    session has no such image)."""
    shot = next((s for s in run.calibration.plan if s.name.startswith(SPOT_SHOT)), None)
    if shot is None:
        return None
    try:
        img, _ = Session(session_dir).load(shot.name)
    except SessionError:
        return None
    return img.roi


def write_report(session_dir: str, job: Job) -> str:
    """report.md (and figures/) in session_dir; returns the report's path."""
    run, cal = job.main, job.main.calibration
    figs = draw_figures(os.path.join(session_dir, "figures"), job,
                        spot_image=spot_image(session_dir, run))
    title = ("Virtual calibration" if job.kind == "simulated"
             else f"Calibration ({job.kind} camera)")
    lines = [f"# {title} of {job.camera_id} (seed {job.seed})", "",
             f"Bench: {job.bench_name}. Images: {cal.taken} taken in this run "
             f"(the rest resumed). Rotation bias from the granite bar: "
             f"{cal.rotation_bias_mrad:.3f} mrad. Magnifications: "
             f"{cal.magnifications.m_x_um_per_mm:.4f} and "
             f"{cal.magnifications.m_y_um_per_mm:.4f} um/mm.", "",
             "## Constants (the note's Table 5), truth beside them", "",
             *truth_lines(run),
             "Sigma: each solver's stated uncertainty. Minus truth: D is compared up to its "
             "sign (D and -D are the same distortion).", "",
             constants_table(run), ""]
    lines += _block_lines(run) + _note_tables(run)
    lines += _freiburg_lines(run) + _budget_lines(job) + _repeat_lines(job)
    lines += ["## Time per stage (s)", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in job.timings_s.items()]
    lines += ["", "## Figures", ""] + [f"![{f}](figures/{f})" for f in figs]
    path = os.path.join(session_dir, "report.md")
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path
