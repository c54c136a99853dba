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

from .accuracy import bearing_uncertainty
from .figures import draw_figures, truth_vector
from .report_html import write_html
from .fit import compare_table, result_table
from .report_budget import budget_lines, closure_lines, md_row
from .results import PASS, CalibrationRun, Job
from .session import Session, SessionError
from .note_figures import TABLE6_STD, TABLE7_STD
from .verdict import LIMITS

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
    out += [md_row(header), "|---" * len(header) + "|"]
    out += [md_row(r) for r in rows]
    return out + [""]


def _verdict_lines(run: CalibrationRun) -> list:
    v = run.calibration.verdict
    if v is None:
        return []
    rows = [[c.status, c.name, "" if c.value is None else f"{c.value:.3g}", c.limit, c.detail]
            for c in v.checks]
    out = _md_table(f"Verdict: {v.summary()}", ["", "check", "value", "limit", "detail"], rows,
                    "Each check with its limit; a FAIL makes `bcam-lab calibrate --strict` "
                    "exit with code 3.")
    return out + ["Where the limits come from: " + "; ".join(
        f"{k.replace('_', ' ')}: {why}" for k, (_, _, why) in LIMITS.items()) + ".", ""]


def recommendation(run: CalibrationRun) -> tuple[str | None, str]:
    """(method, why): the method whose covariance predicts the smallest absolute bearing
    error at 4.4 m (the calibration's own share, no spot noise), among those whose
    residuals and constants pass their checks."""
    v, fits = run.calibration.verdict, run.calibration.fits
    failing = {c.name.split()[-1] for c in (v.checks if v else []) if c.status != PASS
               and c.name.split()[0] in ("residuals", "nominal")}
    figures = {m: bearing_uncertainty(f.camera, f.covariance).absolute_rms_urad
               for m, f in fits.items() if f.covariance is not None}
    text = ", ".join(f"{m} {u:.2f}" for m, u in figures.items())
    ok = {m: u for m, u in figures.items() if m not in failing}
    if not ok:
        return None, (f"no method passes its residual and range checks (predicted absolute "
                      f"bearing rms at 4.4 m, urad: {text})")
    best = min(ok, key=ok.get)
    return best, (f"{best}: its covariance predicts the smallest absolute bearing error at "
                  f"4.4 m from the calibration alone (urad, rms per axis: {text}), and its "
                  "residuals are explained by the error model")


def _quality_lines(run: CalibrationRun) -> list:
    rows = []
    for m, f in run.calibration.fits.items():
        d = f.diagnostics
        exp, ratio = d.get("residual_rms_expected_um"), d.get("residual_ratio")
        rows.append([m, f"{f.rms_residual_um:.3f}", "" if exp is None else f"{exp:.3f}",
                     "" if ratio is None else f"{ratio:.2f}",
                     len(f.rejected_spots) if m == "joint" else ""])
    out = _md_table("Fit quality: residuals against what the error model explains",
                    ["method", "rms residual (um)", "explained (um)", "ratio",
                     "rejected spots"], rows,
                    "RMS per coordinate over the used spots. Explained: what the measured spot "
                    "noise and the apparatus's stated errors leave in the residuals, to first "
                    "order (the joint fit's residual Jacobian).")
    j = run.calibration.fits.get("joint")
    if j is not None:
        out += [f"Joint fit: rejected spots: {', '.join(j.rejected_spots) or 'none'}."]
        if j.observability:
            out += [f"Observability: condition number {j.observability['condition_number']:.3g};"
                    " weakest combinations: " + "; ".join(
                        w["combination"] for w in j.observability["weakest"]) + "."]
        out.append("")
    noise = run.calibration.spot_noise
    if noise is not None:
        s = noise.sigma_um
        out += [f"Spot noise, measured on the images ({noise.source}): near {s[0, 0]:.3f} "
                f"(x) {s[0, 1]:.3f} (y) um, far {s[1, 0]:.3f} (x) {s[1, 1]:.3f} (y) um."]
        if noise.pattern_um is not None:
            p = noise.pattern_um
            out += [f"Of it, the camera's fixed pattern (its stated pixel response spread, "
                    f"the same in every exposure): near {p[0, 0]:.3f} (x) {p[0, 1]:.3f} (y) um, "
                    f"far {p[1, 0]:.3f} (x) {p[1, 1]:.3f} (y) um; spots of different "
                    "orientations fall on the same pixels, and the covariances carry these "
                    "correlations."]
        out.append("")
    rows = [[f"{m} ({part})", *[f"{x:.4f}" for x in nine.printed(f.diagnostics[key])]]
            for m, f in run.calibration.fits.items()
            for part, key in (("spot noise", "sigma_spot_noise"), ("apparatus", "sigma_apparatus"),
                              ("placements", "sigma_placement"),
                              ("fixed pattern, its whole share", "sigma_fixed_pattern"))
            if key in f.diagnostics]
    if rows:
        out += _md_table("Each method's sigma, by source", ["method", *nine.LABELS], rows,
                         "The fixed pattern's row is its whole share; the covariance adds "
                         "only its correlations between spots, as the spot noise row holds "
                         "each spot's own share." if any(
                             "sigma_fixed_pattern" in f.diagnostics
                             for f in run.calibration.fits.values()) else "")
    return out


