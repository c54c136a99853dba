"""Spot analysis with the field's definitions (SPEC 4), and what the field's software lacks.

Order of calls: `parse_threshold("10 #")` -> Threshold (`core.thresholds`: the field's
syntax, statistics and rounding); `find_spots(image, threshold, num_spots=2)` -> Analysis:
the spots, brightest first, and warnings for the hard cases; `field_line(name, analysis,
num_spots)` -> the field's text line. Definitions (the field's): the threshold is computed
over the analysis bounds; spots are 8-connected groups of pixels strictly above it, ranked
by net brightness (the sum of value - threshold over the spot); the centroid weights every
pixel of the spot's bounding box that is above threshold by (value - threshold);
positions in um with pixel centres at (i + 0.5) pitch, i counted from the image's left
edge, j from its top row (SPEC 2.2); `accuracy_um` is the centroid's shift when the
threshold is lowered by one count, over the same box.

Beyond the field's software, each Spot also carries whether it touches the analysis
bounds (then its centroid is biased and the lab's fits leave it out), a
background-subtracted centroid, a saturation count with a saturation-aware centroid,
second moments with the ellipse they define (axes, angle, eccentricity, axis ratio) and a
photon/read-noise centroid uncertainty estimate. The lab's extra filter, the ellipse's
eccentricity, is the keyword `max_ellipse_eccentricity`, never a token of the string.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .images import Image
from .thresholds import SYMBOLS, Threshold, parse_threshold, sampling_risk

__all__ = ["SYMBOLS", "Threshold", "parse_threshold", "Spot", "Analysis", "find_spots",
           "field_line", "MISSING_SPOT"]

EIGHT = np.ones((3, 3), dtype=bool)
#: The field's six numbers for a spot that was not found. SPEC does not give the field's
#: placeholder; this lab writes x -1, y -1, 0 pixels, peak 0, accuracy -1, threshold 0
#: (no real spot has a negative position, accuracy or zero pixels).
MISSING_SPOT = (-1.0, -1.0, 0, 0, -1.0, 0)
#: The largest bounding box (pixels) of a saturated spot that the censored Gaussian fit
#: takes on (a BCAM's spot: a few hundred; the fit's memory grows with the box).
CENSORED_FIT_MAX_PIXELS = 1 << 16


@dataclass
class Spot:
    """One spot. The first six fields are the field's; the rest are this lab's."""

    x_um: float
    y_um: float
    num_pixels: int
    peak: int
    accuracy_um: float
    threshold: int
    net_brightness: float = 0.0
    bbox: tuple[int, int, int, int] = (0, 0, 0, 0)  # top, left, bottom, right (pixels)
    x_bg_um: float = float("nan")  # background-subtracted centroid over the box
    y_bg_um: float = float("nan")
    saturated_pixels: int = 0
    x_sat_um: float = float("nan")  # saturation-aware centroid (censored Gaussian fit);
    y_sat_um: float = float("nan")  # equals the background-subtracted one when unclipped
    ellipse: dict = field(default_factory=dict)
    sigma_um: float = float("nan")  # estimated 1-sigma of x and y from pixel noise
    flags: list = field(default_factory=list)
    touches_bounds: bool = False  # its box reaches the analysis bounds: centroid biased

    def field_values(self) -> list:
        """x, y, number of pixels, peak, accuracy, threshold (the field's order)."""
        return [self.x_um, self.y_um, self.num_pixels, self.peak, self.accuracy_um, self.threshold]


@dataclass
class Analysis:
    """The spots of one image and the warnings of its hard cases."""

    spots: list
    threshold: int
    warnings: list = field(default_factory=list)


def field_line(name: str, analysis: Analysis, num_spots: int) -> str:
    """The field's text line: the image name, then x y pixels peak accuracy threshold for
    each of num_spots spots (`MISSING_SPOT` for one not found), as `%.2f %.2f %d %d %.3f
    %d`."""
    cells = [tuple(s.field_values()) for s in analysis.spots[:num_spots]]
    cells += [MISSING_SPOT] * (num_spots - len(cells))
    return " ".join([name] + ["%.2f %.2f %d %d %.3f %d" % c for c in cells])


def _centroid(v, T, top, left, pitch):
    w = np.clip(v - T, 0, None)
    s = w.sum()
    if s <= 0:
        return np.array([np.nan, np.nan]), 0.0
    jj, ii = np.mgrid[0:v.shape[0], 0:v.shape[1]]
    x = ((ii + left + 0.5) * w).sum() / s * pitch
    y = ((jj + top + 0.5) * w).sum() / s * pitch
    return np.array([x, y]), s


def find_spots(image: Image, threshold: Threshold | str, *, num_spots: int = 1,
               max_ellipse_eccentricity: float | None = None, saturation: int | None = None,
               read_noise_counts: float = 1.0, gain_e_per_count: float = 1.0) -> Analysis:
    """The num_spots brightest spots of image within its bounds (see the module docstring).

    The threshold string's pixel limits and eccentricity (the field's) drop spots before
    they count towards num_spots; so does max_ellipse_eccentricity, this lab's filter on
    the moment ellipse's eccentricity (0..1). saturation is the pixel value of saturation
    (default: the type's maximum). read_noise_counts and gain_e_per_count feed only the
    `sigma_um` estimate. It does not split touching spots: it warns about them.
    """
    if isinstance(threshold, str):
        threshold = parse_threshold(threshold)
    if num_spots < 1:
        raise ValueError(f"num_spots must be >= 1, got {num_spots}")
    if max_ellipse_eccentricity is not None and not 0 <= max_ellipse_eccentricity <= 1:
        raise ValueError(f"max_ellipse_eccentricity must be in 0..1, got "
                         f"{max_ellipse_eccentricity}")
    roi_int = image.roi
    roi = roi_int.astype(float)
    T = threshold.level(roi_int)
    sat = saturation if saturation is not None else np.iinfo(image.pixels.dtype).max
    above = roi > T
    window = _window(above)  # every pixel above T: labels as the whole area's, numbered alike
    lab, n = ndimage.label(above[window], structure=EIGHT)
    warnings = _sampling_warnings(roi_int, threshold)
    if n == 0:
        warnings.append(f"no spot: no pixel above threshold {T}")
        return Analysis([], T, warnings)
    # the pixels and the net brightness of each label (integer sums: exact in any order)
    sizes = np.bincount(lab.ravel(), minlength=n + 1)[1:].astype(float)
    net = np.bincount(lab.ravel(), weights=(roi[window] - T).ravel(), minlength=n + 1)[1:]
    keep = np.ones(n, bool)
    if threshold.min_pixels is not None:
        keep &= sizes >= threshold.min_pixels
    if threshold.max_pixels is not None:
        keep &= sizes <= threshold.max_pixels
    boxes = ndimage.find_objects(lab)
    spots = []
    for k in np.argsort(-net, kind="stable"):
        if not keep[k]:
            continue
        box = tuple(slice(b.start + w.start, b.stop + w.start) for b, w in zip(boxes[k], window))
        sp = _measure(image, roi, lab[boxes[k]], k + 1, box, T, sat, read_noise_counts,
                      gain_e_per_count)
        sp.num_pixels, sp.net_brightness = int(sizes[k]), float(net[k])
        if not _shape_ok(sp, threshold, max_ellipse_eccentricity):
            continue
        spots.append(sp)
        if len(spots) == num_spots:
            break
    if len(spots) < num_spots:
        warnings.append(f"found {len(spots)} of {num_spots} spots above threshold {T}")
    med, noise = _median_and_mad(roi_int)
    noise *= 1.4826
    if spots and noise > 0 and spots[0].peak - med < 6 * noise:
        warnings.append(f"noise-only image? the brightest spot's peak is only "
                        f"{(spots[0].peak - med) / noise:.1f} noise sigma above the median")
    for sp in spots:
        warnings += [f"spot at ({sp.x_um:.1f}, {sp.y_um:.1f}) um: {f}" for f in sp.flags]
    return Analysis(spots, T, warnings)


def _shape_ok(sp: Spot, threshold: Threshold, max_ellipse_ecc: float | None) -> bool:
    """The field's eccentricity limit (axis ratio) and the lab's (ellipse eccentricity)."""
    if threshold.max_eccentricity is not None and \
            sp.ellipse.get("axis_ratio", 1.0) > threshold.max_eccentricity:
        return False
    return max_ellipse_ecc is None or sp.ellipse.get("eccentricity", 0.0) <= max_ellipse_ecc


def _sampling_warnings(roi: np.ndarray, threshold: Threshold) -> list[str]:
    """A warning where the field's 10,000-pixel estimate of the background would round
    to another integer with a probability above 1 %."""
    p, other = sampling_risk(roi, threshold)
    if p <= 0.01:
        return []
    what = "median" if threshold.symbol == "&" else "average"
    return [f"the field estimates the {what} from 10,000 random pixels: with probability "
            f"{p:.2f} it rounds to {other}, not {threshold.background(roi)}, and its "
            "threshold differs from this one by a count"]


def _window(mask: np.ndarray) -> tuple[slice, slice]:
    """The smallest (rows, columns) window of mask (rows, columns) that holds every True
    pixel (an empty one where none is): labelling it gives the whole mask's components,
    numbered in the same (raster) order."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def _median_and_mad(v: np.ndarray) -> tuple[float, float]:
    """np.median of v (any shape) and of |v - median|, from histograms where v holds
    unsigned integers (the same floats: each is an integer or half-integer, and the mean
    of two middle values is exact), otherwise by np.median."""
    if v.dtype.kind != "u" or v.size == 0:
        f = v.astype(float)
        med = float(np.median(f))
        return med, float(np.median(np.abs(f - med)))
    med2 = _twice_median(v.ravel())
    dev2 = np.abs(2 * v.ravel().astype(np.int64) - med2)  # 2 |v - median|, integers
    return med2 / 2, _twice_median(dev2) / 4


def _twice_median(v: np.ndarray) -> int:
    """2 x np.median of non-negative integers v (n,), from their histogram."""
    cum = np.cumsum(np.bincount(v))
    n = v.size
    lo, hi = np.searchsorted(cum, [(n - 1) // 2, n // 2], side="right")
    return int(lo + hi)


def _measure(image, roi, lab_box, label, box, T, sat, read_noise, gain) -> Spot:
    """The spot of label in box (slices of roi); lab_box: the labels over that box."""
    top, left, bottom, right = image.bounds
    sub = roi[box]
    r0, c0 = box[0].start + top, box[1].start + left
    p = image.pitch_um
    xy, s = _centroid(sub, T, r0, c0, p)
    xy_lo, _ = _centroid(sub, T - 1, r0, c0, p)
    mine = lab_box == label
    flags = []
    touches = box[0].start == 0 or box[1].start == 0 or box[0].stop == roi.shape[0] \
        or box[1].stop == roi.shape[1]
    if touches:
        flags.append("touches the analysis bounds: centroid biased")
    others = (lab_box > 0) & ~mine
    if np.any(others):
        flags.append("pixels of another spot lie inside its bounding box and enter its "
                     "centroid (touching spots?)")
    nsat = int(np.sum(sub[mine] >= sat))
    if nsat:
        flags.append(f"{nsat} saturated pixels: centroid of a clipped spot")
    # background: the median of the box's border pixels below threshold
    border = np.concatenate([sub[0], sub[-1], sub[:, 0], sub[:, -1]])
    below = border[border <= T]
    bg = float(np.median(below)) if below.size else float(T)
    xy_bg, _ = _centroid(sub, bg, r0, c0, p)
    ell = _ellipse(sub, T, r0, c0, p)
    xy_sat = xy_bg
    if nsat and sub.size > CENSORED_FIT_MAX_PIXELS:
        flags.append(f"saturated spot of {sub.size} pixels in its box: too large for the "
                     "saturation-aware fit (its centroid is the background-subtracted one)")
    elif nsat:
        xy_sat = _censored_fit(sub, bg, sat, r0, c0, p, xy_bg, ell)
    # centroid noise: var(x) = sum(w (x - xc)^2 var(v)) / s^2 per pixel, v in counts
    w = np.clip(sub - T, 0, None)
    jj, ii = np.mgrid[0:sub.shape[0], 0:sub.shape[1]]
    var_v = np.clip(sub, 0, None) / gain + read_noise**2
    xs, ys = (ii + c0 + 0.5) * p, (jj + r0 + 0.5) * p
    on = w > 0
    sx = np.sqrt(np.sum(((xs - xy[0]) ** 2 * var_v)[on])) / s if s else np.nan
    sy = np.sqrt(np.sum(((ys - xy[1]) ** 2 * var_v)[on])) / s if s else np.nan
    return Spot(float(xy[0]), float(xy[1]), 0, int(sub[mine].max()),
                float(np.hypot(*(xy_lo - xy))), int(T),
                bbox=(r0, c0, r0 + sub.shape[0] - 1, c0 + sub.shape[1] - 1),
                x_bg_um=float(xy_bg[0]), y_bg_um=float(xy_bg[1]), saturated_pixels=nsat,
                x_sat_um=float(xy_sat[0]), y_sat_um=float(xy_sat[1]), ellipse=ell,
                sigma_um=float(np.hypot(sx, sy) / np.sqrt(2)), flags=flags,
                touches_bounds=bool(touches))


def _ellipse(sub, T, r0, c0, p) -> dict:
    """Axes (um, 1-sigma), angle (rad, from image x towards y), eccentricity
    sqrt(1 - (minor/major)^2) and axis ratio major/minor (the field's eccentricity, as
    this lab reads it) of the (value - threshold)-weighted second moments."""
    w = np.clip(sub - T, 0, None)
    s = w.sum()
    if s <= 0:
        return {}
    jj, ii = np.mgrid[0:sub.shape[0], 0:sub.shape[1]]
    x, y = (ii + c0 + 0.5) * p, (jj + r0 + 0.5) * p
    mx, my = (w * x).sum() / s, (w * y).sum() / s
    cxx = (w * (x - mx) ** 2).sum() / s
    cyy = (w * (y - my) ** 2).sum() / s
    cxy = (w * (x - mx) * (y - my)).sum() / s
    ev, vec = np.linalg.eigh(np.array([[cxx, cxy], [cxy, cyy]]))
    ev = np.clip(ev, 0, None)
    major, minor = np.sqrt(ev[1]), np.sqrt(ev[0])
    ecc = float(np.sqrt(1 - (minor / major) ** 2)) if major > 0 else 0.0
    ratio = float(major / minor) if minor > 0 else (float("inf") if major > 0 else 1.0)
    return {"major_um": float(major), "minor_um": float(minor),
            "angle_rad": float(np.arctan2(vec[1, 1], vec[0, 1])), "eccentricity": ecc,
            "axis_ratio": ratio}


def _censored_fit(sub, bg, sat, r0, c0, p, xy0, ell) -> np.ndarray:
    """Centre (um) of an elliptical Gaussian plus flat background fitted to the box.

    Saturated pixels are censored, not fitted: they only push the model up to at least
    the saturation value. The Gaussian is a shape model, so the centre is unbiased for a
    symmetric spot of any profile; it does not model blooming along CCD columns."""
    # deferred: scipy.optimize takes ~0.25 s to import, which `bcam-lab spots` pays only
    # for a saturated spot
    from scipy.optimize import least_squares
    jj, ii = np.mgrid[0:sub.shape[0], 0:sub.shape[1]]
    x, y = (ii + c0 + 0.5) * p, (jj + r0 + 0.5) * p  # (h, w) um
    v = sub.astype(float).ravel()
    clipped = v >= sat

    def model(q):
        a, x0, y0, l11, l21, l22, b = q
        dx, dy = x.ravel() - x0, y.ravel() - y0
        u1 = l11 * dx
        u2 = l21 * dx + l22 * dy
        return b + a * np.exp(-0.5 * (u1 ** 2 + u2 ** 2))

    def resid(q):
        m = model(q)
        return np.where(clipped, np.minimum(m - sat, 0.0), m - v)

    s0 = max(ell.get("major_um", p), p)
    q0 = [2.0 * (sat - bg), xy0[0], xy0[1], 1 / s0, 0.0, 1 / s0, bg]
    fit = least_squares(resid, q0, x_scale=[sat, p, p, 1 / s0, 1 / s0, 1 / s0, sat])
    return fit.x[1:3] if fit.success else np.asarray(xy0, float)
