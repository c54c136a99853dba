"""A lab's day: the source block calibrated once (`calibrate-block`), then cameras calibrated
with that apparatus from 8 images each (`calibrate --apparatus`), appended to one database;
and the parts: the 8-image plan, four flashed spots identified, the apparatus file's round
trip, per-image feedback, bad input."""
import json
import os
import sys

import numpy as np
import pytest

from conftest import ideal_bench
from model_camera import ModelCamera
from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.database import (append_entries, calibration_text, read_database,
                                         select_calibration)
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.synthetic import synthetic_measurements
from virtual_bench.lab.apparatus_file import (block_entry_text, camera_database_text,
                                              read_apparatus_file)
from virtual_bench.lab.cli import main
from virtual_bench.lab.flash_spots import expected_xy_um, image_spots
from virtual_bench.lab.plan import acquisition_plan, camera_plan
from virtual_bench.lab.session import Session

URL = "lwdaq://127.0.0.1:{port}?driver=127.0.0.1&timeout=30&id={id}"
ROTATION = 2.0  # mrad: the block's true rotation in the lab's benches


def turned(app: Apparatus, rotation_mrad: float) -> Apparatus:
    return Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                     sources_xy_mm=app.sources_xy_mm, source_rotation_mrad=rotation_mrad,
                     source_ids=app.source_ids)


def apparatus_file(tmp_path, app: Apparatus, *, sigma=0.01, name="apparatus.txt"):
    p = tmp_path / name
    p.write_text(block_entry_text(app, calibration_type="black_polar_fc", time_s=100,
                                  operator_name="me", rotation_sigma_mrad=sigma,
                                  provenance="a test"))
    return p


def test_the_camera_plan_is_8_images_flashed_or_32_alone():
    plan = camera_plan((5, 6, 7, 8))
    assert len(plan) == 8 and all(s.lit == (5, 6, 7, 8) and s.step == "data" for s in plan)
    assert [(s.range_name, s.orientation_deg) for s in plan] == \
        [(r, o) for r in ("near", "far") for o in (0, 90, 180, 270)]
    assert plan[0].name == "data_near_o000_all" and plan[0].to_json()["sources"] == [5, 6, 7, 8]
    alone = camera_plan((5, 6, 7, 8), one_at_a_time=True)
    assert [s.name for s in alone] == [s.name for s in acquisition_plan() if s.step == "data"]
    assert "sources" not in alone[0].to_json()  # the main plan's shots, recorded as before
    twice = camera_plan((5, 6, 7, 8), exposures=2)
    assert [s.name for s in twice[:3]] == ["data_near_o000_all_e1", "data_near_o000_all_e2",
                                           "data_near_o090_all_e1"]
    with pytest.raises(ValueError, match="exposures 0"):
        camera_plan(exposures=0)


def test_four_flashed_spots_are_identified_in_every_pose():
    cam, app = note_cameras()[0], turned(note_apparatus(), 3.6)
    model = ModelCamera(cam, app)
    truth = cam.image_of(app.sources_mount())  # (2, 4, 4, 2)
    for shot in camera_plan(app.source_ids):
        img = model.take_image(shot=shot.name, orientation_deg=shot.orientation_deg,
                               range_name=shot.range_name, source_ids=list(shot.lit))
        got = image_spots(img, shot, threshold="10 #", source_ids=app.source_ids,
                          expected=expected_xy_um(app, shot, cam.sensor_code))
        r, k = ("near", "far").index(shot.range_name), (0, 90, 180, 270).index(
            shot.orientation_deg)
        xy = np.array([got.position(s) for s in app.source_ids])
        assert np.abs(xy - truth[r, k]).max() < 0.5, shot.name  # each spot its own source
        assert got.warnings == []
        assert got.feedback(3, 8)[0].startswith(f"image 3 of 8: {shot.name}")
    # a spot missing: the other three identified and used, the operator told which
    img = model.take_image(shot="x", orientation_deg=0, range_name="near", source_ids=[5, 6, 7])
    got = image_spots(img, camera_plan()[0], threshold="10 #", source_ids=app.source_ids,
                      expected=expected_xy_um(app, camera_plan()[0], 1))
    assert got.spots[8] is None and any("source 8 not found" in w for w in got.warnings)
    xy = np.array([got.position(s) for s in (5, 6, 7)])
    k = list(app.source_ids)
    assert np.abs(xy - truth[0, 0][[k.index(5), k.index(6), k.index(7)]]).max() < 0.5
    # two: too few to tell which is which, none used
    img = model.take_image(shot="y", orientation_deg=0, range_name="near", source_ids=[5, 6])
    got = image_spots(img, camera_plan()[0], threshold="10 #", source_ids=app.source_ids,
                      expected=expected_xy_um(app, camera_plan()[0], 1))
    assert all(s is None for s in got.spots.values())
    assert any("too few to tell" in w for w in got.warnings)


