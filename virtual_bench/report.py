"""The session's report: Markdown tables like the note's, and PNG figures (matplotlib).

Order of calls: `write_report(session_dir, job)` with the dict of
`calibration_job.run_job` -> report.md and figures/*.png. Figures: a spot image, the
residual vectors per orientation, the Freiburg bearing errors against range, and each
method's constants against the truth with their error bars. It computes nothing new.
"""
from __future__ import annotations

import os

import numpy as np

from .atomic import write_text_atomic

NAMES = ["Px mm", "Py mm", "Pz mm", "tx mrad", "ty mrad", "F mm", "psi mrad", "Dx e-3", "Dy e-3"]
SCALE = np.array([1.0] * 7 + [1e3, 1e3])


def _vec(js: dict) -> np.ndarray:
    return np.array([*js["pivot_mm"], *js["axis_mrad"], js["ccd_to_pivot_mm"],
                     js["ccd_rotation_mrad"], *js["distortion"]]) * SCALE


def constants_table(main: dict) -> str:
    """Each method's constants and sigma (the note's Table 5 layout) beside the truth."""
    rows = ["| | " + " | ".join(NAMES) + " |", "|---" * (len(NAMES) + 1) + "|"]
    if main["truth"].get("camera"):
        rows.append("| truth (exact) | " + " | ".join(f"{v:.4f}" for v in _vec(
            main["truth"]["camera"])) + " |")
    p = main["truth"].get("entrance_pupil_mount_mm")
    if p is not None:
        rows.append("| entrance pupil | " + " | ".join(f"{v:.4f}" for v in p) + " |" + " |" * 6)
    else:
        p = [np.nan] * 3
    exact = main["truth"].get("camera")
    truth = _vec(exact) if exact else np.array([*p, *[np.nan] * 6])
    for m, js in main["methods"].items():
        rows.append(f"| {m} | " + " | ".join(f"{v:.4f}" for v in _vec(js)) + " |")
        rows.append(f"| {m} sigma | " + " | ".join(f"{v:.4f}" for v in _vec(js["sigma"])) + " |")
        z = (_vec(js) - truth) / _vec(js["sigma"])
        if np.all(~np.isfinite(z)):
            continue
        rows.append(f"| {m} (error / sigma) | " + " | ".join(
            "" if not np.isfinite(v) else f"{v:+.2f}" for v in z) + " |")
    return "\n".join(rows)


def _figures(folder: str, job: dict) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    os.makedirs(folder, exist_ok=True)
    out = []
    main = job["main"]
    if job.get("spot_image") is not None:
        fig, ax = plt.subplots(figsize=(4, 3.5))
        ax.imshow(job["spot_image"], cmap="gray")
        ax.set_title("data_near_o000, first source", fontsize=9)
        out.append(_save(fig, folder, "spot_image.png"))
    res = job.get("residuals_um")  # (2, 4, 4, 2)
    if res is not None:
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.4))
        xy = np.asarray(job["spots_um"])
        res = np.nan_to_num(np.asarray(res))
        span = float(np.ptp(xy[..., 0]) + np.ptp(xy[..., 1])) / 2
        gain = 0.15 * span / max(float(np.abs(res).max()), 1e-9)  # arrows ~15 % of the field
        for k, ax in enumerate(axes):
            for r, c, lab in ((0, "C0", "near"), (1, "C3", "far")):
                ax.quiver(xy[r, k, :, 0], xy[r, k, :, 1], res[r, k, :, 0] * gain,
                          res[r, k, :, 1] * gain, color=c, angles="xy", scale_units="xy",
                          scale=1, label=lab)
            ax.set_xlim(xy[:, k, :, 0].min() - 0.3 * span, xy[:, k, :, 0].max() + 0.3 * span)
            ax.set_ylim(xy[:, k, :, 1].max() + 0.3 * span, xy[:, k, :, 1].min() - 0.3 * span)
            ax.set_title(f"{90 * k} deg (residuals x {gain:.0f})", fontsize=9)
            ax.set_xlabel("x um")
        axes[0].set_ylabel("y um")
        axes[0].legend(fontsize=7)
        out.append(_save(fig, folder, "residuals.png"))
    fr = main.get("freiburg")
    if fr:
        fig, ax = plt.subplots(figsize=(5.5, 3.5))
        for k, m in enumerate(main["methods"]):
            r = np.concatenate([fr[n][m]["ranges_m"] for n in fr])
            e = np.concatenate([np.asarray(fr[n][m]["absolute_errors_urad"]) for n in fr])
            ax.plot(r * (1 + 0.01 * (k - 1)), np.hypot(e[:, 0], e[:, 1]), "o", alpha=0.6,
                    label=m)
        ax.set_xlabel("source range (m), Freiburg setups")
        ax.set_ylabel("|absolute bearing error| (urad)")
        ax.set_xscale("log")
        ax.legend(fontsize=8)
        out.append(_save(fig, folder, "bearing_errors.png"))
    exact, pupil = main["truth"].get("camera"), main["truth"].get("entrance_pupil_mount_mm")
    truth = _vec(exact) if exact else np.array([*(pupil or [np.nan] * 3), *[np.nan] * 6])
    fig, axes = plt.subplots(1, 9, figsize=(14, 3))
    for i, ax in enumerate(axes):
        for j, (m, js) in enumerate(main["methods"].items()):
            ax.errorbar([j], [_vec(js)[i]], yerr=[_vec(js["sigma"])[i]], fmt="o")
        if np.isfinite(truth[i]):  # the exact constant, or the entrance pupil for a pivot
            ax.axhline(truth[i], color="k", lw=0.8)
        ax.set_xticks(range(len(main["methods"])), list(main["methods"]), rotation=60)
        ax.set_title(NAMES[i], fontsize=8)
    out.append(_save(fig, folder, "constants.png"))
    return out


