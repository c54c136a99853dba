"""Spot analysis with the field's definitions (SPEC 4), and what the field's software lacks.

Order of calls: `parse_threshold("10 #")` -> Threshold; `find_spots(image, threshold,
num_spots=2)` -> list of Spot, brightest first, plus `analysis.warnings` for the hard
cases. Definitions (the field's): the threshold is computed over the analysis bounds and
rounded to an integer; spots are 8-connected groups of pixels strictly above it, ranked by
net brightness (the sum of value - threshold over the spot); the centroid weights every
pixel of the spot's bounding box that is above threshold by (value - threshold);
positions in um with pixel centres at (i + 0.5) pitch, i counted from the image's left
edge, j from its top row (SPEC 2.2); `accuracy_um` is the centroid's shift when the
threshold is lowered by one count, over the same box.

Beyond the field's software, each Spot also carries a background-subtracted centroid,
a saturation count, second moments with the ellipse they define (axes, angle,
eccentricity) and a photon/read-noise centroid uncertainty estimate.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .images import Image

SYMBOLS = {"*": "absolute", "%": "min + t% of (max - min)", "#": "average + t% of (max - average)",
           "$": "average + t", "&": "median + t", "@": "min + t"}
EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class Threshold:
    """A parsed threshold string: value t, symbol, optional pixel-count and eccentricity
    filters."""

    t: float
    symbol: str = "*"
    min_pixels: int | None = None  # keep spots with more pixels than this ("N >")
    max_pixels: int | None = None  # keep spots with fewer pixels than this ("N <")
    max_eccentricity: float | None = None  # keep spots no more eccentric ("E e")

    def level(self, roi: np.ndarray) -> int:
        """The integer threshold over the analysis area roi."""
        v = roi.astype(float)
        mn, mx, av = v.min(), v.max(), v.mean()
        t = self.t
        raw = {"*": t, "%": mn + t / 100 * (mx - mn), "#": av + t / 100 * (mx - av),
               "$": av + t, "&": float(np.median(v)) + t, "@": mn + t}[self.symbol]
        return int(np.floor(raw + 0.5))


def parse_threshold(text: str) -> Threshold:
    """Parse `t [symbol] [N >] [N <] [E e]`; no symbol means absolute (`*`).

    `N >` keeps spots of more than N pixels, `N <` spots of fewer than N, `E e` spots whose
    moment ellipse has eccentricity sqrt(1 - (minor/major)^2) of at most E (0 <= E <= 1).

    Raises ValueError naming the token and listing the valid symbols."""
    tokens = str(text).split()
    if not tokens:
        raise ValueError("threshold string is empty: expected 't [symbol]', e.g. '10 #'")
    m = re.fullmatch(r"([-+]?[0-9.]+(?:[eE][-+]?\d+)?)([*%#$&@]?)", tokens[0])
    if not m:
        raise ValueError(f"threshold value {tokens[0]!r} is not a number")
    t, sym = float(m.group(1)), m.group(2) or "*"
    rest = tokens[1:]
    if rest and rest[0] in SYMBOLS:
        sym, rest = rest[0], rest[1:]
    mn = mx = ecc = None
    while rest:
        ok = len(rest) >= 2 and rest[1] in ("<", ">", "e")
        if ok and rest[1] == "e":
            ok = re.fullmatch(r"[0-9.]+", rest[0]) is not None and float(rest[0]) <= 1
        elif ok:
            ok = re.fullmatch(r"\d+", rest[0]) is not None
        if not ok:
            valid = " ".join(SYMBOLS)
            raise ValueError(f"threshold string {text!r}: unexpected {' '.join(rest)!r}; "
                             f"expected a symbol ({valid}) then optional 'N >' or 'N <' "
                             "pixel-count filters and an 'E e' eccentricity filter, 0<=E<=1")
        if rest[1] == ">":
            mn = int(rest[0])
        elif rest[1] == "<":
            mx = int(rest[0])
        else:
            ecc = float(rest[0])
        rest = rest[2:]
    return Threshold(t, sym, mn, mx, ecc)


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

    def field_values(self) -> list:
        """x, y, number of pixels, peak, accuracy, threshold (the field's order)."""
        return [self.x_um, self.y_um, self.num_pixels, self.peak, self.accuracy_um, self.threshold]


@dataclass
class Analysis:
    """The spots of one image and the warnings of its hard cases."""

    spots: list
    threshold: int
    warnings: list = field(default_factory=list)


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
               max_eccentricity: float | None = None, saturation: int | None = None,
               read_noise_counts: float = 1.0, gain_e_per_count: float = 1.0) -> Analysis:
    """The num_spots brightest spots of image within its bounds (see the module docstring).

    max_eccentricity (default: the threshold's `E e` filter) drops spots whose moment
    ellipse is more eccentric; a dropped spot does not count towards num_spots. saturation is
    the pixel value of saturation (default: the type's maximum). read_noise_counts and
    gain_e_per_count feed only the `sigma_um` estimate. It does not split touching spots:
    it warns about them.
    """
    if isinstance(threshold, str):
        threshold = parse_threshold(threshold)
    if num_spots < 1:
        raise ValueError(f"num_spots must be >= 1, got {num_spots}")
    if max_eccentricity is None:
        max_eccentricity = threshold.max_eccentricity
    top, left, bottom, right = image.bounds
    roi = image.roi.astype(float)
    T = threshold.level(roi)
    sat = saturation if saturation is not None else np.iinfo(image.pixels.dtype).max
    lab, n = ndimage.label(roi > T, structure=EIGHT)
    warnings = []
    if n == 0:
        warnings.append(f"no spot: no pixel above threshold {T}")
        return Analysis([], T, warnings)
    idx = np.arange(1, n + 1)
    sizes = ndimage.sum_labels(np.ones_like(roi), lab, idx)
    net = ndimage.sum_labels(roi - T, lab, idx)
    keep = np.ones(n, bool)
    if threshold.min_pixels is not None:
        keep &= sizes > threshold.min_pixels
    if threshold.max_pixels is not None:
        keep &= sizes < threshold.max_pixels
    boxes = ndimage.find_objects(lab)
    spots = []
    for k in np.argsort(-net, kind="stable"):
        if not keep[k]:
            continue
        sp = _measure(image, roi, lab, k + 1, boxes[k], T, sat, read_noise_counts,
                      gain_e_per_count)
        sp.num_pixels, sp.net_brightness = int(sizes[k]), float(net[k])
        if max_eccentricity is not None and sp.ellipse.get("eccentricity", 0) > max_eccentricity:
            continue
        spots.append(sp)
        if len(spots) == num_spots:
            break
    if len(spots) < num_spots:
        warnings.append(f"found {len(spots)} of {num_spots} spots above threshold {T}")
    med = float(np.median(roi))
    noise = 1.4826 * float(np.median(np.abs(roi - med)))
    if spots and noise > 0 and spots[0].peak - med < 6 * noise:
        warnings.append(f"noise-only image? the brightest spot's peak is only "
                        f"{(spots[0].peak - med) / noise:.1f} noise sigma above the median")
    for sp in spots:
        warnings += [f"spot at ({sp.x_um:.1f}, {sp.y_um:.1f}) um: {f}" for f in sp.flags]
    return Analysis(spots, T, warnings)


