"""The report's figures (matplotlib, PNG): a spot image, the residuals per orientation, the
bearing errors against range, each method's constants against the truth.

Order of calls: `draw_figures(folder, job, spot_image=...)` -> the file names it wrote in
folder. It draws what the job holds and computes nothing new.
"""
from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure  # the object API: no pyplot state, no display

from virtual_bench.core import constants as nine

from .results import Job


def _figure(figsize, ncols: int = 1):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(1, ncols)


def truth_vector(truth: dict) -> np.ndarray:
    """(9,) printed truth: the camera's true constants (`scenes.truth`, every virtual
    bench), or for an older session without them the entrance pupil for the pivot and
    NaN for the rest, or all NaN (a real camera)."""
    if truth.get("camera"):
        return nine.printed(nine.from_json(truth["camera"], where="truth"))
    pupil = truth.get("entrance_pupil_mount_mm") or [np.nan] * 3
    return np.array([*pupil, *[np.nan] * 6])


def _save(fig, folder: str, name: str) -> str:
    path = os.path.join(folder, name)
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=100)
    os.replace(path + ".tmp.png", path)
    return name


def _spot(folder, image) -> str:
    fig, ax = _figure((4, 3.5))
    ax.imshow(image, cmap="gray")
    ax.set_title("data_near_o000, first source", fontsize=9)
    return _save(fig, folder, "spot_image.png")


def _residuals(folder, xy, res) -> str:
    """Residual arrows (2, 4, 4, 2) um at the spots xy (2, 4, 4, 2) um, per orientation."""
    fig, axes = _figure((12, 3.4), 4)
    res = np.nan_to_num(res)
    span = float(np.nanmax(xy[..., 0]) - np.nanmin(xy[..., 0])
                 + np.nanmax(xy[..., 1]) - np.nanmin(xy[..., 1])) / 2  # a spot left out: NaN
    gain = 0.15 * span / max(float(np.abs(res).max()), 1e-9)  # arrows ~15 % of the field
    for k, ax in enumerate(axes):
        for r, c, lab in ((0, "C0", "near"), (1, "C3", "far")):
            ax.quiver(xy[r, k, :, 0], xy[r, k, :, 1], res[r, k, :, 0] * gain,
                      res[r, k, :, 1] * gain, color=c, angles="xy", scale_units="xy",
                      scale=1, label=lab)
        ax.set_xlim(np.nanmin(xy[:, k, :, 0]) - 0.3 * span, np.nanmax(xy[:, k, :, 0]) + 0.3 * span)
        ax.set_ylim(np.nanmax(xy[:, k, :, 1]) + 0.3 * span, np.nanmin(xy[:, k, :, 1]) - 0.3 * span)
        ax.set_title(f"{90 * k} deg (residuals x {gain:.0f})", fontsize=9)
        ax.set_xlabel("x um")
    axes[0].set_ylabel("y um")
    axes[0].legend(fontsize=7)
    return _save(fig, folder, "residuals.png")


def _bearings(folder, freiburg, methods) -> str:
    fig, ax = _figure((5.5, 3.5))
    for k, m in enumerate(methods):
        r = np.concatenate([t.methods[m].ranges_m for t in freiburg.values()])
        e = np.concatenate([np.asarray(t.methods[m].absolute_errors_urad)
                            for t in freiburg.values()])
        ax.plot(r * (1 + 0.01 * (k - 1)), np.hypot(e[:, 0], e[:, 1]), "o", alpha=0.6, label=m)
    ax.set_xlabel("source range (m), Freiburg setups")
    ax.set_ylabel("|absolute bearing error| (urad)")
    ax.set_xscale("log")
    ax.legend(fontsize=8)
    return _save(fig, folder, "bearing_errors.png")


def _constants(folder, fits, truth) -> str:
    fig, axes = _figure((14, 3), 9)
    for i, ax in enumerate(axes):
        for j, f in enumerate(fits.values()):
            ax.errorbar([j], [nine.printed(f.constants())[i]], yerr=[nine.printed(f.sigma)[i]],
                        fmt="o")
        if np.isfinite(truth[i]):  # the exact constant, or the entrance pupil for a pivot
            ax.axhline(truth[i], color="k", lw=0.8)
        ax.set_xticks(range(len(fits)), list(fits), rotation=60)
        ax.set_title(nine.LABELS[i], fontsize=8)
    return _save(fig, folder, "constants.png")


def draw_figures(folder: str, job: Job, *, spot_image: np.ndarray | None = None) -> list[str]:
    """Every figure of the job in folder; returns their file names."""
    os.makedirs(folder, exist_ok=True)
    cal = job.main.calibration
    out = [] if spot_image is None else [_spot(folder, spot_image)]
    out.append(_residuals(folder, cal.measurements.spots_um, cal.fits["joint"].residuals_um))
    if job.main.freiburg:
        out.append(_bearings(folder, job.main.freiburg, list(cal.fits)))
    out.append(_constants(folder, cal.fits, truth_vector(job.main.truth)))
    return out
