"""The report's figures (matplotlib, PNG): the spot image in um with its centroid, the
residuals per orientation with a scale and their RMS, the Freiburg bearing errors per
setup, each method's constants against the truth in units of its sigma, and a map of the
bearing uncertainty over the CCD from the covariance.

Order of calls: `draw_figures(folder, job, spot=..., method=...)` -> the file names it
wrote in folder. It draws what the job holds; the bearing map is the only figure that
computes (the covariance carried through the camera model); nothing is fitted.
"""
from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure  # the object API: no pyplot state, no display

from virtual_bench.core import constants as nine
from virtual_bench.core.camera import Camera

from .results import Job

SPOT_HALF_PX = 14  # the spot figure's half width, pixels
MAP_RANGE_MM = 4400.0  # the bearing map's source range: the Freiburg 4.4 m setup's


def _figure(figsize, ncols: int = 1, **kw):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(1, ncols, **kw)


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
    fig.savefig(path + ".tmp.png", dpi=100, metadata={"Software": None})
    os.replace(path + ".tmp.png", path)
    return name


def _round_length(x: float) -> float:
    """A 1-2-5 length near x (> 0) for a scale arrow."""
    e = 10.0 ** np.floor(np.log10(x))
    return float(min((1, 2, 5, 10), key=lambda m: abs(m * e - x)) * e)


def _spot(folder: str, spot: dict) -> str:
    """The pixels around the found spot, on um axes, its centroid marked. spot: pixels
    (rows, columns) of the whole image, pitch_um, x_um, y_um, name, peak, num_pixels."""
    pix, pitch = np.asarray(spot["pixels"], float), float(spot["pitch_um"])
    ci, cj = int(spot["x_um"] // pitch), int(spot["y_um"] // pitch)
    i0, i1 = max(ci - SPOT_HALF_PX, 0), min(ci + SPOT_HALF_PX + 1, pix.shape[1])
    j0, j1 = max(cj - SPOT_HALF_PX, 1), min(cj + SPOT_HALF_PX + 1, pix.shape[0])
    fig, ax = _figure((4.6, 3.8))
    im = ax.imshow(pix[j0:j1, i0:i1], cmap="gray", interpolation="nearest",
                   extent=(i0 * pitch, i1 * pitch, j1 * pitch, j0 * pitch))
    ax.plot([spot["x_um"]], [spot["y_um"]], "r+", ms=14, mew=1.5, label="centroid")
    fig.colorbar(im, ax=ax, label="counts")
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    extra = "" if spot.get("peak") is None else \
        f"\npeak {spot['peak']:.0f}, {spot.get('num_pixels', 0)} pixels"
    ax.set_title(f"{spot['name']}: ({spot['x_um']:.2f}, {spot['y_um']:.2f}) um{extra}",
                 fontsize=8)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, folder, "spot_image.png")


def _residuals(folder: str, xy: np.ndarray, res: np.ndarray, method: str) -> str:
    """Residual arrows (2, 4, 4, 2) um at the spots xy (2, 4, 4, 2) um, per orientation,
    one scale for all four, with a scale arrow and each orientation's RMS."""
    fig, axes = _figure((12, 3.6), 4)
    span = float(np.nanmax(xy[..., 0]) - np.nanmin(xy[..., 0])
                 + np.nanmax(xy[..., 1]) - np.nanmin(xy[..., 1])) / 2
    big = float(np.nanmax(np.abs(res))) if np.isfinite(res).any() else 1.0
    key = _round_length(max(big, 1e-6))
    gain = 0.15 * span / max(big, 1e-9)  # the largest arrow ~15 % of the field
    for k, ax in enumerate(axes):
        for r, c, lab in ((0, "C0", "near"), (1, "C3", "far")):
            q = ax.quiver(xy[r, k, :, 0], xy[r, k, :, 1], res[r, k, :, 0] * gain,
                          res[r, k, :, 1] * gain, color=c, angles="xy", scale_units="xy",
                          scale=1, label=lab)
        ax.quiverkey(q, 0.75, 0.06, key * gain, f"{key:g} um", labelpos="W", color="k",
                     fontproperties={"size": 7})
        rms = float(np.sqrt(np.nanmean(res[:, k] ** 2)))
        ax.set_xlim(np.nanmin(xy[:, k, :, 0]) - 0.3 * span, np.nanmax(xy[:, k, :, 0]) + 0.3 * span)
        ax.set_ylim(np.nanmax(xy[:, k, :, 1]) + 0.3 * span, np.nanmin(xy[:, k, :, 1]) - 0.3 * span)
        ax.set_title(f"{90 * k} deg: rms {rms:.3f} um per coordinate", fontsize=8)
        ax.set_xlabel("x (um)")
    axes[0].set_ylabel("y (um)")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{method} fit's residuals (arrows x {gain:.0f})", fontsize=9)
    return _save(fig, folder, "residuals.png")


def _bearings(folder: str, freiburg: dict, methods: list) -> str:
    """Each setup's absolute bearing error per source against its range, linear axes."""
    fig, axes = _figure((11, 3.6), len(freiburg), squeeze=False)
    for ax, (name, test) in zip(axes[0], freiburg.items()):
        for k, m in enumerate(methods):
            e = test.methods.get(m)
            if e is None:
                continue
            r = np.asarray(e.ranges_m, float)
            err = np.asarray(e.absolute_errors_urad, float)
            ax.plot(r + 0.02 * (k - 1) * max(np.ptp(r), 1.0), np.hypot(err[:, 0], err[:, 1]),
                    "o", alpha=0.6, ms=4,
                    label=f"{m}: rms {e.absolute_rms_urad:.1f}, sagitta {e.sagitta_rms_urad:.1f}")
        ax.set_xlabel("source range (m)")
        ax.set_ylabel("|absolute bearing error| (urad)")
        ax.set_ylim(bottom=0)
        ax.set_title(name.replace("_", " "), fontsize=9)
        ax.legend(fontsize=6)
    return _save(fig, folder, "bearing_errors.png")


