"""How commands end (lab/exits.py): exit codes, one line, stdout holding only the result;
and the fits' refusals (solvers/checks.py) as the commands show them."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import hostile
from solvers.checks import FitRefusedError, check_data
from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.database import (apparatus_from_entry, calibration_text, read_database)
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.synthetic import synthetic_measurements
from virtual_bench.lab import cli
from virtual_bench.lab.fit import run_method


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def db(tmp_path, spots=None, ranges=None, name="d.txt"):
    app, cam = note_apparatus(), note_cameras()[0]
    if ranges is not None:
        app = Apparatus(balls_global=app.balls_global, ranges_z_mm=np.array(ranges),
                        sources_xy_mm=app.sources_xy_mm)
    meas = synthetic_measurements(cam, app, seed=2)[0] if spots is None else Measurements(spots)
    p = tmp_path / name
    p.write_text(calibration_text(app, meas, device_id="D", calibration_type="black_polar_fc",
                                  time_s=1, operator_name="me"))
    return p, meas


@pytest.mark.parametrize("spots,needle", [
    (np.zeros((2, 4, 4, 2)), "lie within 0 um of their mean"),  # F was 0.000015 mm, exit 0
    ("x1e6", "expected a finite image position within 100000 um"),  # F was 1.5e8 mm
    ("1e308", "spot number 1 of 64 is 1e+308"),  # LAPACK printed DLASCL on stdout
])
def test_nonsense_data_is_refused_by_name_and_stdout_stays_empty(tmp_path, capsys, spots, needle):
    good = db(tmp_path)[1].spots_um
    s = good * 1e6 if isinstance(spots, str) and spots == "x1e6" else spots
    if isinstance(spots, str) and spots == "1e308":
        s = good.copy()
        s[0, 0, 0, 0] = 1e308
    p, _ = db(tmp_path, spots=s, name="bad.txt")
    for method in ("analytic", "global", "joint", "field"):
        code, out, err = run(capsys, "fit", p, "--method", method, "--json")
        lines = err.splitlines()  # (spots beyond the sensor are warned about first)
        assert code == 2 and out == "" and needle in lines[-1], (method, err)
        assert lines[-1].startswith("bcam-lab: error: ") and all(
            ln.startswith("bcam-lab: warning: ") for ln in lines[:-1]), err


def test_equal_or_reversed_ranges_are_refused(tmp_path, capsys):
    app = note_apparatus()
    for ranges in ([app.ranges_z_mm[0]] * 2, app.ranges_z_mm[::-1]):
        bad = Apparatus(balls_global=app.balls_global, ranges_z_mm=np.array(ranges),
                        sources_xy_mm=app.sources_xy_mm)
        with pytest.raises(FitRefusedError, match="expected the far one beyond the near one"):
            check_data(bad, synthetic_measurements(note_cameras()[0], app, seed=1)[0])


def test_a_result_that_is_no_camera_is_refused(tmp_path):
    """Random spots inside the sensor: no camera fits them; the refusal names why."""
    rng = np.random.default_rng(1)
    meas = Measurements(rng.uniform(0, 3000, (2, 4, 4, 2)))
    for m in ("analytic", "global", "joint", "field"):
        with pytest.raises(FitRefusedError, match=f"^{m}: (no camera fits|no physical camera)"):
            run_method(m, note_apparatus(), meas)
    good = run_method("joint", note_apparatus(), synthetic_measurements(
        note_cameras()[0], note_apparatus(), seed=3)[0])
    assert 1 < good.diagnostics["condition_number"] < 1e3  # far inside the limit, 1e5


def test_an_apparatus_only_file_is_what_apparatus_takes(tmp_path):
    from virtual_bench.lab.apparatus_file import read_apparatus_file
    text = calibration_text(note_apparatus(), synthetic_measurements(
        note_cameras()[0], note_apparatus(), seed=1)[0], device_id="D",
        calibration_type="black_polar_fc", time_s=1, operator_name="cmm")
    p = tmp_path / "cmm.txt"
    p.write_text(text.split("\n\n")[0] + "\n")  # the apparatus entry alone, as a CMM gives it
    (entry,) = read_database(p)
    assert entry.title == "apparatus_measurement"
    got = read_apparatus_file(str(p))
    assert np.allclose(got.apparatus.to_numbers(), apparatus_from_entry(entry).to_numbers())
    assert got.rotation_sigma_mrad is None and "states no 1-sigma" in got.warnings[-1]


def test_exit_codes_of_faults_bugs_and_interrupts(capsys, monkeypatch, tmp_path):
    def boom(a):
        raise TypeError("a bug")
    monkeypatch.setattr(cli, "cmd_image", boom)
    code, out, err = run(capsys, "image", "x", "1", "2", "3")
    assert code == 1 and "internal error" in err and "TypeError: a bug" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    monkeypatch.setenv("BCAM_LAB_DEBUG", "1")
    with pytest.raises(TypeError):
        cli.main(["image", "x", "1", "2", "3"])
    monkeypatch.delenv("BCAM_LAB_DEBUG")

    def interrupted(a):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "cmd_image", interrupted)
    assert run(capsys, "image", "x", "1", "2", "3")[0] == 130
    assert run(capsys, "--help")[0] == 0


def test_stdout_holds_only_the_result_whatever_a_library_writes():
    """A library writing on the process's fd 1 (as LAPACK's DLASCL did) goes to stderr."""
    code = ("import os, sys; from virtual_bench.lab.exits import guarded\n"
            "with guarded():\n"
            "    os.write(1, b'DLASCL noise\\n'); print('the result')\n"
            "print('after')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.stdout == "the result\nafter\n" and "DLASCL noise" in p.stderr, p


def test_the_console_script_json_is_json_and_errors_are_one_line(tmp_path):
    p, _ = db(tmp_path)
    r = subprocess.run([*hostile.bcam_lab(), "fit", str(p), "--json"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and json.loads(r.stdout)["method"] == "joint"
    r = subprocess.run([*hostile.bcam_lab(), "spots", "--threshold", "1e999 #", str(p)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1
    assert os.path.exists(p)


IMAGE = "default_o090_far_s7"


def _edit(d, change):
    e = d["images"][IMAGE]
    if change == "spread":
        e["spread_um"] = 0.5
    elif change == "tolerance":
        e["tolerance_um"] = [1e308, 0.01]
    elif change == "nan":
        e["truth_um"] = [float("nan"), 1.0]
    elif change == "outside":
        e["file"] = "images/../../outside.daq"  # read from beside the set
    elif change == "digest":
        e["sha256"] = {"../x": "0" * 64}
    return d


@pytest.mark.parametrize("change, needle", [
    ("spread", f"images.{IMAGE}.spread_um is 0.5, expected 2 numbers"),
    ("tolerance", f"images.{IMAGE}.tolerance_um is [1e+308, 0.01], expected 2 numbers"),
    ("nan", f"images.{IMAGE}.truth_um is [nan, 1.0], expected 2 numbers"),
    ("outside", "expected a path inside the set's folder"),
    ("digest", "expected file names of images/ and their SHA-256"),
    ("deep", "unreadable"),
])
def test_a_reference_set_that_is_nonsense_is_refused_in_one_line(tmp_path, capsys, change,
                                                                  needle):
    """A set's reference.json is checked field by field before regress reads an image
    (the fuzz suite found a number for a list, JSON nested past the recursion limit and
    a tolerance whose rounding overflowed printing 'inf'); nothing is written."""
    import shutil
    folder = tmp_path / "set"
    shutil.copytree(hostile.REFERENCE_SET, folder)
    ref = folder / "reference.json"
    text = "[" * 5000 if change == "deep" else json.dumps(_edit(json.loads(ref.read_text()),
                                                                 change))
    ref.write_text(text)
    code, out, err = run(capsys, "regress", folder, "--json")
    assert (code, out) == (2, "") and err.count("\n") == 1 and needle in err, err
    assert "internal error" not in err and ref.read_text() == text


@pytest.mark.parametrize("value", ["inf", "nan", "1e300"])
def test_another_programs_spots_must_be_finite(tmp_path, capsys, value):
    """Another program's field lines (regress --spots-from): a number that is not finite
    (or that no pixel count can be) is refused naming the file, line and field."""
    spots = tmp_path / "spots.txt"
    lines = hostile.set_spots_text(hostile.REFERENCE_SET).splitlines()
    words = lines[0].split()
    words[3] = value  # the first spot's pixel count
    spots.write_text("\n".join([" ".join(words), *lines[1:]]) + "\n")
    code, out, err = run(capsys, "regress", hostile.REFERENCE_SET, "--spots-from", spots)
    assert (code, out) == (2, "") and err.count("\n") == 1, err
    assert f"field pixels of spot 1 is '{value}', expected a finite number" in err


def test_a_missing_render_extra_is_one_line_naming_the_install(tmp_path):
    """calibrate without Mitsuba and Dr.Jit (a base install): exit 1, one line
    that names the extra, nothing written."""
    code = ("import sys\nfor m in ('mitsuba', 'drjit'): sys.modules[m] = None\n"
            "from virtual_bench.lab.cli import main\n"
            f"sys.exit(main(['calibrate', '--out', {str(tmp_path / 'run')!r}, '--quick']))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bcam-lab[render]" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()


def test_version_and_the_resume_command_of_an_interrupt(capsys):
    from virtual_bench.lab.exits import resume_hint
    with pytest.raises(SystemExit) as e:
        cli.build_parser().parse_args(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("bcam-lab ")
    assert resume_hint("x", ["calibrate", "--out", "runs/a b", "--seed", "3"]).endswith(
        "bcam-lab calibrate --out 'runs/a b' --seed 3 --resume")
    assert resume_hint("x", ["fit", "f.txt"]) == "x"


def test_help_holds_examples_the_url_and_the_threshold_syntax(capsys):
    for argv, needles in ((["calibrate", "--help"], ["examples:", "lwdaq://", "driver=",
                                                      "exit codes"]),
                          (["spots", "--help"], ["threshold", "'#' average + t%", "N <"])):
        with pytest.raises(SystemExit) as e:
            cli.build_parser().parse_args(argv)
        out = capsys.readouterr().out
        assert e.value.code == 0 and all(n in out for n in needles), argv


def test_every_command_takes_json():
    sub = next(a for a in cli.build_parser()._actions
               if a.__class__.__name__ == "_SubParsersAction")
    lacking = [name for name, p in sub.choices.items()
               if "--json" not in {o for a in p._actions for o in a.option_strings}]
    assert lacking == []


def test_an_error_line_escapes_what_does_not_print_and_is_cut_short(capsys):
    """A pasted escape sequence reaches the terminal as text, and a 100 kB flag value is
    named in a line of at most MAX_LINE characters."""
    from virtual_bench.lab.exits import MAX_LINE
    code, out, err = run(capsys, "calibrate", "--errors", "all,\x1b[31mred", "--out", "o")
    assert code == 2 and "\x1b" not in err and "\\x1b[31mred" in err and err.count("\n") == 1
    code, out, err = run(capsys, "calibrate", "--errors", "x" * 100000, "--out", "o")
    assert code == 2 and len(err.rstrip("\n")) <= MAX_LINE + len("bcam-lab: error: ")
    assert err.rstrip().endswith("(cut short)")