def _bias_lines(run: CalibrationRun) -> list:
    """The biases the lab states and does not correct: the apparatus draws' mean shift
    and D's fold's bias of F (`solvers.fold`)."""
    rows = []
    for m, f in run.calibration.fits.items():
        d = f.diagnostics
        if "apparatus_bias" in d:
            rows.append([f"{m} (apparatus draws' mean shift)",
                         *[f"{x:+.4f}" for x in nine.printed(d["apparatus_bias"])]])
        if "fold_bias" in d:
            fb = d["fold_bias"]
            rows.append([f"{m} (D's fold: F were D 0 / at the fitted D)", "", "", "", "", "",
                         f"{fb['F_mm_at_zero_D']:+.4f} / {fb['F_mm_at_fitted_D']:+.4f}",
                         "", "", ""])
    if not rows:
        return []
    return _md_table("Stated biases, not corrected", ["bias", *nine.LABELS], rows,
                     "The apparatus rows: the mean change of a method's constants over its "
                     "refits with drawn apparatus (its bias under the apparatus's stated "
                     "errors). D's fold: the fits are linear in G = F (1 + |D|/2) and "
                     "g = F |D|/2 (cos 2phi, sin 2phi), and F = G - |g| inherits the fold of "
                     "|g|, which the noise biases up where the true D is not large against its "
                     "sigma: F is biased down by the first figure were the true D 0, by the "
                     "second were it the fitted D, by nothing for a D far beyond its sigma. "
                     "Neither is corrected (the true apparatus and D are unknown).")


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
    if "global" in fits:
        out += ["## The global fit per orientation (the note's Table 3)", "", "```",
                result_table(fits["global"]), "```", ""]
    if {"analytic", "global"} <= set(fits):
        out += ["## Analytic minus global (the note's Table 6)", "", "```",
                compare_table(fits["analytic"], fits["global"]) + "\n"
                + nine.table_row("note std", TABLE6_STD), "```", "",
                "note std: the note's Table 6 standard deviation over 8 cameras.", ""]
    return out


def _left_out_lines(run: CalibrationRun) -> list:
    """The spots left out of every fit, the methods refused, and the field's camera."""
    cal = run.calibration
    out = ["## Spots left out, methods refused, the field's camera string", "",
           f"Analysis threshold: `{cal.threshold}`. Spots left out of every fit (they touch "
           "the driver's analysis bounds, so their centroids are biased): "
           + (", ".join(f"{k} ({v})" for k, v in cal.excluded_spots.items()) or "none") + ".",
           ""]
    out += [f"- {m}: refused: {why}" for m, why in cal.refused.items()]
    if "field" in cal.fits:
        f = cal.fits["field"]
        out += ["", "The camera string for the field's software is the seven-constant fit "
                "(`field`: D fixed at 0, the field's model) of the same data, rms residual "
                f"{f.rms_residual_um:.3f} um: `{f.camera.with_(id=run.device_id).to_string()}`. "
                "The nine-constant results have no camera string: the field drops D.", ""]
    return out


def _freiburg_lines(run: CalibrationRun) -> list:
    if not run.freiburg:
        return []
    note = {"freiburg_4m": "note: 7.2, 42", "freiburg_16m": "note: 2-6"}
    rows = [[f"{name} ({note[name]})", m, f"{t.methods[m].sagitta_rms_urad:.2f}",
             f"{t.methods[m].absolute_rms_urad:.2f}",
             f"{t.predicted[m].sagitta_rms_urad:.2f}",
             f"{t.predicted[m].absolute_rms_urad:.2f}"]
            for name, t in run.freiburg.items() for m in run.calibration.fits]
    return _md_table("Freiburg tests (note 5.2): RMS errors, urad",
                     ["setup", "method", "sagitta", "absolute", "predicted sagitta",
                      "predicted absolute"], rows,
                     "RMS per axis over every sagitta or bearing of the setup (both image axes "
                     "pooled). Predicted: from each method's covariance (spot noise and "
                     "apparatus) and the far range's measured spot noise, to first order. The "
                     "note's figures are in the setup column.")


