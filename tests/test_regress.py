"""`bcam-lab regress` on the shipped reference set of two renders (no Mitsuba needed):
what moves when an image, the threshold or an outside analysis changes, the JUnit report,
bad input. The calibration sets' regressions are in test_reference_sets.py (slow)."""
import json
import os
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from virtual_bench.core.images import read_image, write_daq
from virtual_bench.core.spots import field_line, find_spots
from virtual_bench.lab.cli import main

SET = os.path.join(os.path.dirname(__file__), "data", "reference", "renders")
IMAGE = "default_o090_far_s7"


@pytest.fixture
def renders(tmp_path):
    folder = tmp_path / "renders"
    shutil.copytree(SET, folder)
    return folder


def _rim_pixel_changed(path, counts: int):
    """Raise the spot's pixel farthest from its centroid (along x) by counts; returns
    the centroid that the field's definition gives then, by hand: each pixel of the spot's
    box above threshold weighted by (value - threshold), the threshold unchanged."""
    img = read_image(path)
    s = find_spots(img, "10 #").spots[0]
    t, l, b, r = s.bbox
    box = img.pixels[t:b + 1, l:r + 1].astype(float)
    jj, ii = np.nonzero(box > s.threshold)
    k = np.argmax(np.abs((ii + l + 0.5) * img.pitch_um - s.x_um))
    img.pixels[t + jj[k], l + ii[k]] += counts
    write_daq(img, path)
    box[jj[k], ii[k]] += counts
    w = np.clip(box - s.threshold, 0, None)
    rows, cols = np.indices(box.shape)
    return np.array([((cols + l + 0.5) * w).sum(), ((rows + t + 0.5) * w).sum()]) \
        / w.sum() * img.pitch_um


