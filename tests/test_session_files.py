"""Folders the lab wrote, given back to it damaged (a third fuzz round): a FIFO, a device
or a link in place of one of their files is refused by name, never read until it blocks
or fills the memory, never written through; a sidecar's numbers are checked."""
import json
import os
import shutil

import pytest

from hardware.replay import ReplayCamera, ReplayError
from model_camera import ModelCamera
from virtual_bench.core.images import ImageFileError, read_image
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.lab.acquire import acquire
from virtual_bench.lab.cli import main
from virtual_bench.lab.outdir import LOCK_FILE, OutDirError, claim
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.session import Session, SessionError
from virtual_bench.lab.studies.spec import SweepError
from virtual_bench.lab.studies.table import load_rows

PLAN = acquisition_plan()
DATA = PLAN[-1].name  # a data image of the plan


@pytest.fixture(scope="module")
def _taken(tmp_path_factory):
    """One session of the model camera's images, acquired once for the module."""
    root = str(tmp_path_factory.mktemp("taken") / "s")
    s = Session.open(root, {"seed": 1}, resume=False)
    acquire(ModelCamera(note_cameras()[0], note_apparatus(), seed=7), s, PLAN)
    s.close()
    return root


@pytest.fixture
def session(_taken, tmp_path):
    """A copy of that session, for one test to damage."""
    root = str(tmp_path / "s")
    shutil.copytree(_taken, root, symlinks=True)
    return root


def _fifo_in_place(path):
    os.remove(path)
    os.mkfifo(path)


@pytest.mark.parametrize("which", ["session.json", "sidecar", "image"])
def test_a_resumed_session_refuses_a_fifo_in_place_of_its_files(session, no_hang, which):
    path = {"session.json": os.path.join(session, "session.json"),
            "sidecar": os.path.join(session, "images", DATA + ".json"),
            "image": os.path.join(session, "images", DATA + ".daq")}[which]
    _fifo_in_place(path)
    with pytest.raises(SessionError, match="FIFO"):
        Session.open(session, {"seed": 1}, resume=True)


def test_a_replay_refuses_a_fifo_sidecar_and_a_fifo_image(session, no_hang):
    _fifo_in_place(os.path.join(session, "images", DATA + ".daq"))
    cam = ReplayCamera(session)
    shot = PLAN[-1]
    with pytest.raises(ReplayError, match="FIFO"):
        cam.take_image(shot=shot.name, orientation_deg=shot.orientation_deg,
                       range_name=shot.range_name, source_ids=[shot.source_id])
    _fifo_in_place(os.path.join(session, "images", DATA + ".json"))
    with pytest.raises(ReplayError, match="FIFO"):
        ReplayCamera(session)


def test_a_session_header_that_is_a_broken_link_is_refused_not_replaced(session):
    header = os.path.join(session, "session.json")
    os.remove(header)
    os.symlink("session.json", header)  # a loop
    with pytest.raises(SessionError, match="unreadable session header"):
        Session.open(session, {"seed": 1}, resume=True)
    assert os.path.islink(header)


def test_the_lock_is_never_written_through_a_link_or_into_a_fifo(tmp_path):
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "session.json").write_text("{}")
    user = tmp_path / "user.txt"
    user.write_text("mine\n")
    os.symlink(user, folder / LOCK_FILE)
    with pytest.raises(OutDirError, match="not a regular file"):
        claim(str(folder), "session", resume=True)
    assert user.read_text() == "mine\n"
    os.remove(folder / LOCK_FILE)
    os.mkfifo(folder / LOCK_FILE)
    with pytest.raises(OutDirError, match="not a regular file"):
        claim(str(folder), "report")


def test_report_refuses_a_figures_link_and_leaves_no_lock(tmp_path, capsys):
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "session.json").write_text("{}")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "constants.png").write_bytes(b"my figure")
    os.symlink(mine, folder / "figures")
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "figures is not the session's own folder" in err and len(err.splitlines()) == 1
    assert (mine / "constants.png").read_bytes() == b"my figure"
    os.remove(folder / "figures")
    assert main(["report", str(folder)]) == 2  # no job.json: refused before the lock
    assert capsys.readouterr().err.count("\n") == 1
    assert sorted(os.listdir(folder)) == ["session.json"]


