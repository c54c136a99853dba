"""Images and the field's spot analysis: real data, hand-computed cases, formats, fuzzing."""
import os
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from PIL import Image as PILImage

from virtual_bench.core.images import (Image, ImageFileError, daq_bytes, read_image, write_daq,
                                       write_png)
from virtual_bench.core.source_id import SourceIdentificationError, expected_pattern, identify_sources
from virtual_bench.core.spots import Threshold, find_spots, parse_threshold


def test_reference_result_on_real_image(samples):
    a = find_spots(read_image(os.path.join(samples, "BCAM_tape.daq")), "10 #", num_spots=2)
    got = " ".join("%.2f %.2f %d %d %.3f %d" % tuple(s.field_values()) for s in a.spots)
    assert got == "2681.66 964.12 2313 72 0.556 62 959.30 883.76 2306 72 0.499 62"


def test_every_sample_image_analyses_without_error(samples):
    for f in sorted(os.listdir(samples)):
        if f.endswith(".daq"):
            a = find_spots(read_image(os.path.join(samples, f)), "10 #", num_spots=2)
            assert a.spots, f


def small(values, bounds=None):
    """An image whose row 0 is the (unused) header row, then `values`."""
    v = np.asarray(values, dtype=np.uint8)
    pix = np.vstack([np.zeros((1, v.shape[1]), np.uint8), v])
    return Image(pix, pitch_um=10.0, bounds=bounds)


# a 5 x 6 area: background 10, one spot; min 10, max 50, mean 400/30, median 10
IMG = [[10, 10, 10, 10, 10, 10],
       [10, 20, 40, 10, 10, 10],
       [10, 30, 50, 10, 10, 10],
       [10, 10, 10, 10, 10, 10],
       [10, 10, 10, 10, 10, 10]]


@pytest.mark.parametrize("text,level", [
    ("25 *", 25), ("25", 25), ("50 %", 30), ("10 #", 17), ("5 $", 18), ("3 &", 13), ("15 @", 25),
])
def test_threshold_symbols(text, level):
    a = find_spots(small(IMG), text)
    assert a.threshold == level
    assert a.spots[0].threshold == level


def test_centroid_by_hand():
    # threshold 25: pixels 40, 30, 50 are above; weights 15, 5, 25 in box rows 2-3, cols 1-2
    s = find_spots(small(IMG), "25 *").spots[0]
    x = ((2 + 0.5) * 15 + (1 + 0.5) * 5 + (2 + 0.5) * 25) / 45 * 10
    y = ((2 + 0.5) * 15 + (3 + 0.5) * 5 + (3 + 0.5) * 25) / 45 * 10
    assert np.isclose(s.x_um, x) and np.isclose(s.y_um, y)
    assert s.num_pixels == 3 and s.peak == 50
    # one count lower (24): weights 16, 6, 26 and the 20 pixel still below
    x2 = ((2.5) * 16 + (1.5) * 6 + (2.5) * 26) / 48 * 10
    y2 = ((2.5) * 16 + (3.5) * 6 + (3.5) * 26) / 48 * 10
    assert np.isclose(s.accuracy_um, np.hypot(x2 - x, y2 - y))


def test_strictly_above_and_eight_connected():
    img = [[10, 10, 10, 10], [10, 30, 10, 10], [10, 10, 30, 10], [10, 10, 10, 30]]
    a = find_spots(small(img), "29 *", num_spots=3)
    assert len(a.spots) == 1 and a.spots[0].num_pixels == 3  # diagonal pixels connect
    assert find_spots(small(img), "30 *").spots == []


def test_ranking_by_net_brightness_and_pixel_filter():
    img = np.full((8, 12), 10)
    img[2, 2] = 200  # one bright pixel: net 190
    img[5:7, 7:10] = 60  # six pixels: net 6 * 50 = 300
    a = find_spots(small(img), "10 *", num_spots=2)
    assert [s.num_pixels for s in a.spots] == [6, 1]
    # the field's "N >": at least N pixels ("1 >" keeps both), "N <": at most N
    assert [s.num_pixels for s in find_spots(small(img), "10 * 1 >", num_spots=2).spots] == [6, 1]
    assert [s.num_pixels for s in find_spots(small(img), "10 * 6 >", num_spots=2).spots] == [6]
    assert [s.num_pixels for s in find_spots(small(img), "10 * 6 <", num_spots=2).spots] == [6, 1]
    assert [s.num_pixels for s in find_spots(small(img), "10 * 5 <", num_spots=2).spots] == [1]
    assert [s.num_pixels for s in find_spots(small(img), "10 * 2", num_spots=2).spots] == [6]