def _measure(image, roi, lab, label, box, T, sat, read_noise, gain) -> Spot:
    top, left, bottom, right = image.bounds
    sub = roi[box]
    r0, c0 = box[0].start + top, box[1].start + left
    p = image.pitch_um
    xy, s = _centroid(sub, T, r0, c0, p)
    xy_lo, _ = _centroid(sub, T - 1, r0, c0, p)
    mine = lab[box] == label
    flags = []
    if box[0].start == 0 or box[1].start == 0 or box[0].stop == roi.shape[0] \
            or box[1].stop == roi.shape[1]:
        flags.append("touches the analysis bounds: centroid biased")
    others = (lab[box] > 0) & ~mine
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
    xy_sat = _censored_fit(sub, bg, sat, r0, c0, p, xy_bg, ell) if nsat else xy_bg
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
                x_sat_um=float(xy_sat[0]), y_sat_um=float(xy_sat[1]), ellipse=ell, sigma_um=float(np.hypot(sx, sy) / np.sqrt(2)), flags=flags)


def _ellipse(sub, T, r0, c0, p) -> dict:
    """Axes (um, 1-sigma), angle (rad, from image x towards y) and eccentricity of the
    (value - threshold)-weighted second moments."""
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
    return {"major_um": float(major), "minor_um": float(minor),
            "angle_rad": float(np.arctan2(vec[1, 1], vec[0, 1])), "eccentricity": ecc}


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
