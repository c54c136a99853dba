"""Reference sets of whole calibrations and `bcam-lab regress` on them (slow: the default
set is rendered once for the module, with 2 spread seeds, ~1-2 minutes).

The issue's done-when: `bcam-lab reference-sets --out sets` then `bcam-lab regress
sets/default` exits 0; one pixel changed by 30 counts, or the analysis's threshold, makes
it exit 1 and name the image and the constants that moved."""
import json
import shutil

import numpy as np
import pytest

from virtual_bench.core.database import load_calibration
from virtual_bench.core.images import read_image
from virtual_bench.core.spots import field_line, find_spots
from virtual_bench.lab.cli import main
from virtual_bench.lab.reference_sets import load_reference
from virtual_bench.lab.regress import regress, text_report

from test_regress import _rim_pixel_changed

pytestmark = pytest.mark.slow
FAR = "data_far_o000_s5"
METHODS = {"analytic", "global", "joint", "field"}


@pytest.fixture(scope="module")
def default_set(tmp_path_factory, mitsuba_variant):
    out = tmp_path_factory.mktemp("sets")
    assert main(["reference-sets", "--out", str(out), "--sets", "default",
                 "--spread-seeds", "2"]) == 0
    return out / "default"


def test_a_set_is_a_complete_calibration_session(default_set):
    """Every image in .daq, 16-bit PNG and sidecar; the database file reads back (the
    field's format) with the session's 64 numbers; the expected spots are the field's
    analysis of the stored images; the expected constants are the session's fits."""
    ref = load_reference(str(default_set))
    cal = json.load(open(default_set / "calibration.json"))
    assert len(ref.images) == len(cal["plan"]) == 93
    for name, e in ref.images.items():
        for ext in (".daq", ".png", ".json"):
            assert (default_set / "images" / (name + ext)).is_file()
        assert read_image(default_set / "images" / f"{name}.png").pixels.dtype == np.uint16
        assert cal["spots"][name] == [e["spot"]["x_um"], e["spot"]["y_um"]]
    _, meas, _, dev = load_calibration(str(default_set / "calibration.txt"))
    assert np.allclose(meas.to_numbers(), cal["measurements_um"], atol=5.1e-5)  # 4 decimals
    consts = json.load(open(default_set / "constants.json"))
    for m in METHODS:
        assert ref.data["constants"][m]["F"]["expected"] == consts["methods"][m]["ccd_to_pivot_mm"]
        assert ref.data["constants"][m]["F"]["truth"] == consts["truth"]["camera"]["ccd_to_pivot_mm"]
    s = ref.data["stamp"]
    assert s["variant"].startswith("llvm") and s["jit_target"]["vector_width"] in (4, 8, 16)


def test_regress_passes_and_names_a_30_count_pixel(default_set, tmp_path, capsys):
    assert main(["regress", str(default_set)]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("PASS: 0 of ")
    folder = tmp_path / "default"
    shutil.copytree(default_set, folder)
    want = _rim_pixel_changed(folder / "images" / f"{FAR}.daq", 30)
    assert main(["regress", str(folder), "--json"]) == 1
    moved = json.loads(capsys.readouterr().out)["moved"]
    assert {(c["kind"], c["name"]) for c in moved if c["kind"] in ("file", "spot")} == \
        {("file", FAR), ("spot", FAR)}
    spot = next(c for c in moved if c["kind"] == "spot")
    assert np.allclose(spot["spot_um"], want, atol=1e-9)
    constants = [c["name"] for c in moved if c["kind"] == "constant"]
    assert {n.split()[0] for n in constants} == METHODS, constants
    for c in moved:
        if c["kind"] == "constant":
            assert abs(c["moved"]) > c["tolerance"] and np.isclose(
                c["moved_sigma"], c["moved"] / c["spread"])


def test_a_sensor_code_of_another_sensor_than_the_sets_is_bad_input(default_set, tmp_path,
                                                                   capsys):
    """fit.sensor_code 2 (ICX424) in a TC255P set: the set's own files disagree, which is
    bad input (exit 2), not a regression that moved (the refit's failure was MOVED)."""
    folder = tmp_path / "default"
    shutil.copytree(default_set, folder)
    d = json.load(open(folder / "reference.json"))
    d["fit"]["sensor_code"] = 2
    (folder / "reference.json").write_text(json.dumps(d))
    assert main(["regress", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "sensor code +2 is not the bench's camera's sensor (TC255P, 1)" in err, err


def test_another_threshold_moves_spots_and_constants(default_set, capsys):
    assert main(["regress", str(default_set), "--threshold", "20 #"]) == 1
    out = capsys.readouterr().out
    assert "MOVED spot data_near_o000_s5" in out and "MOVED constant joint " in out
    img = read_image(default_set / "images" / "data_near_o000_s5.daq")
    s = find_spots(img, "20 #").spots[0]
    reg = regress(load_reference(str(default_set)), threshold="20 #")
    got = next(c for c in reg.checks if c.kind == "spot" and c.name == "data_near_o000_s5")
    assert got.values["spot_um"] == [s.x_um, s.y_um]


def test_an_outside_analysis_of_the_same_images(default_set, tmp_path):
    """`bcam-lab spots` lines of every image (the field's format, 2 decimals) pass."""
    lines = [field_line(f"{n}.daq", find_spots(read_image(default_set / e["file"]), "10 #"), 1)
             for n, e in load_reference(str(default_set)).images.items()]
    spots = tmp_path / "spots.txt"
    spots.write_text("\n".join(lines) + "\n")
    assert main(["regress", str(default_set), "--spots-from", str(spots)]) == 0


def test_the_sets_images_render_again(default_set):
    """Every image of the calibration rendered again from its sidecar and the set's truth
    (where the camera sat, the stage's scale): the same bytes on this machine."""
    from virtual_bench.lab.rerender import render_checks
    reg = regress(load_reference(str(default_set)), render_checks=render_checks)
    assert reg.passed, text_report(reg)
    renders = [c for c in reg.checks if c.kind == "render"]
    assert len(renders) == 93 and all(c.detail == "the same bytes" for c in renders)