def line_and_blob():
    img = np.full((10, 14), 10)
    img[3, 2:12] = 80  # a line: 10 x 1 pixels, axis ratio infinite
    img[6:9, 3:6] = 60  # a 3 x 3 blob: axis ratio 1
    return small(img)


def test_the_fields_eccentricity_in_the_threshold_string():
    assert parse_threshold("10 # 5 > 2.0") == Threshold(10, "#", 5, None, 2.0)
    assert parse_threshold("10 & 3 > 1.4") == Threshold(10, "&", 3, None, 1.4)
    assert parse_threshold("10 # 4 < 1.5") == Threshold(10, "#", None, 4, 1.5)
    assert parse_threshold("10#") == Threshold(10, "#")
    assert parse_threshold("10 # 0 > 0.5").max_eccentricity is None  # below 1: no limit
    a = find_spots(line_and_blob(), "20 * 1 > 2.0", num_spots=2)
    assert [s.num_pixels for s in a.spots] == [9]
    assert len(find_spots(line_and_blob(), "20 *", num_spots=2).spots) == 2


def test_the_labs_ellipse_filter_is_an_option_not_a_token():
    a = find_spots(line_and_blob(), "20 *", num_spots=2, max_ellipse_eccentricity=0.9)
    assert len(a.spots) == 1 and a.spots[0].num_pixels == 9
    with pytest.raises(ValueError, match="max_ellipse_eccentricity, not a token"):
        parse_threshold("20 * 0.9 e")


def test_saturation_aware_centroid_recovers_a_clipped_spot():
    jj, ii = np.mgrid[0:30, 0:30]
    x0, y0 = 14.3, 12.7  # pixel coordinates of the true centre, within the area
    rng = np.random.default_rng(11)
    clean = 20 + 900 * np.exp(-((ii + 0.5 - x0) ** 2 + (jj + 0.5 - y0) ** 2) / (2 * 2.2 ** 2))
    img = np.clip(np.round(clean + rng.normal(0, 1.0, clean.shape)), 0, 255)
    s = find_spots(small(img), "60 *").spots[0]
    assert s.saturated_pixels > 10
    # small() puts the area one row below the header row: y counts from the image top
    assert abs(s.x_sat_um / 10 - x0) < 0.03 and abs(s.y_sat_um / 10 - (y0 + 1)) < 0.03
    unclipped = np.clip(np.round(20 + (clean - 20) / 5), 0, 255)
    u = find_spots(small(unclipped), "60 *").spots[0]
    assert u.saturated_pixels == 0 and (u.x_sat_um, u.y_sat_um) == (u.x_bg_um, u.y_bg_um)


def test_bounds_are_respected():
    img = np.full((6, 8), 10)
    img[2, 1] = 90  # outside the bounds below
    img[4, 6] = 50
    a = find_spots(small(img, bounds=(1, 3, 6, 7)), "20 *", num_spots=2)
    assert len(a.spots) == 1 and np.isclose(a.spots[0].x_um, 65.0)


def test_hard_cases_are_named():
    img = np.full((8, 10), 10)
    img[1:3, 0:2] = 90  # touching the left bound
    assert any("touches the analysis bounds" in w for w in find_spots(small(img), "20 *").warnings)
    img = np.full((8, 10), 10)
    img[3:5, 3:5] = 255
    a = find_spots(small(img), "20 *")
    assert a.spots[0].saturated_pixels == 4 and any("saturated" in w for w in a.warnings)
    assert "no spot" in find_spots(small(np.full((5, 5), 10)), "20 *").warnings[0]
    noise = np.random.default_rng(3).integers(0, 30, (60, 80))
    assert any("noise-only" in w for w in find_spots(small(noise), "1 #", num_spots=2).warnings)
    two = np.full((10, 10), 10)
    two[2, 2:7] = two[6, 2:7] = two[2:7, 2] = 80  # a C-shaped spot ...
    two[4, 5] = 60  # ... with a second spot inside its box, not connected to it
    a = find_spots(small(two), "20 *", num_spots=2)
    assert len(a.spots) == 2 and any("another spot" in w for w in a.warnings)