def test_saturated_and_bounds_touching_spots_are_warned():
    cam, app = note_cameras()[0], note_apparatus()
    shot = camera_plan(one_at_a_time=True)[0]
    img = ModelCamera(cam, app, peak=400.0, cut={(0, "near", 5)}).take_image(
        shot=shot.name, orientation_deg=0, range_name="near", source_ids=[5])
    got = image_spots(img, shot, threshold="10 #")
    text = "\n".join(got.feedback(1, 32))
    assert "saturated pixels" in text and "touches the analysis bounds" in text
    assert got.touching() == [5]


def test_the_apparatus_file_round_trip_and_one_entry_for_many_cameras(tmp_path):
    app = turned(note_apparatus(), 3.6)
    path = apparatus_file(tmp_path, app, sigma=0.0123)
    got = read_apparatus_file(str(path))
    assert np.array_equal(got.apparatus.to_numbers(), np.round(app.to_numbers(), 6))
    assert got.rotation_sigma_mrad == pytest.approx(0.0123) and got.warnings == []
    assert got.entry.fields["measurement_time"] == "100"  # the field's label
    db = tmp_path / "lab.db"
    append_entries(db, path.read_text())
    for dev in ("C1", "C2"):
        meas = synthetic_measurements(note_cameras()[0], got.apparatus, seed=1)[0]
        text = camera_database_text(got, meas, device_id=dev, operator_name="op", time_s=200,
                                    provenance="test")
        append_entries(db, text)
    entries = read_database(db)
    assert [e.title for e in entries] == ["apparatus_measurement", "device_calibration",
                                          "device_calibration"]
    a, d = select_calibration(entries, device_id="C2")
    assert d.fields["device_id"] == "C2" and a.fields["measurement_time"] == "100"


def _only_stderr_line(capsys):
    out = capsys.readouterr()
    lines = [x for x in out.err.splitlines() if x.startswith("bcam-lab: error:")]
    assert out.out == "" and len(lines) == 1, out
    return lines[0]


def test_bad_apparatus_files_exit_2_naming_file_and_field(tmp_path, capsys):
    no_rotation = tmp_path / "cmm.txt"
    text = apparatus_file(tmp_path, note_apparatus()).read_text()
    head, data = text.split("data:\n")
    numbers = data.replace("end.", "").split()
    no_rotation.write_text(head + "data:\n" + " ".join(numbers[:47]) + "\nend.\n")
    out = tmp_path / "run"
    assert main(["calibrate", "--apparatus", str(no_rotation), "--out", str(out)]) == 2
    line = _only_stderr_line(capsys)
    assert str(no_rotation) in line and "'data'" in line and "rotation" in line
    devices_only = tmp_path / "devices.txt"
    full = calibration_text(note_apparatus(), synthetic_measurements(
        note_cameras()[0], note_apparatus(), seed=1)[0], device_id="D",
        calibration_type="black_polar_fc", time_s=1, operator_name="me")
    devices_only.write_text(full.split("\n\n")[1])
    assert main(["calibrate", "--apparatus", str(devices_only), "--out", str(out)]) == 2
    line = _only_stderr_line(capsys)
    assert str(devices_only) in line and "apparatus_measurement" in line
    assert main(["calibrate", "--exposures", "2", "--out", str(out)]) == 2
    assert "need --apparatus" in _only_stderr_line(capsys)
    assert main(["calibrate", "--apparatus", str(devices_only), "--exposures", "0",
                 "--out", str(out)]) == 2
    assert "--exposures" in _only_stderr_line(capsys)
    good = apparatus_file(tmp_path, note_apparatus(), name="good.txt")
    assert main(["calibrate", "--apparatus", str(good), "--calibration-type", "icx424_fc",
                 "--out", str(out)]) == 2
    assert "calibration_type" in _only_stderr_line(capsys)
    assert not out.exists()  # nothing written


