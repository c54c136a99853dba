"""bcam-lab's commands, in-process and once through the installed console script."""
import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from virtual_bench.core.apparatus import Measurements
from virtual_bench.core.database import calibration_text
from virtual_bench.lab.cli import main
from virtual_bench.core.note_bench import note_apparatus
from virtual_bench.core.synthetic import synthetic_measurements

from solver_data import table5_like_camera

KEYS = {"method", "device_id", "pivot_mm", "axis_mrad", "ccd_to_pivot_mm", "ccd_rotation_mrad",
        "distortion", "sigma", "rms_residual_um", "camera_string"}


def write_cal(path, cam, ctype, device_id="B77"):
    app = note_apparatus()
    meas, _ = synthetic_measurements(cam, app, seed=5, block_offset_mm=(0.2, -0.1))
    path.write_text(calibration_text(app, meas, device_id=device_id, calibration_type=ctype,
                                     time_s=1700000000, operator_name="me"))
    return path


@pytest.fixture
def calfile(tmp_path, rng):
    cam = table5_like_camera(rng)
    return write_cal(tmp_path / "cal.txt", cam, "black_polar_fc"), cam


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("method", ["analytic", "global", "joint"])
def test_fit_json(capsys, calfile, method):
    p, cam = calfile
    code, out, _ = run(capsys, "fit", p, "--method", method, "--json")
    assert code == 0
    js = json.loads(out)
    assert KEYS <= set(js) and js["method"] == method and js["device_id"] == "B77"
    got = np.array([*js["pivot_mm"], *js["axis_mrad"], js["ccd_to_pivot_mm"],
                    js["ccd_rotation_mrad"], *js["distortion"]])
    assert np.allclose(got, cam.constants(), atol=1e-4)  # the file holds 0.1 nm digits
    assert set(js["sigma"]) == {"pivot_mm", "axis_mrad", "ccd_to_pivot_mm", "ccd_rotation_mrad",
                                "distortion"}
    assert js["camera_string"].split()[0] == "B77" and len(js["camera_string"].split()) == 9


def test_the_calibration_type_gives_the_sensor(capsys, tmp_path, rng):
    """An ICX424 camera's file (type icx424_fc) fits as an ICX424 without --sensor-code;
    a contradicting --sensor-code is an error; an unknown type is warned about."""
    cam = table5_like_camera(rng).with_(sensor_code=2)
    p = write_cal(tmp_path / "icx.txt", cam, "icx424_fc")
    code, out, err = run(capsys, "fit", p, "--json")
    js = json.loads(out)
    assert code == 0 and js["sensor_code"] == 2 and err == ""
    assert np.allclose(js["axis_mrad"], cam.axis_mrad, atol=1e-4)
    assert js["camera_string"].split()[6] == "2"
    code, out, err = run(capsys, "fit", p, "--sensor-code", "1")
    assert code == 2 and "contradict" in err and err.count("\n") == 1
    rear = write_cal(tmp_path / "rear.txt", table5_like_camera(rng).with_(sensor_code=-1),
                     "black_polar_rc")
    code, out, _ = run(capsys, "fit", rear, "--json")
    assert code == 0 and json.loads(out)["sensor_code"] == -1
    old = write_cal(tmp_path / "old.txt", table5_like_camera(rng), "bcam_camera")
    code, out, err = run(capsys, "fit", old, "--json")
    assert code == 0 and "'bcam_camera' is not a calibration type this lab knows" in err
    # spots beyond a TC255P's 3440 x 2440 um (an ICX424's, 5180 x 3848) are named
    spots = synthetic_measurements(cam, note_apparatus(), seed=5)[0].spots_um.copy()
    spots[0, 0, 0, 0] = 4500.0
    (tmp_path / "wide.txt").write_text(calibration_text(
        note_apparatus(), Measurements(spots), device_id="W", calibration_type="x",
        time_s=0, operator_name="me"))
    code, _, err = run(capsys, "fit", tmp_path / "wide.txt", "--sensor-code", "2")
    assert code == 0 and "outside" not in err
    code, _, err = run(capsys, "fit", tmp_path / "wide.txt", "--sensor-code", "1")
    assert "1 spots lie outside a TC255P (3440 x 2440 um)" in err