def test_background_subtracted_centroid_and_ellipse():
    img = np.full((20, 20), 30)
    jj, ii = np.mgrid[0:20, 0:20]
    img = img + (100 * np.exp(-((ii - 9.2) ** 2 / 8 + (jj - 10.0) ** 2 / 2))).astype(int)
    s = find_spots(small(img), "40 *").spots[0]
    # the peak is at column 9.2, row 10 of the area, i.e. row 11 of the image (header row)
    assert abs(s.x_bg_um - 97) < 2 and abs(s.y_bg_um - 115) < 2
    assert s.ellipse["major_um"] > s.ellipse["minor_um"] and abs(np.cos(s.ellipse["angle_rad"])) > 0.99
    assert 0 < s.sigma_um < 1


@pytest.mark.parametrize("bad,needle", [
    (b"", "empty file"), (b"\x00\x05", "too short"),
    (struct.pack(">6h", 0, 343, 1, 0, 1, 343) + b"\0" * 400, "j_max 0"),
    (struct.pack(">6h", 9, 19, 1, 0, 12, 19) + b"\0" * 188, "bounds"),
    (struct.pack(">6h", 9, 19, 0, 0, 9, 19) + b"\0" * 188, "row 0 is the header"),
])
def test_malformed_daq(tmp_path, bad, needle):
    p = tmp_path / "bad.daq"
    p.write_bytes(bad)
    with pytest.raises(ImageFileError, match=needle) as e:
        read_image(p, sensor="TC255P")
    assert str(p) in str(e.value)


def test_not_an_image(tmp_path):
    p = tmp_path / "x.png"
    p.write_bytes(b"hello, not a png")
    with pytest.raises(ImageFileError, match="not an image file"):
        read_image(p)


def test_round_trips(tmp_path, rng):
    pix = rng.integers(0, 256, (30, 40)).astype(np.uint8)
    im = Image(pix, bounds=(2, 3, 25, 35), results="spots 1 2 3")
    write_daq(im, tmp_path / "a.daq")
    back = read_image(tmp_path / "a.daq", sensor="TC255P")
    assert back.bounds == (2, 3, 25, 35) and back.results == "spots 1 2 3"
    assert np.array_equal(back.pixels[1:], pix[1:]) and back.pitch_um == 10.0
    write_png(im, tmp_path / "a.png")  # an 8-bit PNG carries the header in row 0
    got = read_image(tmp_path / "a.png", sensor="ICX424")
    assert np.array_equal(got.pixels[1:], pix[1:]) and got.bounds == (2, 3, 25, 35)
    assert got.pitch_um == 7.4 and got.results == "spots 1 2 3"
    p16 = rng.integers(0, 65536, (30, 40)).astype(np.uint16)
    write_png(Image(p16), tmp_path / "b.png")
    got = read_image(tmp_path / "b.png", sensor="TC255P")
    assert got.pixels.dtype == np.uint16 and np.array_equal(got.pixels, p16)
    for ext in ("gif", "tiff"):
        PILImage.fromarray(pix).save(tmp_path / f"c.{ext}")
        assert np.array_equal(read_image(tmp_path / f"c.{ext}", sensor="TC255P").pixels, pix)


def test_the_sensor_follows_from_the_image_size(tmp_path):
    """344 x 244 is a TC255P (10 um), 700 x 520 an ICX424 (7.4 um); another size is
    refused unless the sensor is named. Without a header an image gets the driver's
    bounds: TC255P left 20, top 1, right 343, bottom 243 (SPEC 4)."""
    for (rows, cols), pitch, name, bounds in (((244, 344), 10.0, "TC255P", (1, 20, 243, 343)),
                                              ((520, 700), 7.4, "ICX424", (1, 20, 519, 699))):
        PILImage.fromarray(np.full((rows, cols), 9, np.uint8)).save(tmp_path / "s.gif")
        got = read_image(tmp_path / "s.gif")
        assert (got.pitch_um, got.sensor, got.bounds) == (pitch, name, bounds)
    PILImage.fromarray(np.full((100, 120), 9, np.uint8)).save(tmp_path / "odd.gif")
    with pytest.raises(ImageFileError, match=r"odd.gif: 120 x 100 pixels .*--sensor"):
        read_image(tmp_path / "odd.gif")
    assert read_image(tmp_path / "odd.gif", sensor="ICX424").pitch_um == 7.4