def test_calibrate_with_apparatus_through_the_standin(tmp_path, capsys):
    """`calibrate --apparatus` with a network camera (the stand-in serving the model
    camera, no renderer), two exposures of each of the 8 flashed images: averaged, their
    scatter the spot noise, a verdict, the constants within a few sigma of the truth, the
    entries appended to a database beside the block's."""
    from hardware.standin_server import StandInServer
    cam, app = note_cameras()[0], turned(note_apparatus(), 3.6)
    path = apparatus_file(tmp_path, app)
    db = tmp_path / "lab.db"
    append_entries(db, path.read_text())
    srv = StandInServer(ModelCamera(cam, app)).start()
    out = tmp_path / "M7"
    try:
        assert main(["calibrate", "--apparatus", str(path), "--append-to", str(db),
                     "--camera", URL.format(port=srv.port, id="M7"), "--positioner",
                     "standin", "--exposures", "2", "--out", str(out)]) == 0
    finally:
        srv.stop()
    said = capsys.readouterr()
    assert said.out.startswith("verdict: PASS") and "image 16 of 16" in said.err
    assert "image 1 of 16: data_near_o000_all_e1" in said.err and "source 5: x" in said.err
    assert [e.title for e in read_database(db)] == ["apparatus_measurement",
                                                    "device_calibration"]
    assert len([c for c in srv.commands if "LWDAQ_acquire BCAM" in c]) == 16
    flow = json.load(open(out / "flow.json"))
    assert len(flow["images"]) == 16 and flow["rotation_sigma_mrad"] == pytest.approx(0.01)
    noise = json.load(open(out / "calibration.json"))["spot_noise"]
    assert "exposures" in noise["source"]
    j = json.load(open(out / "constants.json"))["methods"]["joint"]
    z = nine.difference(nine.from_json(j, where="joint"), cam.constants()) \
        / nine.from_json(j["sigma"], where="sigma")
    assert np.all(np.abs(z) < 4), z


def test_a_warned_image_is_taken_again_when_the_operator_asks(tmp_path):
    from hardware.positioner import ManualPositioner
    cam, app = note_cameras()[0], note_apparatus()
    answers = iter(["c", "t", "k", "k"])  # pose; image 1: again, keep; image 2: keep
    model = ModelCamera(cam, app, peak=400.0)  # every spot saturated: a warning each
    said = []
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    from virtual_bench.lab.camera_acquire import take_images
    plan = camera_plan(one_at_a_time=True)[:2]  # one pose, two images
    taken = take_images(model, s, plan, apparatus=app, code_of=lambda n: 1,
                        positioner=ManualPositioner(ask=lambda p: next(answers)),
                        say=said.append)
    assert taken == 2 and all(s.done(p.name) for p in plan)
    assert "(taken again, 1)" in said[1][0]
    assert said[0][0].startswith("image 1 of 2") and said[2][0].startswith("image 2 of 2")


def _standin(bench, seed):
    from hardware.simulated import SimulatedCamera
    from hardware.standin_server import StandInServer
    camera = SimulatedCamera(bench, seed=seed, spp=1, tracer="reference", source="uniform")
    return StandInServer(camera).start(), camera