def test_a_database_written_by_the_field_fits(capsys, tmp_path, rng):
    """The field's layout written out: a comment, two apparatus measurements with
    measurement_time, two cameras, the wanted one calibrated twice."""
    cam = table5_like_camera(rng)
    app = note_apparatus()
    meas, _ = synthetic_measurements(cam, app, seed=6, block_offset_mm=(0.1, 0.2))
    other, _ = synthetic_measurements(table5_like_camera(rng), app, seed=7)
    a = " ".join(f"{v:.6f}" for v in app.to_numbers())
    m = " ".join(f"{v:.3f}" for v in meas.to_numbers())
    o = " ".join(f"{v:.3f}" for v in other.to_numbers())
    text = f"""{{Calibration database}}
apparatus_measurement:
calibration_type: black_polar_fc
apparatus_version: 3
measurement_time: 1100000000
operator_name: alice
data: {a}
end.
device_calibration:
device_id: 20MABNDA000101
calibration_type: black_polar_fc
apparatus_version: 3
calibration_time: 1100000500
operator_name: alice
data: {o}
end.
device_calibration: {{the camera we want, first calibration}}
device_id: 20MABNDA000102
calibration_type: black_polar_fc
apparatus_version: 3
calibration_time: 1100000600
operator_name: alice
data: {o}
end.
device_calibration: {{and again, later}}
device_id: 20MABNDA000102
calibration_type: black_polar_fc
apparatus_version: 3
calibration_time: 1100000900
operator_name: bob
data: {m}
end.
"""
    (tmp_path / "field.txt").write_text(text)
    code, out, err = run(capsys, "fit", tmp_path / "field.txt", "--device-id", "20MABNDA000102",
                         "--json")
    js = json.loads(out)
    assert code == 0 and "using the latest (1100000900)" in err
    got = np.array([*js["pivot_mm"], *js["axis_mrad"], js["ccd_to_pivot_mm"]])
    assert np.allclose(got, cam.constants()[:6], atol=2e-3)


def test_fit_gives_the_fields_camera_string_from_a_seven_constant_fit(capsys, calfile):
    p, cam = calfile
    code, out, _ = run(capsys, "fit", p, "--method", "field", "--json")
    js = json.loads(out)
    assert code == 0 and js["distortion"] == [0.0, 0.0] and js["method"] == "field"
    assert js["rms_residual_um"] > 0.1  # the camera has D: the seven constants fit worse
    code, out, _ = run(capsys, "fit", p)
    line = [ln for ln in out.splitlines() if ln.startswith("camera string")][0]
    assert "seven constants, D = 0" in line and line.split(": ")[-1] == js["camera_string"]


def test_fit_table_and_compare(capsys, calfile):
    p, _ = calfile
    code, out, _ = run(capsys, "fit", p, "--method", "global")
    assert code == 0
    for row in ("0 ", "90 ", "180 ", "270 ", "Vertical", "Horizontal", "Average", "Error"):
        assert any(line.startswith(row) for line in out.splitlines()), row
    code, out, _ = run(capsys, "compare", p)
    assert code == 0 and "difference" in out


def test_image_and_bearing_agree_with_the_library(capsys, tmp_path, calfile):
    p, cam = calfile
    s = cam.to_string(with_distortion=True)
    code, out, _ = run(capsys, "image", s, 12.0, 20.0, 1500.0)
    x, y = map(float, out.split())
    assert code == 0 and np.allclose([x, y], cam.image_of(np.array([12.0, 20.0, 1500.0])), atol=1e-4)
    code, out, _ = run(capsys, "bearing", s, x, y, "--json")
    js = json.loads(out)
    v = np.array([12.0, 20.0, 1500.0]) - np.array(js["pivot_mm"])
    assert np.allclose(np.array(js["direction"]), v / np.linalg.norm(v), atol=1e-7)
    # a constants JSON file from fit --json works as CAMERA too
    code, out, _ = run(capsys, "fit", p, "--json")
    cj = tmp_path / "c.json"
    cj.write_text(out)
    code, out, _ = run(capsys, "image", cj, 12.0, 20.0, 1500.0)
    assert code == 0 and np.allclose(list(map(float, out.split())), [x, y], atol=1e-3)