@pytest.mark.parametrize("pitch", [0.0, -10.0, float("nan"), 1e9])
def test_a_sidecars_pitch_must_be_a_sensors(session, pitch):
    with pytest.raises(ImageFileError, match="pixel pitch"):
        read_image(os.path.join(session, "images", DATA + ".daq"), pitch_um=pitch)


@pytest.mark.parametrize("rows", [{"a": 1}, [1, 2, 3], [{"x": 1}], "fifo"])
def test_a_sweeps_rows_file_must_hold_rows(tmp_path, no_hang, rows):
    path = tmp_path / "t_model.json"
    if rows == "fifo":
        os.mkfifo(path)
    else:
        path.write_text(json.dumps(rows))
    with pytest.raises(SweepError, match="t_model.json"):
        load_rows(str(tmp_path), ["t"], ["model"])


def test_regress_refuses_a_fifo_given_as_spots(tmp_path, capsys, no_hang):
    ref = os.path.join(os.path.dirname(__file__), "data", "reference", "renders")
    os.mkfifo(tmp_path / "spots.txt")
    assert main(["regress", ref, "--spots-from", str(tmp_path / "spots.txt")]) == 2
    err = capsys.readouterr().err
    assert "FIFO" in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("name,text,needle", [
    ("calibration.json", '{"rotation_bias_mrad": NaN}', "NaN is not a finite number"),
    ("job.json", '{"seed": 1e400}', "1e400 is not a finite number"),
    ("constants.json", '{"x": -Infinity}', "-Infinity is not a finite number"),
    ("calibration.json", '{"rotation_bias_mrad": -1e308}', "-1e308 is beyond +-1e+100"),
    ("job.json", '{"seed": 1' + "0" * 150 + '}', "1" + "0" * 39 + "... (151 digits) is beyond"),
])
def test_result_files_with_a_number_the_lab_never_writes_are_refused(tmp_path, capsys, name,
                                                                    text, needle):
    """The lab writes null for a non-finite number (core.atomic.jsonable): a NaN, an
    Infinity, an overflowing number or one far beyond any the lab writes (1e308, an
    integer of 151 digits) is a damaged file, refused by name, never printed."""
    for f in ("job.json", "calibration.json", "constants.json"):
        (tmp_path / f).write_text("{}")
    (tmp_path / "session.json").write_text("{}")
    (tmp_path / name).write_text(text)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{name}: unreadable: {needle}" in err and len(err.splitlines()) == 1, err


def test_a_sidecar_whose_spot_is_not_an_object_is_refused_on_resume(session):
    side = os.path.join(session, "images", DATA + ".json")
    meta = json.load(open(side))
    meta["spot"] = [1]
    with open(side, "w") as f:
        json.dump(meta, f)
    with pytest.raises(SessionError, match="its spot is not an object"):
        Session.open(session, {"seed": 1}, resume=True)


@pytest.mark.parametrize("number", ["\u0668\u0665\u0660.6844", "\uff18\uff15\uff10", "8_50.6844"])
def test_a_database_number_is_ascii_as_the_field_writes_it(tmp_path, number):
    from virtual_bench.core.database import CalibrationFileError, parse_database
    text = f"apparatus_measurement:\ncalibration_type: x\ndata: {number}\nend.\n"
    with pytest.raises(CalibrationFileError, match="data number 1 is .*expected a number"):
        parse_database(text, "d.txt")


def test_a_database_with_a_control_character_is_refused_by_line(capsys, tmp_path):
    (tmp_path / "d.txt").write_text("{comment}\ndevice_calibration:\ndevice_id: A\x00B\n")
    assert main(["fit", str(tmp_path / "d.txt")]) == 2
    cap = capsys.readouterr()
    assert "line 3: a control character ('\\x00')" in cap.err and "\x00" not in cap.out


