"""The field's spot analysis on its own real images (SPEC 4), against an independent reference.

The reference below is written from SPEC 4's words alone, in plain Python (sorted lists,
exact fractions, decimal half-to-even rounding, a breadth-first flood fill): it shares no
code with `virtual_bench.core.spots` / `thresholds`. The field's documented results are
written out literally.
"""
import os
from collections import deque
from fractions import Fraction

import numpy as np
import pytest
from PIL import Image as PILImage

from virtual_bench.core.images import read_image
from virtual_bench.core.spots import MISSING_SPOT, field_line, find_spots
from virtual_bench.core.thresholds import field_median, parse_threshold

THRESHOLDS = ("10 #", "50 %", "20 $", "10 &", "100 *")
IMAGES = ("BCAM_250cm.daq", "BCAM_50cm.daq", "BCAM_ellipse.daq", "BCAM_neutron_damage.daq",
          "BCAM_odd_spots.daq", "BCAM_tape.daq")


def half_even(x: Fraction) -> int:
    """Exact rounding, half to even (Fraction's round is exact and banker's)."""
    return int(round(Fraction(x)))


def reference_threshold(values: list[int], text: str) -> int:
    """SPEC 4: background (min, average or median) rounded first, half to even."""
    t_str, sym = text.split()
    t = Fraction(t_str)
    s = sorted(values)
    n = len(s)
    if sym == "*":
        return half_even(t)
    counts: dict[int, int] = {}
    for v in s:
        counts[v] = counts.get(v, 0) + 1
    # the field's median: the largest intensity whose cumulative count is at most n/2
    median, cum = s[0], 0
    for v in range(s[0], s[-1] + 1):
        cum += counts.get(v, 0)
        if 2 * cum <= n:
            median = v
    average = Fraction(sum(s), n)
    bg = {"%": s[0], "@": s[0], "#": half_even(average), "$": half_even(average),
          "&": median}[sym]
    if sym in "%#":
        return half_even((1 - t / 100) * bg + t / 100 * s[-1])
    return half_even(bg + t)


def reference_spots(pix: np.ndarray, bounds, T: int, pitch: float):
    """8-connected groups strictly above T inside bounds, ranked by net brightness, each
    (x um, y um, pixels, peak) with the (value - T)-weighted centroid over its box."""
    top, left, bottom, right = bounds
    above = {(j, i) for j in range(top, bottom + 1) for i in range(left, right + 1)
             if pix[j, i] > T}
    spots, seen = [], set()
    for start in sorted(above):
        if start in seen:
            continue
        group, queue = [], deque([start])
        seen.add(start)
        while queue:
            j, i = queue.popleft()
            group.append((j, i))
            for dj in (-1, 0, 1):
                for di in (-1, 0, 1):
                    q = (j + dj, i + di)
                    if q in above and q not in seen:
                        seen.add(q)
                        queue.append(q)
        net = sum(int(pix[p]) - T for p in group)
        j0, j1 = min(p[0] for p in group), max(p[0] for p in group)
        i0, i1 = min(p[1] for p in group), max(p[1] for p in group)
        w = sx = sy = 0
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                v = max(int(pix[j, i]) - T, 0)
                w, sx, sy = w + v, sx + (i + 0.5) * v, sy + (j + 0.5) * v
        spots.append((net, sx / w * pitch, sy / w * pitch, len(group),
                      max(int(pix[p]) for p in group)))
    spots.sort(key=lambda s: -s[0])  # stable: ties keep raster order
    return [s[1:] for s in spots]


def test_the_fields_documented_results(samples):
    """The field's documentation: BCAM_tape.daq with "10 #"; SPEC 4's measurement on
    BCAM_50cm.daq: average 25.30, maximum 139, threshold 36 (not 37), 427 pixels."""
    tape = find_spots(read_image(os.path.join(samples, "BCAM_tape.daq")), "10 #", num_spots=2)
    assert field_line("BCAM_tape.daq", tape, 2) == ("BCAM_tape.daq 2681.66 964.12 2313 72 0.556 "
                                                   "62 959.30 883.76 2306 72 0.499 62")
    img = read_image(os.path.join(samples, "BCAM_50cm.daq"))
    assert round(float(img.roi.mean()), 2) == 25.30 and img.roi.max() == 139
    a = find_spots(img, "10 #")
    assert a.threshold == 36 and a.spots[0].num_pixels == 427  # 0.9 * 25 + 13.9 = 36.4


def test_half_to_even_and_the_background_rounded_first(samples):
    img = read_image(os.path.join(samples, "BCAM_250cm.daq"))
    assert (img.roi.min(), img.roi.max()) == (23, 130)
    assert find_spots(img, "50 %").threshold == 76  # 23 + 0.5 * 107 = 76.5: half to even


@pytest.mark.parametrize("name", IMAGES)
def test_every_sample_image_and_threshold_matches_the_reference(samples, name):
    img = read_image(os.path.join(samples, name))
    assert img.sensor == "TC255P" and img.pitch_um == 10.0
    values = [int(v) for v in img.roi.ravel()]
    for text in THRESHOLDS:
        T = reference_threshold(values, text)
        a = find_spots(img, text, num_spots=2)
        assert a.threshold == T, (name, text)
        ref = reference_spots(img.pixels, img.bounds, T, 10.0)[:2]
        assert len(a.spots) == len(ref), (name, text)
        for s, (x, y, n, peak) in zip(a.spots, ref):
            assert (s.num_pixels, s.peak, s.threshold) == (n, peak, T), (name, text)
            assert abs(s.x_um - x) < 0.01 and abs(s.y_um - y) < 0.01, (name, text)
        # no sample image is near a rounding edge of the field's sampled statistics
        assert not any("10,000 random pixels" in w for w in a.warnings), (name, text)


def test_the_fields_median_is_below_the_textbook_one(samples):
    for name in IMAGES:
        roi = read_image(os.path.join(samples, name)).roi
        assert field_median(roi) == np.median(roi) - 1, name  # SPEC 4: usually one below
    assert field_median(np.array([5, 5, 5, 9])) == 5  # the lowest already holds > half
    assert field_median(np.array([1, 2, 3, 4])) == 2  # cum(2) = 2 <= 4 / 2
    assert field_median(np.array([1, 1, 4, 4])) == 3  # an intensity no pixel has


def test_a_gif_with_the_daq_header_in_row_0_is_analysed_like_the_daq(samples, tmp_path):
    """The field's GIFs carry the .daq header in row 0; ignoring it once found one
    83,586-pixel spot with "50 %" on BCAM_tape.gif."""
    raw = open(os.path.join(samples, "BCAM_tape.daq"), "rb").read()
    PILImage.fromarray(np.frombuffer(raw, np.uint8).reshape(244, 344)).save(tmp_path / "t.gif")
    gif, daq = (find_spots(read_image(p), "50 %", num_spots=2) for p in
                (tmp_path / "t.gif", os.path.join(samples, "BCAM_tape.daq")))
    assert field_line("t", gif, 2) == field_line("t", daq, 2)
    assert all(s.num_pixels < 3000 for s in gif.spots)


def test_the_field_line_has_a_placeholder_for_a_missing_spot(samples):
    a = find_spots(read_image(os.path.join(samples, "BCAM_250cm.daq")), "10 #", num_spots=2)
    assert len(a.spots) == 1 and MISSING_SPOT == (-1.0, -1.0, 0, 0, -1.0, 0)
    assert field_line("x", a, 2).endswith(" -1.00 -1.00 0 0 -1.000 0")
    assert parse_threshold("10 #").text() == "10 #"
