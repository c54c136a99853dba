"""The few lines `bcam-lab calibrate` prints when it ends: the verdict and what did not
pass, the recommended method's constants with their sigmas (and the truth where the
bench knows it), and where the report is. The report itself stays in its files.

Order of calls: `summary_lines(job, out_dir)` after the job (`lab.job`) has written them.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core import constants as nine

from .report import recommendation
from .results import Job


def summary_lines(job: Job, out_dir: str) -> list[str]:
    """The closing lines; nothing is computed that the report does not hold."""
    run = job.main
    verdict = run.calibration.verdict
    out = [f"verdict: {verdict.summary()}"]
    out += [f"  {c.status} {c.name}: {c.detail}" for c in verdict.checks if c.status != "PASS"]
    method, _ = recommendation(run)
    fits = run.calibration.fits
    shown = method if method in fits else "joint" if "joint" in fits else next(iter(fits), None)
    if shown is not None:
        f = fits[shown]
        why = "recommended" if shown == method else "no method recommended; shown"
        out += [f"{shown} ({why}):", "  " + nine.table_header(label_width=8),
                "  " + nine.table_row("value", f.constants(), label_width=8),
                "  " + nine.table_row("sigma", np.abs(f.sigma), label_width=8)]
        if (run.truth or {}).get("camera"):
            out.append("  " + nine.table_row("truth", nine.from_json(run.truth["camera"]),
                                             label_width=8))
    out.append(f"report: {out_dir}/report.md (and report.html); constants.json, "
               "calibration.txt, images/")
    return out