@pytest.mark.parametrize("argv,needle", [
    (["fit", "missing.txt"], "cannot read"),
    (["fit", "{cal}", "--method", "bogus"], "invalid choice"),
    (["fit", "{cal}", "--sensor-code", "9"], "not a sensor code"),
    (["fit", "{cal}", "--device-id", "nobody"], "no device_calibration with device_id 'nobody'"),
    (["image", "P1 1 2 3", "1", "2", "3"], "fields"),
    (["image", "P1 0 0 0 0 0 1 100 0", "a", "2", "3"], "X is 'a'"),
    (["bearing", "P1 0 0 0 0 0 1 100 0", "1", "nan"], "finite"),
    (["calibrate-model", "--camera-id", "99", "--out", "{out}"], "unknown camera"),
    # checked before anything is rendered: the default bench's camera is a TC255P
    (["calibrate", "--calibration-type", "icx424_fc", "--out", "{out}"], "contradict"),
    (["calibrate", "--sensor-code", "2", "--out", "{out}"], "they contradict"),
    (["calibrate", "--device-id", "a b", "--out", "{out}"], "--device-id 'a b': expected one word"),
    (["calibrate", "--append-to", "{dir}", "--out", "{out}"], "a folder"),
    (["calibrate", "--errors", "all,-cmmm", "--out", "{out}"],
     "error term 'cmmm': expected one of all, none, spot_noise"),
    (["calibrate", "--jobs", "0", "--out", "{out}"], "--jobs 0: expected"),
    (["calibrate", "--errors=,", "--out", "{out}"], "expected a comma list"),
    # argparse takes '--' as the options' end and gives the option an empty list
    (["calibrate", "--errors=--", "--out", "{out}"], "'--' is not a value of --errors"),
    (["calibrate", "--seed=--", "--out", "{out}"], "'--' is not a value of --seed"),
    # every path checks them, though only the virtual bench's uses them
    (["calibrate", "--camera", "replay:{dir}", "--errors", "bogus", "--out", "{out}"],
     "--errors bogus: switches the virtual bench's error model"),
    (["calibrate-block", "--camera", "replay:{dir}", "--errors", "all", "--out", "{out}"],
     "the camera replay:"),
    (["calibrate", "--camera", "replay:{dir}", "--budget-draws", "0", "--out", "{out}"],
     "--budget-draws 0: expected"),
    (["calibrate", "--apparatus", "{cal}", "--jobs", "0", "--out", "{out}"], "--jobs 0"),
])
def test_bad_input_exits_2_with_one_line(capsys, tmp_path, calfile, argv, needle):
    argv = [a.replace("{cal}", str(calfile[0])).replace("{out}", str(tmp_path / "o"))
            .replace("{dir}", str(tmp_path)) for a in argv]
    before = sorted(os.listdir(tmp_path))
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert needle in err and err.count("\n") == 1
    assert sorted(os.listdir(tmp_path)) == before  # nothing written


def test_calibrate_model_records_who_and_what_and_appends(capsys, tmp_path, calfile):
    db, _ = calfile
    before = db.read_bytes()
    code, out, _ = run(capsys, "calibrate-model", "--out", tmp_path / "m", "--device-id",
                       "20MABNDA000789", "--operator", "jdoe", "--calibration-type",
                       "black_polar_fc", "--append-to", db)
    assert code == 0
    text = (tmp_path / "m" / "calibration.txt").read_text()
    for line in ("device_id: 20MABNDA000789", "operator_name: jdoe",
                 "calibration_type: black_polar_fc"):
        assert line in text.splitlines()
    assert re.search(r"^calibration_time: \d{9,}$", text, re.M)  # UNIX seconds, one word
    assert db.read_bytes().startswith(before)
    code, out, _ = run(capsys, "fit", db, "--device-id", "20MABNDA000789", "--json")
    assert code == 0 and json.loads(out)["device_id"] == "20MABNDA000789"
    code, out, err = run(capsys, "calibrate-model", "--out", tmp_path / "n", "--operator",
                         "J Smith")
    assert code == 2 and "--operator 'J Smith': expected one word" in err
    assert not (tmp_path / "n").exists()
    code, out, err = run(capsys, "calibrate-model", "--out", tmp_path / "n",
                         "--calibration-type", "icx424_fc")  # the note's cameras: TC255P
    assert code == 2 and "contradict" in err