def _save(fig, folder, name) -> str:
    import matplotlib.pyplot as plt
    path = os.path.join(folder, name)
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=100)
    plt.close(fig)
    os.replace(path + ".tmp.png", path)
    return name


def write_report(session_dir: str, job: dict) -> str:
    """report.md (and figures/) in session_dir; returns the report's path."""
    figs = _figures(os.path.join(session_dir, "figures"), job)
    main = job["main"]
    kind = job.get("kind", "simulated")
    title = "Virtual calibration" if kind == "simulated" else f"Calibration ({kind} camera)"
    lines = [f"# {title} of {job['camera_id']} (seed {job['seed']})", "",
             f"Bench: {job['bench_name']}. Images: {main['images_taken']} taken in this run "
             f"(the rest resumed). Rotation bias from the granite bar: "
             f"{main['rotation_bias_mrad']:.3f} mrad. Magnifications: "
             f"{main['magnifications']['m_x_um_per_mm']:.4f} and "
             f"{main['magnifications']['m_y_um_per_mm']:.4f} um/mm.", "",
             "## Constants (the note's Table 5), truth beside them", "",
             "The truth: the exact constants for ideal optics; for a real lens the pivot's "
             "truth is the entrance pupil, found from the geometry (the other constants of a "
             "real lens have no exact value). Sigma: each solver's stated uncertainty.", "",
             constants_table(main), ""]
    truth_xy = main["truth"].get("sources_xy_true_mm")
    if truth_xy is not None:
        m = np.asarray(main["block_xy_mm"])
        t = np.asarray(truth_xy)
        m, t = m - m.mean(axis=0), t - t.mean(axis=0)
        lines += ["## Source block calibration (the note's Table 1): positions about their "
                  "centroid, mm", "", "| source | measured x | measured y | true x | true y |",
                  "|---|---|---|---|---|"]
        lines += [f"| {i + 1} | {a[0]:.4f} | {a[1]:.4f} | {b[0]:.4f} | {b[1]:.4f} |"
                  for i, (a, b) in enumerate(zip(m, t))]
        lines.append("")
    for key, title3 in (("table3", "The global fit per orientation (the note's Table 3)"),
                        ("table6", "Analytic minus global (the note's Table 6)")):
        if job.get("tables", {}).get(key):
            lines += [f"## {title3}", "", "```", job["tables"][key], "```", ""]
    lines += _freiburg_lines(main, job) + _budget_lines(job) + _repeat_lines(job)
    lines += ["## Time per stage (s)", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in job["timings_s"].items()]
    lines += ["", "## Figures", ""] + [f"![{f}](figures/{f})" for f in figs]
    path = os.path.join(session_dir, "report.md")
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def _md_table(title: str, header: list, rows: list, note: str = "") -> list:
    """A Markdown section: title, an optional sentence, a table of rows (lists of cells)."""
    out = [f"## {title}", ""] + ([note, ""] if note else [])
    out += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def _freiburg_lines(main: dict, job: dict) -> list:
    if not main.get("freiburg"):
        return []
    note = {"freiburg_4m": "note: 7.2, 42", "freiburg_16m": "note: 2-6"}
    rows = [[f"{name} ({note[name]})", m, f"{d[m]['sagitta_rms_urad']:.2f}",
             f"{d[m]['absolute_rms_urad']:.2f}",
             f"{d['predicted_joint']['sagitta_rms_urad']:.2f}",
             f"{d['predicted_joint']['absolute_rms_urad']:.2f}"]
            for name, d in main["freiburg"].items() for m in job["methods"]]
    return _md_table("Freiburg tests (note 5.2): RMS errors, urad",
                     ["setup", "method", "sagitta", "absolute", "predicted sagitta",
                      "predicted absolute"], rows,
                     "Predicted: from the joint fit's covariance (scaled by its residuals) "
                     "and the spot noise, to first order.")


def _budget_lines(job: dict) -> list:
    if not job.get("budget"):
        return []
    rows = [[name] + [f"{b[s][k]:.2f}" for s in ("freiburg_4m", "freiburg_16m")
                      for k in ("sagitta_rms_urad", "absolute_rms_urad")]
            for name, b in job["budget"].items()]
    return _md_table("Error budget: each error source alone (joint fit), urad",
                     ["error source", "4 m sagitta", "4 m absolute", "16 m sagitta",
                      "16 m absolute"], rows)


def _repeat_lines(job: dict) -> list:
    if not job.get("repeatability"):
        return []
    rows = [[m] + [f"{v:.4f}" for v in d] for m, d in job["repeatability"].items()]
    return _md_table("Repeatability (the note's Table 7): second calibration minus first",
                     ["method"] + NAMES, rows)