def _repeat_lines(job: Job) -> list:
    if not job.repeatability:
        return []
    rows = [[m] + [f"{v:.4f}" for v in nine.printed(d)] for m, d in job.repeatability.items()]
    rows.append(["note std"] + [f"{v:.4f}" for v in nine.printed(TABLE7_STD)])
    return _md_table("Repeatability (the note's Table 7): second calibration minus first",
                     ["method", *nine.LABELS], rows,
                     "note std: the note's Table 7 standard deviation of the difference over "
                     "8 cameras (analytic method).")


def spot_figure(session_dir: str, run: CalibrationRun) -> dict | None:
    """What the spot figure draws (`figures._spot`): the image of the first data shot at
    near range, 0 degrees, read from the session, with its measured spot (None when the
    session has no such image or it has no spot)."""
    shot = next((s for s in run.calibration.plan if s.name.startswith(SPOT_SHOT)), None)
    if shot is None:
        return None
    try:
        img, meta = Session(session_dir).load(shot.name)
    except SessionError:
        return None
    spot = (meta.get("spot") or {}) if isinstance(meta, dict) else {}
    xy = run.calibration.spots.get(shot.name, (np.nan, np.nan))
    if not np.all(np.isfinite(xy)):
        return None
    return {"pixels": img.pixels, "pitch_um": img.pitch_um, "x_um": float(xy[0]),
            "y_um": float(xy[1]), "name": shot.name, "peak": spot.get("peak"),
            "num_pixels": spot.get("num_pixels")}


def _images_in(session_dir: str) -> int:
    """How many images the session holds (their sidecars)."""
    folder = os.path.join(session_dir, "images")
    return sum(n.endswith(".json") and not n.startswith(".") for n in os.listdir(folder)) \
        if os.path.isdir(folder) else 0


def write_report(session_dir: str, job: Job) -> str:
    """report.md (and figures/) in session_dir; returns the report's path."""
    run, cal = job.main, job.main.calibration
    figs = draw_figures(os.path.join(session_dir, "figures"), job,
                        spot=spot_figure(session_dir, run), method=recommendation(run)[0])
    title = ("Virtual calibration" if job.kind == "simulated"
             else f"Calibration ({job.kind} camera)")
    lines = [f"# {title} of {job.camera_id} (seed {job.seed})", "",
             f"Bench: {job.bench_name}. Images: {_images_in(session_dir)} in the session, "
             f"{'?' if job.images_taken is None else job.images_taken} taken by the run that "
             f"wrote this report (the rest resumed). Rotation bias from the granite bar: "
             f"{cal.rotation_bias_mrad:.3f} mrad. " + (
                 "Block positions given (no block calibration)." if cal.magnifications is None
                 else f"Magnifications: {cal.magnifications.m_x_um_per_mm:.4f} and "
                 f"{cal.magnifications.m_y_um_per_mm:.4f} um/mm."), ""]
    lines += _verdict_lines(run)
    lines += ["## Recommended method", "", recommendation(run)[1] + ".", "",
              "## Constants (the note's Table 5), truth beside them", "",
              *truth_lines(run),
              "Sigma: each method's covariance from the spot noise measured on the images and "
              "the apparatus's stated errors, to first order; never scaled by the residuals. "
              "Minus truth: D is compared up to its sign (D and -D are the same "
              "distortion).", "",
             constants_table(run), ""]
    lines += _quality_lines(run) + _bias_lines(run) + _left_out_lines(run) \
        + _block_lines(run) + _note_tables(run)
    lines += _freiburg_lines(run) + budget_lines(job) + _repeat_lines(job) \
        + closure_lines(job)
    lines += ["## Time per stage (s)", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in job.timings_s.items()]
    lines += ["", "## Figures", ""] + [f"![{f}](figures/{f})" for f in figs]
    path = os.path.join(session_dir, "report.md")
    text = "\n".join(lines) + "\n"
    write_text_atomic(path, text)
    write_html(session_dir, text, title=lines[0].lstrip("# "))
    return path