def test_reference_sets_refuse_a_name_twice_and_a_broken_link_in_the_way(tmp_path, capsys):
    assert main(["reference-sets", "--out", str(tmp_path), "--sets", "ideal,ideal"]) == 2
    assert "named twice" in capsys.readouterr().err
    os.symlink("ideal", tmp_path / "ideal")  # a loop
    assert main(["reference-sets", "--out", str(tmp_path), "--sets", "ideal"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert os.listdir(tmp_path) == ["ideal"]


def test_a_sweeps_page_prints_no_nan_for_a_std_of_one_seed(tmp_path):
    import pandas as pd
    from virtual_bench.lab.studies.plot import write_html
    path = write_html([], pd.DataFrame({"bias_Pz_std": [float("nan")], "n": [1]}),
                      str(tmp_path))
    page = open(path).read()
    assert "nan" not in page.lower() and "<td>-</td>" in page


def test_a_failed_replay_that_took_nothing_says_nothing_is_kept(tmp_path, capsys):
    poses = tmp_path / "poses"
    poses.mkdir()
    (poses / "o000_near_s5.daq").write_bytes(b"garbage!")
    code = main(["calibrate", "--camera", f"replay:{poses}", "--out", str(tmp_path / "new")])
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and "too short for the .daq header" in err[-1], err
    assert "kept in" not in err[-1] and not (tmp_path / "new").exists()


def test_kept_note_counts_the_images_a_session_holds(session, tmp_path):
    from virtual_bench.lab.session import kept_note
    assert kept_note(str(tmp_path / "none")) == ""
    assert kept_note(session).startswith(f" (the {len(PLAN)} images taken so far are kept in")


def test_a_sidecars_pitch_is_checked_on_resume_as_read_image_checks_it(session):
    side = os.path.join(session, "images", DATA + ".json")
    meta = json.load(open(side))
    meta["pitch_um"] = 0.0
    with open(side, "w") as f:
        json.dump(meta, f)
    with pytest.raises(SessionError, match="pixel pitch 0.0 .*expected 1 to 100 um"):
        Session.open(session, {"seed": 1}, resume=True)


def _other_sensor_in_place(session, name):
    """Shot name's image replaced by an ICX424 frame, its sidecar's checksum updated."""
    import hashlib

    import numpy as np

    from virtual_bench.core.images import Image, write_daq
    daq = os.path.join(session, "images", name + ".daq")
    write_daq(Image(np.full((520, 700), 30, np.uint8), pitch_um=7.4), daq)
    side = os.path.join(session, "images", name + ".json")
    meta = json.load(open(side))
    meta["sha256"][name + ".daq"] = hashlib.sha256(open(daq, "rb").read()).hexdigest()
    meta["files"].remove(name + ".png")
    os.remove(os.path.join(session, "images", name + ".png"))
    json.dump(meta, open(side, "w"))


def test_a_replay_refuses_an_image_of_another_sensor_than_its_first(session, tmp_path,
                                                                     capsys):
    """An image of another camera among a session's (an ICX424 frame under a TC255P
    session's shot, its checksum updated to match) is refused by name, not analysed as
    the first image's sensor (it used to calibrate to a FAIL verdict, exit 0)."""
    import numpy as np

    from virtual_bench.core.images import Image, write_daq
    _other_sensor_in_place(session, DATA)
    shot = PLAN[-1]
    with pytest.raises(ReplayError, match=r"ICX424 .*700 x 520.*TC255P .*344 x 244"):
        ReplayCamera(session).take_image(shot=shot.name, orientation_deg=shot.orientation_deg,
                                         range_name=shot.range_name,
                                         source_ids=[shot.source_id])
    poses = tmp_path / "poses"  # a folder of named files: its first a TC255P image
    poses.mkdir()
    shutil.copy(os.path.join(session, "images", PLAN[0].name + ".daq"), poses / "o000_near_s5.daq")
    write_daq(Image(np.full((520, 700), 30, np.uint8), pitch_um=7.4), poses / "o090_near_s5.daq")
    code = main(["acquire", "--camera", f"replay:{poses}", "--sources", "5", "--orientation",
                 "90", "--out", str(tmp_path / "again")])
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and "o090_near_s5.daq: sensor ICX424 (700 x 520" in err[-1], err[-3:]