@pytest.mark.slow
def test_a_lab_day_through_the_standin(tmp_path, capsys):
    """calibrate-block once, then three cameras at 8 images each through the stand-in
    server on 127.0.0.1, appended to one database: one apparatus entry, three device
    calibrations, each camera's constants within a few sigma of its truth."""
    db = tmp_path / "lab.db"
    block_srv, _ = _standin(ideal_bench(source_block__rotation_mrad=ROTATION), 5)
    try:
        assert main(["calibrate-block", "--camera", URL.format(port=block_srv.port, id="B0"),
                     "--positioner", "standin", "--out", str(tmp_path / "block"),
                     "--append-to", str(db), "--json"]) == 0
    finally:
        block_srv.stop()
    block = json.loads(capsys.readouterr().out)
    assert block["images"] == 93 and block["verdict"]["pass"]
    print(f"block: rotation {block['rotation_mrad']:+.4f} +- {block['rotation_sigma_mrad']:.4f}"
          " mrad", file=sys.__stderr__)
    assert abs(block["rotation_mrad"]) < 10 and block["rotation_sigma_mrad"] > 0
    apparatus = tmp_path / "block" / "apparatus.txt"
    cameras = {"C1": (ideal_bench(source_block__rotation_mrad=ROTATION), 11),
               "C2": (ideal_bench(source_block__rotation_mrad=ROTATION,
                                  camera__fold__ccd_rotation_mrad=-4.0), 12),
               "C3": (ideal_bench(source_block__rotation_mrad=ROTATION,
                                  camera__fold__ccd_shift_mm=[0.10, -0.12]), 13)}
    for dev, (bench, seed) in cameras.items():
        srv, camera = _standin(bench, seed)
        try:
            out = tmp_path / dev
            assert main(["calibrate", "--apparatus", str(apparatus), "--append-to", str(db),
                         "--camera", URL.format(port=srv.port, id=dev), "--positioner",
                         "standin", "--out", str(out), "--json"]) == 0
        finally:
            srv.stop()
        got = capsys.readouterr()
        js = json.loads(got.out)
        assert js["verdict"]["pass"], js["verdict"]
        assert "image 8 of 8" in got.err and "image 9" not in got.err
        assert json.load(open(out / "job.json"))["images_taken"] == 8
        assert len([n for n in os.listdir(out / "images") if n.endswith(".json")]) == 8
        truth = camera.renderer.optics.ideal_camera().constants()
        j = js["methods"]["joint"]
        fitted = nine.from_json(j["constants"], where=dev)
        z = nine.difference(fitted, truth) / nine.from_json(j["sigma"], where=dev)
        print(f"{dev}: joint minus truth in sigma:", " ".join(f"{v:+.2f}" for v in z),
              file=sys.__stderr__)
        assert np.all(np.abs(z) < 4), (dev, z)
        assert not js["excluded_spots"]
    entries = read_database(db)
    assert [e.title for e in entries].count("apparatus_measurement") == 1
    assert [e.fields["device_id"] for e in entries if e.title == "device_calibration"] == \
        ["C1", "C2", "C3"]
    for dev in cameras:
        a, d = select_calibration(entries, device_id=dev)
        assert a.title == "apparatus_measurement" and d.data.size == 64


def test_an_interrupted_camera_session_takes_only_the_images_it_lacks(tmp_path):
    from virtual_bench.lab.camera_acquire import take_images
    cam, app = note_cameras()[0], note_apparatus()
    plan, said = camera_plan(), []
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    kw = dict(apparatus=app, code_of=lambda n: 1, say=said.append)
    assert take_images(ModelCamera(cam, app), s, plan[:3], **kw) == 3
    first = (tmp_path / "s" / "images" / f"{plan[0].name}.json").read_bytes()
    again = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=True)
    assert take_images(ModelCamera(cam, app), again, plan, **kw) == 5
    assert said[3] == ["resuming: 3 of 8 images were taken before"]
    assert said[4][0].startswith("image 4 of 8")
    assert (tmp_path / "s" / "images" / f"{plan[0].name}.json").read_bytes() == first