def test_a_short_daq_file_is_filled_with_zeros(tmp_path):
    """The field drops a .daq file's trailing zero bytes; its reader fills them in."""
    pix = np.zeros((244, 344), np.uint8)
    pix[100, 200] = 77  # the last non-zero byte: 100 * 344 + 200 + 1 bytes are kept
    img = Image(pix, bounds=(1, 20, 243, 343))
    data = daq_bytes(img, short=True)
    assert len(data) == 100 * 344 + 201
    (tmp_path / "short.daq").write_bytes(data)
    got = read_image(tmp_path / "short.daq")
    assert got.pixels.shape == (244, 344) and got.pixels[100, 200] == 77
    assert np.array_equal(got.pixels[1:], pix[1:]) and got.bounds == (1, 20, 243, 343)
    header_only = struct.pack(">6h", 243, 343, 1, 20, 243, 343)
    (tmp_path / "dark.daq").write_bytes(header_only)  # an all-zero image, written short
    assert read_image(tmp_path / "dark.daq").pixels[1:].max() == 0


def test_row0_header_of_a_gif_or_png_is_read_when_consistent(tmp_path):
    """Row 0 of a field's GIF holds the .daq header: bytes 0-11 j_max i_max top left
    bottom right (big-endian int16), then the results string. Written out here."""
    pix = np.full((244, 344), 30, np.uint8)
    pix[0] = 0
    pix[0, :12] = np.frombuffer(struct.pack(">6h", 243, 343, 5, 40, 200, 300), np.uint8)
    pix[0, 12:15] = np.frombuffer(b"abc", np.uint8)
    PILImage.fromarray(pix).save(tmp_path / "h.gif")
    got = read_image(tmp_path / "h.gif")
    assert got.bounds == (5, 40, 200, 300) and got.results == "abc"
    pix[0, :12] = np.frombuffer(struct.pack(">6h", 99, 343, 5, 40, 200, 300), np.uint8)
    PILImage.fromarray(pix).save(tmp_path / "bad.gif")  # j_max does not match: ignored
    assert read_image(tmp_path / "bad.gif").bounds == (1, 20, 243, 343)


@settings(max_examples=150, deadline=None)
@given(st.integers(2, 40), st.integers(1, 40), st.integers(0, 2**32 - 1),
       st.sampled_from(list("*%#$&@")), st.floats(-50, 150, allow_nan=False))
def test_any_image_any_threshold(rows, cols, seed, sym, t):
    rng = np.random.default_rng(seed)
    pix = rng.integers(0, 256, (rows, cols)).astype(np.uint8)
    if rng.random() < 0.3:
        pix[:] = rng.integers(0, 256)  # flat images too
    a = find_spots(Image(pix), parse_threshold(f"{t:.3f} {sym}"), num_spots=3)
    for s in a.spots:
        top, left, bottom, right = s.bbox
        assert left * 10 <= s.x_um <= (right + 1) * 10 and top * 10 <= s.y_um <= (bottom + 1) * 10


def test_bad_threshold_strings():
    for bad in ("", "abc #", "10 ?", "10 # 5 >> 2", "10 # > 5", "10 # 5 > 2 3", "10 # #"):
        with pytest.raises(ValueError, match="expected the field's"):
            parse_threshold(bad)


def test_source_identification(rng):
    for deg in (0, 90, 180, 270):
        e = expected_pattern(deg)
        perm = rng.permutation(4)
        spots = e[perm] * 1.05 + [30.0, -20.0] + rng.normal(0, 2, (4, 2))
        assert np.array_equal(perm[identify_sources(spots, e)], np.arange(4))
    # three of four found: those three identified, the fourth -1, whichever is missing
    for deg in (0, 90, 180, 270):
        e = expected_pattern(deg)
        for gone in range(4):
            keep = [j for j in range(4) if j != gone]
            spots = e[keep] * 0.97 + [-40.0, 25.0] + rng.normal(0, 2, (3, 2))
            want = np.array([keep.index(j) if j != gone else -1 for j in range(4)])
            assert np.array_equal(identify_sources(spots, e), want), (deg, gone)
    with pytest.raises(SourceIdentificationError, match="three or four"):
        identify_sources(expected_pattern(0)[:2], expected_pattern(0))
    close = np.array([[0, 0], [1, 0], [100, 0], [0, 100]], float)  # sources 0 and 1 alike
    with pytest.raises(SourceIdentificationError, match="ambiguous"):
        identify_sources(close, close)
    with pytest.raises(SourceIdentificationError, match="do not match"):
        identify_sources(np.array([[0, 0], [100, 0], [200, 0], [300, 0]], float),
                         expected_pattern(0))
