"""The LWDAQ client against the stand-in server (loopback only), replay, the operator."""
import json
import os
import socket

import numpy as np
import pytest

from conftest import ideal_bench
from hardware.lwdaq import LWDAQCamera, LWDAQError, SystemServerClient
from hardware.positioner import ManualPositioner, OperatorAbort
from hardware.tcl import ConfigValueError, tcl_word
from virtual_bench.lab.acquire import acquire
from virtual_bench.lab.measure import measure
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.session import Session

URL = "lwdaq://127.0.0.1:{port}?driver=127.0.0.1&timeout=5"


@pytest.fixture
def server(mitsuba_variant):
    from hardware.simulated import SimulatedCamera
    from hardware.standin_server import StandInServer
    s = StandInServer(SimulatedCamera(ideal_bench(), seed=3, spp=1, source="uniform")).start()
    yield s
    s.stop()


@pytest.mark.parametrize("value,kind", [
    ("1; exec rm -rf /", "int"), ("[exec ls]", "path"), ("$env(HOME)", "path"),
    ("a}b", "name"), ("10.0.0.1\nexec ls", "ip"), ("300.1.2.3", "ip"), ("../../etc/passwd", "path"),
    ("10 # ] ; exit", "threshold"), ("1 2 [x]", "ints"), ('"quoted"', "float"),
])
def test_hostile_values_are_refused(value, kind):
    with pytest.raises(ConfigValueError):
        tcl_word(value, kind, "field")


def test_hostile_configuration_never_reaches_the_server(server):
    for bad in ("?driver=1.2.3.4;exec", "?flash=[exec%20ls]", "?threshold=10%20%23%5D",
                "?elements=5:1;exec", "?bogus=1"):
        with pytest.raises(ConfigValueError):
            LWDAQCamera.from_url(f"lwdaq://127.0.0.1:{server.port}" + bad)
    assert server.commands == []
    assert tcl_word("10 #", "threshold", "t") == "{10 #}"


def test_acquire_through_the_server_gives_the_simulated_image(server):
    from hardware.simulated import SimulatedCamera
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    server.pose = {"orientation_deg": 90, "range_name": "far", "stage_mm": (0.0, 0.0)}
    img = cam.take_image(orientation_deg=90, range_name="far", source_ids=[6])
    direct = SimulatedCamera(ideal_bench(), seed=3, spp=1, source="uniform").take_image(
        orientation_deg=90, range_name="far", source_ids=[6])
    assert np.array_equal(img.pixels[1:], direct.pixels[1:]) and img.bounds == direct.bounds
    assert len(img.metadata["lwdaq_spots"]) == 6
    assert any("daq_source_device_element) {2}" in c for c in server.commands)
    assert os.listdir(server.folder) == []  # the remote file was deleted


def test_faults_each_get_a_clear_error(server, tmp_path):
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    port = closed.getsockname()[1]
    closed.close()
    with pytest.raises(LWDAQError, match="connect to the System Server at 127.0.0.1"):
        SystemServerClient("127.0.0.1", port, connect_timeout_s=1).command("x", step="s")
    # a silent server always runs out the answer timeout, so a short one tests it
    # whatever the load; the other faults answer at once, within the URL's 5 s
    quick = LWDAQCamera.from_url(URL.format(port=server.port).replace("timeout=5", "timeout=0.3"))
    server.fault = "silent"
    with pytest.raises(LWDAQError, match=r"acquire: no answer within 0\.3 s"):
        quick.client.command("LWDAQ_acquire BCAM", step="acquire", retry=False)
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    for fault, needle in (("garbage", "unexpected answer"), ("error", "the server says ERROR:")):
        server.fault = fault
        with pytest.raises(LWDAQError, match=needle):
            cam.client.command("LWDAQ_acquire BCAM", step="acquire", retry=False)
    server.fault = "close"  # a setting is retried once, on a new connection
    assert cam.client.command("set LWDAQ_config_BCAM(daq_flash_seconds) {0.01}",
                              step="configure") == "0.01"
    server.fault = "close"
    with pytest.raises(LWDAQError, match="closed the connection mid-answer"):
        cam.client.command("LWDAQ_acquire BCAM", step="acquire", retry=False)
    import hardware.standin_server as sis
    real = sis.daq_bytes
    sis.daq_bytes = lambda image, **kw: b"\x00\x05"  # a damaged image file
    try:
        with pytest.raises(LWDAQError, match="fetch the image file: .*too short"):
            cam.take_image(orientation_deg=0, range_name="near", source_ids=[5])
    finally:
        sis.daq_bytes = real