def _constants(folder: str, fits: dict, truth: np.ndarray, reference: str) -> str:
    """(fit - truth) / sigma of every method and constant on one axis; without a truth
    (a real camera) each method against the reference method, in its own sigma."""
    has_truth = bool(np.isfinite(truth[:7]).all())
    ref = truth / nine.PRINT_SCALE if has_truth else fits[reference].constants()
    fig, ax = _figure((9, 3.6))
    for j, (m, f) in enumerate(fits.items()):
        d, s = nine.difference(f.constants(), np.nan_to_num(ref)), np.asarray(f.sigma, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(s > 0, d / s, np.nan)
        ax.plot(np.arange(9) + 0.12 * (j - (len(fits) - 1) / 2), z, "o", label=m)
    for level, alpha in ((1, 0.25), (3, 0.1)):
        ax.axhspan(-level, level, color="g", alpha=alpha, lw=0)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(range(9), [lab.split()[0] for lab in nine.LABELS])
    ax.set_ylabel("(fit - truth) / sigma" if has_truth else f"(fit - {reference}) / sigma")
    ax.set_title("each method's constants against the truth, in its own stated sigma "
                 "(bands: 1 and 3)" if has_truth else
                 f"no truth (a real camera): each method against {reference}", fontsize=9)
    ax.legend(fontsize=7, ncol=4)
    return _save(fig, folder, "constants.png")


def bearing_sigma_map(camera: Camera, covariance: np.ndarray, *, range_mm: float = MAP_RANGE_MM,
                      grid: tuple[int, int] = (33, 25)) -> tuple[np.ndarray, np.ndarray]:
    """(xy (ny, nx, 2) um, sigma (ny, nx) urad): over the CCD's active area, the 1-sigma
    absolute bearing error (RMS per axis) of a source at range_mm seen at each image point
    that the constants' covariance (9, 9) gives, to first order (central differences).
    Only the calibration's share: no spot noise, no mount errors."""
    w, h = camera.sensor.size_um
    xs, ys = np.linspace(0, w, grid[0]), np.linspace(0, h, grid[1])
    xy = np.stack(np.meshgrid(xs, ys), axis=-1)  # (ny, nx, 2)
    v0 = camera.constants()

    def point(v):  # (ny, nx, 3): the line's point at range_mm beyond the pivot, mount mm
        c = Camera.from_constants(v, sensor_code=camera.sensor_code)
        p, d = c.bearing(xy)
        return p + d * (range_mm / d[..., 2:3])
    step = np.maximum(np.sqrt(np.clip(np.diag(covariance), 0, None)), 1e-9) * 1e-2
    J = np.stack([(point(v0 + dv) - point(v0 - dv)) / (2 * step[i])
                  for i, dv in enumerate(np.diag(step))], axis=-1)  # (ny, nx, 3, 9)
    var = np.einsum("...ai,ij,...aj->...a", J[..., :2, :], covariance, J[..., :2, :])
    return xy, np.sqrt(np.clip(var, 0, None).mean(axis=-1)) / range_mm * 1e6


def _bearing_map(folder: str, fit, method: str) -> str:
    xy, sig = bearing_sigma_map(fit.camera, fit.covariance)
    fig, ax = _figure((5.6, 4.0))
    im = ax.imshow(sig, origin="upper", cmap="viridis", extent=(
        xy[0, 0, 0], xy[0, -1, 0], xy[-1, 0, 1], xy[0, 0, 1]))
    cs = ax.contour(xy[..., 0], xy[..., 1], sig, colors="w", linewidths=0.6)
    ax.clabel(cs, fontsize=6, fmt="%.1f")
    fig.colorbar(im, ax=ax, label="urad (rms per axis)")
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_title(f"{method}: bearing uncertainty of a source at {MAP_RANGE_MM / 1000:.1f} m "
                 "(calibration only)", fontsize=8)
    return _save(fig, folder, "bearing_uncertainty.png")


def draw_figures(folder: str, job: Job, *, spot: dict | None = None,
                 method: str | None = None) -> list[str]:
    """Every figure of the job in folder; returns their file names. spot: as `_spot`
    takes it (None: no spot figure); method: the recommended one (its residuals and its
    bearing map; default joint, else the first fitted)."""
    os.makedirs(folder, exist_ok=True)
    cal = job.main.calibration
    method = method if method in cal.fits else "joint" if "joint" in cal.fits \
        else next(iter(cal.fits))
    out = [] if spot is None else [_spot(folder, spot)]
    out.append(_residuals(folder, cal.measurements.spots_um, cal.fits[method].residuals_um,
                          method))
    if job.main.freiburg:
        out.append(_bearings(folder, job.main.freiburg, list(cal.fits)))
    out.append(_constants(folder, cal.fits, truth_vector(job.main.truth), method))
    if cal.fits[method].covariance is not None:
        out.append(_bearing_map(folder, cal.fits[method], method))
    return out