def test_an_unchanged_set_passes(renders, capsys):
    assert main(["regress", str(renders)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[-1] == "PASS: 0 of 4 checks moved beyond their tolerance"


def test_one_pixel_30_counts_names_the_image_and_the_move(renders, capsys, tmp_path):
    """Exit 1; the image is named twice (its bytes, its spot) and the spot's move is the
    centroid of the changed pixels by hand; the JUnit report fails the same two cases and
    is the only file written."""
    want = _rim_pixel_changed(renders / "images" / f"{IMAGE}.daq", 30)
    before = sorted(os.listdir(renders / "images"))
    junit = tmp_path / "regress.xml"
    assert main(["regress", str(renders), "--junit", str(junit), "--json"]) == 1
    js = json.loads(capsys.readouterr().out)
    moved = {(c["kind"], c["name"]): c for c in js["moved"]}
    assert set(moved) == {("file", IMAGE), ("spot", IMAGE)}
    spot = moved[("spot", IMAGE)]
    assert np.allclose(spot["spot_um"], want, atol=1e-9)
    e = json.load(open(renders / "reference.json"))["images"][IMAGE]
    assert np.allclose(spot["moved_sigma"], (want - [e["spot"]["x_um"], e["spot"]["y_um"]])
                       / np.array(e["spread_um"]))
    root = ET.parse(junit).getroot()
    failed = [(c.get("classname"), c.get("name")) for c in root.iter("testcase")
              if c.find("failure") is not None]
    assert sorted(failed) == [("renders.file", IMAGE), ("renders.spot", IMAGE)]
    assert root.get("failures") == "2" and sorted(os.listdir(renders / "images")) == before


def test_another_threshold_moves_every_spot(renders, capsys):
    assert main(["regress", str(renders), "--threshold", "30 #", "--json"]) == 1
    js = json.loads(capsys.readouterr().out)
    spots = {c["name"]: c["spot_um"] for c in js["moved"] if c["kind"] == "spot"}
    assert set(spots) == {"ideal_o000_near_s5", IMAGE}
    for name, got in spots.items():
        s = find_spots(read_image(renders / "images" / f"{name}.daq"), "30 #").spots[0]
        assert got == [s.x_um, s.y_um]
    assert "threshold '30 #'" in js["analysis"]


def test_an_outside_analysis_from_field_lines(renders, tmp_path, capsys):
    """The field's text lines of the same images (here the lab's own, as `bcam-lab spots`
    prints them) pass; one spot moved by 0.1 um in the file is named; the 2-decimal
    rounding of the format is within the widened tolerance."""
    lines = []
    for name in ("ideal_o000_near_s5", IMAGE):
        a = find_spots(read_image(renders / "images" / f"{name}.daq"), "10 #")
        lines.append(field_line(f"{name}.daq", a, 1))
    spots = tmp_path / "spots.txt"
    spots.write_text("# from another program\n" + "\n".join(lines) + "\n")
    assert main(["regress", str(renders), "--spots-from", str(spots)]) == 0
    words = lines[1].split()
    words[1] = f"{float(words[1]) + 0.1:.2f}"
    spots.write_text(lines[0] + "\n" + " ".join(words) + "\n")
    capsys.readouterr()
    assert main(["regress", str(renders), "--spots-from", str(spots), "--json"]) == 1
    moved = json.loads(capsys.readouterr().out)["moved"]
    assert [(c["kind"], c["name"]) for c in moved] == [("spot", IMAGE)]
    assert abs(moved[0]["moved_um"][0] - 0.1) < 0.0051


@pytest.mark.parametrize("content, message", [
    ("ideal_o000_near_s5 1 2 3 4 5 6\n", "no line for 1 of the set's 2 images, the first "
                                          f"{IMAGE}"),
    ("ideal_o000_near_s5 1 2 3 x 5 6\n", "line 1: field peak of spot 1 is 'x', expected a number"),
    ("ideal_o000_near_s5 1 2 3 4 5\n", "line 1: 5 numbers after the image name, expected 6"),
])
def test_a_bad_spots_file_is_one_line_and_exit_2(renders, tmp_path, capsys, content, message):
    spots = tmp_path / "spots.txt"
    spots.write_text(content)
    assert main(["regress", str(renders), "--spots-from", str(spots)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(spots) in err and message in err, err


def test_bad_sets_and_options_exit_2(renders, tmp_path, capsys):
    assert main(["regress", str(tmp_path / "none")]) == 2
    assert "not a folder" in capsys.readouterr().err
    ref = renders / "reference.json"
    d = json.loads(ref.read_text())
    d["images"][IMAGE]["tolerance_um"] = "small"
    ref.write_text(json.dumps(d))
    assert main(["regress", str(renders)]) == 2
    err = capsys.readouterr().err
    assert f"field images.{IMAGE}.tolerance_um is 'small', expected 2 numbers" in err
    assert main(["regress", SET, "--threshold", "ten #"]) == 2
    assert "--threshold" in capsys.readouterr().err
    assert main(["regress", SET, "--junit", str(tmp_path / "no" / "x.xml")]) == 2
    assert not (tmp_path / "no").exists()


def test_reference_sets_refuses_bad_names_and_existing_folders(tmp_path, capsys):
    assert main(["reference-sets", "--out", str(tmp_path), "--sets", "default,nonsense"]) == 2
    err = capsys.readouterr().err
    assert "nonsense" in err and "ideal, default, figured, icx424, saturated, faint" in err
    (tmp_path / "default").mkdir()
    assert main(["reference-sets", "--out", str(tmp_path), "--sets", "default"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert os.listdir(tmp_path / "default") == []


def test_a_set_whose_threshold_or_sensor_code_is_malformed_is_refused_by_field(renders,
                                                                               capsys):
    """The set's own settings are bad input naming reference.json's field (exit 2): a
    threshold the analysis cannot read (was reported as --threshold, a flag not given) and
    a sensor code of no sensor (was a MOVED verdict, exit 1, from the refit's failure)."""
    ref = renders / "reference.json"
    good = json.loads(ref.read_text())
    d = json.loads(json.dumps(good))
    d["settings"]["threshold"] = "ten #"
    ref.write_text(json.dumps(d))
    assert main(["regress", str(renders)]) == 2
    err = capsys.readouterr().err
    assert f"{ref}: field settings.threshold: threshold 'ten #'" in err and "--threshold" \
        not in err, err
    for code in (7, "1", None, True):
        d = json.loads(json.dumps(good))
        d.update(kind="calibration", constants={}, fit={"sensor_code": code})
        ref.write_text(json.dumps(d))
        assert main(["regress", str(renders)]) == 2
        err = capsys.readouterr().err
        assert f"{ref}: field fit.sensor_code is {code!r}, expected a sensor code: +-1 " \
            "(TC255P), +-2 (ICX424)" in err, err