def test_session_through_faults_resumes_with_nothing_lost(server, tmp_path):
    from hardware.standin_server import StandInPositioner
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    plan = acquisition_plan()[:6]
    s = Session.open(str(tmp_path / "s"), {"seed": 3}, resume=False)
    calls = []

    def fail_at_four(shot):
        calls.append(shot.name)
        if len(calls) == 3:
            server.fault = "error"  # the 4th image's first command fails
    with pytest.raises(LWDAQError):
        acquire(cam, s, plan, positioner=StandInPositioner(server),
                          progress=fail_at_four)
    done = [p.name for p in plan if s.done(p.name)]
    assert done == [p.name for p in plan[:3]]
    stamps = {n: os.stat(os.path.join(s.images, n + ".json")).st_mtime_ns for n in done}
    assert acquire(cam, s, plan, positioner=StandInPositioner(server)) == 3
    assert all(os.stat(os.path.join(s.images, n + ".json")).st_mtime_ns == t
               for n, t in stamps.items())
    assert len(measure(s, plan)[0]) == 6


@pytest.mark.slow
def test_full_calibration_through_tcp_equals_the_direct_path(server, tmp_path):
    from hardware.simulated import SimulatedCamera
    from hardware.standin_server import StandInPositioner
    from virtual_bench.lab.procedure import calibrate_with_camera
    bench = ideal_bench()
    app = bench.apparatus()
    kw = dict(nominal_xy_mm=app.sources_xy_mm)
    direct = calibrate_with_camera(
        SimulatedCamera(bench, seed=3, spp=1, source="uniform"),
        Session.open(str(tmp_path / "direct"), {"seed": 3}, resume=False), app, **kw)
    net = calibrate_with_camera(
        LWDAQCamera.from_url(URL.format(port=server.port)),
        Session.open(str(tmp_path / "net"), {"seed": 3}, resume=False), app,
        positioner=StandInPositioner(server), **kw)
    for m in direct.fits:
        assert np.allclose(direct.fits[m].constants(), net.fits[m].constants(),
                           rtol=0, atol=1e-9), m
    # and a replay of the network session gives the same again, offline
    from hardware.replay import ReplayCamera
    again = calibrate_with_camera(ReplayCamera(str(tmp_path / "net")),
                                  Session.open(str(tmp_path / "replay"), {"seed": 3},
                                               resume=False), app, **kw)
    assert np.allclose(again.fits["joint"].constants(), net.fits["joint"].constants(),
                       rtol=0, atol=1e-9)


def test_operator_confirms_skips_redoes_and_aborts(capsys):
    answers = iter(["what", "r", "c", "s", "a"])
    op = ManualPositioner(ask=lambda prompt: next(answers))
    kw = dict(orientation_deg=90, range_name="far", stage_mm=(0.0, 0.0))
    assert op.move_to(**kw) == "confirm"
    assert op.move_to(**kw) == "skip"
    with pytest.raises(OperatorAbort, match="--resume"):
        op.move_to(**kw)


def test_skipped_pose_is_left_for_a_resumed_session(tmp_path, mitsuba_variant):
    from hardware.simulated import SimulatedCamera
    cam = SimulatedCamera(ideal_bench(), seed=1, spp=1, source="uniform")
    plan = [p for p in acquisition_plan() if p.step == "data"][:8]  # two poses
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    answers = iter(["s", "c"])
    acquire(cam, s, plan, positioner=ManualPositioner(ask=lambda p: next(answers)))
    assert [s.done(p.name) for p in plan] == [False] * 4 + [True] * 4
    acquire(cam, s, plan, positioner=ManualPositioner(ask=lambda p: "c"))
    assert all(s.done(p.name) for p in plan)


@pytest.mark.slow
def test_calibrate_command_through_the_network(server, tmp_path, capsys):
    from virtual_bench.lab.cli import main
    out = tmp_path / "run"
    url = URL.format(port=server.port)
    assert main(["calibrate", "--camera", url, "--positioner", "standin", "--out", str(out),
                 "--seed", "3", "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert set(js["methods"]) == {"analytic", "global", "joint", "field"}
    for f in ("report.md", "constants.json", "calibration.txt", "session.json"):
        assert (out / f).is_file()
    assert main(["acquire", "--camera", url, "--positioner", "standin", "--orientation", "180",
                 "--range", "far", "--sources", "7", "--out", str(tmp_path / "one")]) == 0
    assert (tmp_path / "one" / "acquired_o180_far_s7.daq").is_file()
