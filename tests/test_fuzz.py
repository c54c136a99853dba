"""The fuzz suite (Hypothesis): every parser and every command of bcam-lab given hostile
input ends in a result or a one-line error with a documented exit code, never a traceback,
a NaN printed as a result or a file touched that the command did not create
(tests/hostile.py says what each class means and generates the cases)."""
import os
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import hostile
from hardware.lwdaq import LWDAQCamera
from hardware.tcl import ConfigValueError
from virtual_bench.core.bench import BenchError, bench_from_toml
from virtual_bench.core.camera import Camera
from virtual_bench.core.database import CalibrationFileError, parse_database
from virtual_bench.core.images import Image, ImageFileError, image_from_daq_bytes, read_image
from virtual_bench.core.thresholds import parse_threshold

_DB = hostile.good_database_text()
FAST = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    return hostile.Workspace(str(tmp_path_factory.mktemp("hostile")))


def _check_case(ws, name, rng):
    argv, allowed = hostile.CASES[name](rng, ws)
    o, before, after = ws.run(argv)
    c = hostile.classify(o, before, after, allowed, hostile.results_of(argv))
    assert c in hostile.CLASSES_OK, (c, argv, o.escaped or o.err, o.out[:300])
    return c


@pytest.mark.parametrize("name", [n for n in hostile.CASES if n not in
                                  ("camera URLs", "record options", "regress")])
@FAST
@given(rng=st.randoms(use_true_random=False))
def test_every_command_given_hostile_input_ends_in_one_line(ws, name, rng):
    _check_case(ws, name, rng)


@pytest.mark.slow  # 11 s: 25 examples, each a CLI run in a subprocess
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(rng=st.randoms(use_true_random=False))
def test_hostile_camera_urls_and_record_options_end_in_one_line(ws, rng):
    """The slower kinds (a camera refused at once on 127.0.0.1, a model calibration)."""
    _check_case(ws, "camera URLs", rng)
    _check_case(ws, "record options", rng)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(rng=st.randoms(use_true_random=False))
def test_hostile_reference_sets_spots_and_junit_paths_end_in_one_line(ws, rng):
    """regress (a set's reference.json, another program's spots, a threshold, an image,
    --junit): a result (0 or 1, the set moved) or one line; the set never written."""
    assert _check_case(ws, "regress", rng) in ("ok", "result 1", "error 2")


@FAST
@given(st.text(max_size=60) | st.builds(hostile.threshold_text, st.randoms()))
def test_threshold_strings(text):
    """Refused with a ValueError, or a threshold whose level is an integer on any image."""
    try:
        t = parse_threshold(text)
    except ValueError as e:
        assert "threshold" in str(e)
        return
    roi = np.random.default_rng(1).integers(0, 256, (20, 30))
    assert isinstance(t.level(roi), int) and np.isfinite(t.t)


@FAST
@given(st.text(max_size=120) | st.builds(hostile.camera_string, st.randoms()))
def test_camera_strings(text):
    """Refused with a ValueError, or a camera of finite constants."""
    try:
        cam = Camera.from_string(text)
    except ValueError:
        return
    assert np.all(np.isfinite(cam.constants()))


@FAST
@given(st.text(max_size=300) | st.builds(lambda r: hostile.database_text(r, _DB), st.randoms()))
def test_database_files(text):
    """Refused with a CalibrationFileError naming the line, or parsed entries."""
    try:
        entries = parse_database(text, "db.txt")
    except CalibrationFileError as e:
        assert str(e).startswith("db.txt")
        return
    assert all(e.title in ("device_calibration", "apparatus_measurement") for e in entries)


@FAST
@given(st.text(max_size=200) | st.builds(hostile.bench_toml, st.randoms()))
def test_bench_toml(text):
    """Refused with a BenchError naming the file, or a bench of finite numbers."""
    try:
        b = bench_from_toml(text, source="b.toml")
    except BenchError as e:
        assert str(e).startswith("b.toml")
        return

    def numbers(node):
        for v in node.values():
            if isinstance(v, dict):
                yield from numbers(v)
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                yield v
            elif isinstance(v, list):
                yield from np.ravel(v)
    assert all(np.isfinite(v) and abs(v) <= 1e9 for v in numbers(b.data))


@FAST
@given(st.binary(max_size=400) | st.builds(lambda r: hostile.image_bytes(r)[1], st.randoms()))
def test_image_bytes(data):
    """Refused with an ImageFileError, or an image within the size limit."""
    try:
        img = image_from_daq_bytes(data, "net.daq", sensor="TC255P")
    except ImageFileError:
        return
    assert isinstance(img, Image) and img.pixels.size <= 1 << 20


@FAST
@given(st.builds(hostile.image_bytes, st.randoms()))
def test_image_files(tmp_path_factory, named):
    name, data = named
    path = tmp_path_factory.mktemp("img") / name
    path.write_bytes(data)
    try:
        img = read_image(path, sensor="TC255P")
    except ImageFileError as e:
        assert str(path) in str(e)
        return
    assert img.pixels.size <= 1 << 20


@pytest.fixture(scope="module")
def listening():
    """The stand-in, to show that no refused URL's value reaches a server."""
    from model_camera import ModelCamera
    from virtual_bench.core.note_bench import note_apparatus, note_cameras
    from hardware.standin_server import StandInServer
    s = StandInServer(ModelCamera(note_cameras()[0], note_apparatus())).start()
    yield s
    s.stop()


@FAST
@given(rng=st.randoms(use_true_random=False))
def test_camera_urls_are_refused_before_anything_is_sent(listening, rng):
    url = hostile.camera_url(rng, listening.port)
    try:
        cam = LWDAQCamera.from_url(url)
    except ConfigValueError:
        assert listening.commands == []
        return
    assert cam.client.host == "127.0.0.1" and listening.commands == []


def test_the_classifier_can_fail(ws):
    """Each failure class is seen when it happens (the suite's checks can fail)."""
    o = hostile.Outcome(2, "", "bcam-lab: error: a\nmore\n")
    assert hostile.classify(o, {}, {}) == "several lines"
    assert hostile.classify(hostile.Outcome(0, "F = nan mm", ""), {}, {}) == "NaN printed"
    assert hostile.classify(hostile.Outcome(0, "", ""), {"f": (1, "a")}, {"f": (2, "b")}) \
        == "file touched"
    assert hostile.classify(hostile.Outcome(2, "", "bcam-lab: error: x\n"), {}, {"new": 1}) \
        == "file touched"
    assert hostile.classify(hostile.Outcome(None, "", "", "Traceback"), {}, {}) == "traceback"
    assert hostile.classify(hostile.Outcome(1, "", "bcam-lab: error: internal error (a bug"),
                            {}, {}) == "internal error"
    assert hostile.classify(hostile.Outcome(4, "", "x"), {}, {}) == "exit 4"
    moved = hostile.Outcome(1, "FAIL: 1 of 9 checks moved\n", "")
    assert hostile.classify(moved, {}, {}, results=(1,)) == "result 1"
    assert hostile.classify(moved, {}, {}) == "several lines"  # not a result of this command
    assert hostile.classify(hostile.Outcome(1, "", ""), {}, {}, results=(1,)) == "several lines"
    rng = random.Random(0)
    assert len({hostile.threshold_text(rng) for _ in range(20)}) > 10
    assert os.path.isfile(ws.image)
