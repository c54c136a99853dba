"""Faults: a full disk, a read-only folder, and the network's faults against the stand-in
server (127.0.0.1 only). Each ends in one line on stderr with its exit code (1: a fault of
the machine or the camera, 2: refused input), leaves no partial file and loses no image."""
import errno
import json
import os
import resource
import signal
import subprocess
import sys

import pytest

from hardware.lwdaq import LWDAQCamera, LWDAQError
from hardware.standin_server import StandInPositioner, StandInServer
from model_camera import ModelCamera
from virtual_bench.core import atomic
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.lab.acquire import acquire
from virtual_bench.lab.cli import main
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.session import Session

from test_sessions import camera, digests

PLAN = acquisition_plan()


def leftovers(folder):
    return [os.path.join(r, f) for r, _, fs in os.walk(folder) for f in fs
            if f.startswith(".tmp-")]


def full_disk_after(monkeypatch, n):
    """os.fsync raises ENOSPC from its n-th call on (what a full disk does to a write)."""
    calls = {"n": 0}
    real = os.fsync

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] >= n:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)
    monkeypatch.setattr(atomic.os, "fsync", fsync)
    return calls


def test_a_full_disk_is_one_line_exit_1_and_leaves_no_partial_file(tmp_path, capsys,
                                                                   monkeypatch):
    out = tmp_path / "m"
    full_disk_after(monkeypatch, 3)
    assert main(["calibrate-model", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no space left on device" in err, err
    assert leftovers(str(tmp_path)) == []
    assert len(os.listdir(out)) == 2  # the two files written before the disk was full


def test_a_session_interrupted_by_a_full_disk_resumes_to_the_same_bytes(tmp_path, monkeypatch):
    # both sessions start at the same second (session.json holds it), whenever they run
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    plan = PLAN[:45]
    whole = Session.open(str(tmp_path / "whole"), {"seed": 7}, resume=False)
    acquire(camera(), whole, plan)
    parts = str(tmp_path / "parts")
    s = Session.open(parts, {"seed": 7}, resume=False)
    with pytest.MonkeyPatch.context() as disk:
        calls = full_disk_after(disk, 40)  # the disk fills after 13 images
        with pytest.raises(OSError, match="No space"):
            acquire(camera(), s, plan)
    assert calls["n"] >= 40 and leftovers(parts) == []  # space freed
    acquire(camera(), Session.open(parts, {"seed": 7}, resume=True), plan)
    a, b = digests(str(tmp_path / "whole")), digests(parts)
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []


def test_a_file_size_limit_in_a_subprocess(tmp_path):
    """RLIMIT_FSIZE (a size-limited file, the kernel's EFBIG) in a real process: one line,
    exit 1, no traceback and no partial file."""
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    exe = os.path.join(os.path.dirname(sys.executable), "bcam-lab")
    p = subprocess.run([exe, "calibrate-model", "--out", str(tmp_path / "m")],
                       preexec_fn=limit, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and p.stdout == "", (p.returncode, p.stderr)
    assert p.stderr.count("\n") == 1 and "File too large" in p.stderr, p.stderr
    assert leftovers(str(tmp_path)) == []


def test_a_read_only_out_is_refused_first_and_at_write_time(tmp_path, capsys, monkeypatch):
    """Refused before anything when the folder says it is not writable (exit 2, nothing
    created); a folder that becomes unwritable while a command runs is a fault (exit 1).
    Simulated (the tests may run as root, whom permissions do not stop): os.access says
    no, then the temporary file of the first write is refused with EROFS."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, m, **k: False if str(p).startswith(str(ro))
                        else real_access(p, m, **k))
    assert main(["calibrate-model", "--out", str(ro / "m")]) == 2
    err = capsys.readouterr().err
    assert "not writable (read-only?)" in err and err.count("\n") == 1
    assert os.listdir(ro) == []
    monkeypatch.undo()

    def refused(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(ro / "m"))
    monkeypatch.setattr(atomic.tempfile, "mkstemp", refused)
    assert main(["calibrate-model", "--out", str(ro / "m")]) == 1
    err = capsys.readouterr().err
    assert "Read-only file system (read-only or not writable)" in err and err.count("\n") == 1


@pytest.fixture
def server():
    s = StandInServer(ModelCamera(note_cameras()[0], note_apparatus())).start()
    yield s
    s.stop()


URL = "lwdaq://127.0.0.1:{port}?driver=127.0.0.1&timeout=0.5"


@pytest.mark.parametrize("fault", ["silent", "lost", "close", "garbage", "late", "multiline"])
def test_a_lost_or_broken_fetch_answer_is_fetched_again_never_acquired_again(server, fault):
    """The fetch is retried on a new connection; the image, still in the server's memory,
    is fetched again; no second acquisition, no file left on the server."""
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    server.fault, server.fault_on = fault, "file tempfile"
    img = cam.take_image(shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    assert img.sensor == "TC255P" and img.metadata["lwdaq_image"] == "lwdaq_image_1"
    assert sum("LWDAQ_acquire BCAM" in c for c in server.commands) == 1
    assert server.fault is None and os.listdir(server.folder) == []


def test_a_late_answer_is_never_taken_for_another_commands(server):
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    server.fault, server.fault_on = "late", "memory_name"
    cam.take_image(shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    assert cam.client.command("set LWDAQ_config_BCAM(memory_name)", step="x") == "lwdaq_image_1"
    markers = [c.rsplit("<bcam-lab ", 1)[1].rstrip(">}") for c in server.commands]
    assert len(set(markers)) == len(markers)  # every command its own sequence number


def test_a_lost_acquire_answer_loses_no_image_of_the_session(server, tmp_path):
    """The acquisition is not retried (it flashes the LEDs): the session stops with a
    one-line fault, and the resumed session takes that shot (one acquisition more than
    images, the price of never taking an image twice under one name)."""
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    plan = PLAN[:4]
    server.fault, server.fault_on = "lost", "LWDAQ_acquire"
    with pytest.raises(LWDAQError, match="acquire: no answer"):
        acquire(cam, s, plan, positioner=StandInPositioner(server))
    assert acquire(cam, Session.open(s.root, {"seed": 1}, resume=True), plan,
                   positioner=StandInPositioner(server)) == 4
    acquisitions = sum("LWDAQ_acquire BCAM" in c for c in server.commands)
    assert acquisitions == 5 and all(s.done(p.name) for p in plan)


def test_network_faults_through_the_command_are_one_line(server, tmp_path, capsys):
    """The server down, or failing, under `bcam-lab acquire` and `calibrate`: exit 1, one
    line; the positioner standin with nothing listening too (it was a traceback)."""
    from hostile import free_port
    dead = f"lwdaq://127.0.0.1:{free_port()}?driver=127.0.0.1&timeout=0.5"
    for argv in (["acquire", "--camera", dead, "--positioner", "standin", "--out",
                  str(tmp_path / "a")],
                 ["acquire", "--camera", dead, "--positioner", "none", "--out",
                  str(tmp_path / "b")],
                 ["calibrate", "--camera", dead, "--positioner", "manual", "--out",
                  str(tmp_path / "c")]):
        assert main(argv) == 1, argv
        err = capsys.readouterr().err
        assert err.count("bcam-lab: error:") == 1 and "Traceback" not in err, err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    server.fault, server.fault_on = "hung_driver", "LWDAQ_acquire"
    server.driver_timeout_s = 0.1
    assert main(["acquire", "--camera", URL.format(port=server.port), "--positioner",
                 "none", "--out", str(tmp_path / "d")]) == 1
    assert "timeout waiting for the driver" in capsys.readouterr().err


def test_acquire_json_names_the_image_and_its_spot(server, tmp_path, capsys):
    out = tmp_path / "one"
    assert main(["acquire", "--camera", URL.format(port=server.port), "--positioner", "none",
                 "--out", str(out), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert (out / (js["image"] + ".json")).is_file() and js["folder"] == str(out)
    side = json.loads((out / (js["image"] + ".json")).read_text())
    assert js["spot"]["x_um"] == side["spot"]["x_um"] and js["spot"]["x_um"] > 0