def test_calibrate_model_writes_a_session(capsys, tmp_path):
    out_dir = tmp_path / "s"
    code, out, _ = run(capsys, "calibrate-model", "--out", out_dir, "--seed", 3, "--json")
    js = json.loads(out)
    assert code == 0 and js["seed"] == 3
    for f in ("calibration.txt", "truth.json", "analytic.json", "global.json", "joint.json",
              "summary.json"):
        assert (out_dir / f).is_file(), f
    for m in ("analytic", "global", "joint"):  # "field" has D = 0 against a true D
        z = np.abs(js["methods"][m]["error_in_sigma"])
        assert np.all(z[np.isfinite(z)] < 6), (m, z)
    # the session's database file fits with the field-format reader again
    code, out, _ = run(capsys, "fit", out_dir / "calibration.txt", "--json")
    assert code == 0 and json.loads(out)["device_id"] == "BCAM41"


def test_console_script(calfile):
    exe = shutil.which("bcam-lab") or os.path.join(os.path.dirname(sys.executable), "bcam-lab")
    r = subprocess.run([exe, "fit", str(calfile[0]), "--json"], capture_output=True, text=True)
    assert r.returncode == 0 and json.loads(r.stdout)["method"] == "joint"
    r = subprocess.run([exe, "fit", "/nonexistent/cal.txt"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_spots_command(capsys, tmp_path):
    from virtual_bench.core.images import Image, write_daq
    pix = np.full((30, 40), 10, np.uint8)
    pix[10:13, 5:8] = 90
    pix[20:22, 30:33] = 60
    write_daq(Image(pix), tmp_path / "a.daq")
    write_daq(Image(np.full((30, 40), 10, np.uint8)), tmp_path / "empty.daq")
    code, out, err = run(capsys, "spots", tmp_path / "a.daq")
    assert code == 2 and "40 x 30 pixels" in err and "--sensor" in err
    code, out, err = run(capsys, "spots", tmp_path / "a.daq", tmp_path / "empty.daq",
                         "--threshold", "20 *", "--json", "--sensor", "TC255P")
    js = json.loads(out)
    assert code == 0 and len(js) == 2 and len(js[0]) == 2 and js[1] == []
    assert set(js[0][0]) == {"x_um", "y_um", "num_pixels", "peak", "accuracy_um", "threshold"}
    assert np.isclose(js[0][0]["x_um"], 65.0) and np.isclose(js[0][0]["y_um"], 115.0)
    assert "no spot" in err
    code, out, _ = run(capsys, "spots", tmp_path / "a.daq", "--threshold", "20 *",
                       "--sensor", "TC255P")
    # the field's line: per spot x, y, pixels, peak, accuracy, threshold (hand-computed)
    assert out == "a.daq 65.00 115.00 9 90 0.000 20 315.00 210.00 6 60 0.000 20\n"
    code, out, _ = run(capsys, "spots", tmp_path / "a.daq", "--threshold", "20 *",
                       "--sensor", "ICX424", "--num-spots", "3")
    # 7.4 um pixels: x = 6.5 * 7.4, y = 11.5 * 7.4; the third spot is missing
    assert out == ("a.daq 48.10 85.10 9 90 0.000 20 233.10 155.40 6 60 0.000 20 "
                   "-1.00 -1.00 0 0 -1.000 0\n")
    (tmp_path / "bad.daq").write_bytes(b"\x00\x01")
    code, out, err = run(capsys, "spots", tmp_path / "bad.daq", "--sensor", "TC255P")
    assert code == 2 and out == "" and "bad.daq" in err and err.count("\n") == 1
    code, _, err = run(capsys, "spots", tmp_path / "a.daq", "--threshold", "5 ?",
                       "--sensor", "TC255P")
    assert code == 2 and "--threshold" in err


def test_fit_and_compare_take_every_device_of_several_files(capsys, tmp_path, rng):
    """Two devices in one file and a third in another: one result each, each its own
    camera (each fit against the constants it was made from), and --device-id picks one."""
    cams = [table5_like_camera(rng) for _ in range(3)]
    a = tmp_path / "a.txt"
    a.write_text(write_cal(tmp_path / "x.txt", cams[0], "black_polar_fc", "B1").read_text()
                 + write_cal(tmp_path / "y.txt", cams[1], "black_polar_fc", "B2").read_text())
    b = write_cal(tmp_path / "b.txt", cams[2], "black_polar_fc", "B3")
    code, out, _ = run(capsys, "fit", a, b, "--json")
    js = json.loads(out)
    assert code == 0 and [r["device_id"] for r in js] == ["B1", "B2", "B3"]
    assert [r["file"] for r in js] == [str(a), str(a), str(b)]
    for r, cam in zip(js, cams):
        assert np.isclose(r["ccd_to_pivot_mm"], cam.constants()[5], atol=1e-4)
    code, out, _ = run(capsys, "fit", a, "--device-id", "B2", "--json")
    assert code == 0 and json.loads(out)["device_id"] == "B2"
    code, out, _ = run(capsys, "compare", a, "--json")
    assert code == 0 and [r["device_id"] for r in json.loads(out)] == ["B1", "B2"]
    code, _, err = run(capsys, "fit", a, "--device-id", "B9")
    assert code == 2 and "B9" in err and len(err.strip().splitlines()) == 1


def test_camera_takes_the_json_files_the_lab_writes(capsys, tmp_path, rng):
    """CAMERA as fit --json's object, its list (FILE#DEVICE) and a session's constants.json
    (FILE#METHOD, default joint): each gives the image of the camera it holds."""
    cams = [table5_like_camera(rng) for _ in range(2)]
    a = tmp_path / "a.txt"
    a.write_text(write_cal(tmp_path / "x.txt", cams[0], "black_polar_fc", "B1").read_text()
                 + write_cal(tmp_path / "y.txt", cams[1], "black_polar_fc", "B2").read_text())
    _, out, _ = run(capsys, "fit", a, "--json")
    (tmp_path / "list.json").write_text(out)
    fits = json.loads(out)
    (tmp_path / "constants.json").write_text(json.dumps(
        {"seed": 1, "methods": {"analytic": fits[0], "joint": fits[1]}}))
    p = np.array([1.0, 2.0, 3000.0])

    def image(camera):
        code, out, err = run(capsys, "image", camera, *p, "--json")
        assert code == 0, err
        return np.array([json.loads(out)["x_um"], json.loads(out)["y_um"]])
    want = [c.image_of(p) for c in cams]
    assert np.allclose(image(f"{tmp_path / 'list.json'}#B2"), want[1], atol=0.05)
    assert np.allclose(image(str(tmp_path / "constants.json")), want[1], atol=0.05)
    assert np.allclose(image(f"{tmp_path / 'constants.json'}#analytic"), want[0], atol=0.05)
    code, _, err = run(capsys, "image", str(tmp_path / "list.json"), *p)
    assert code == 2 and "B1, B2" in err


def test_commands_run_with_one_blas_thread(monkeypatch):
    """`bcam-lab` runs each command with this process's BLAS on one thread (as Dask's
    workers have it), and gives the threads back after."""
    from threadpoolctl import threadpool_info

    from virtual_bench.lab import cli

    def blas_threads():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    seen = []

    class Args:
        @staticmethod
        def run(_args):
            seen.append(blas_threads())
            return 0

    class Parser:
        @staticmethod
        def parse_args(_argv):
            return Args()

    monkeypatch.setattr(cli, "build_parser", Parser)
    before = blas_threads()
    assert cli.main(["anything"]) == 0
    assert seen and seen[0] and all(n == 1 for n in seen[0])
    assert blas_threads() == before
