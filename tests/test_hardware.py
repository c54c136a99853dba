"""The LWDAQ client against the stand-in server (loopback only), replay, the operator."""
import json
import os
import socket

import numpy as np
import pytest

from conftest import ideal_bench
from hardware.lwdaq import DEFAULT_ANSWER_TIMEOUT_S, LWDAQCamera, LWDAQError, SystemServerClient
from hardware.standin_server import DRIVER_TIMEOUT_S
from model_camera import ModelCamera
from virtual_bench.core.images import write_daq
from virtual_bench.core.note_bench import note_apparatus, note_cameras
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


@pytest.fixture
def model_server():
    """The stand-in serving the nine-constant model's images (no renderer needed)."""
    from hardware.standin_server import StandInServer
    s = StandInServer(ModelCamera(note_cameras()[0], note_apparatus())).start()
    yield s
    s.stop()


@pytest.mark.parametrize("value,kind", [
    ("1; exec rm -rf /", "int"), ("[exec ls]", "path"), ("$env(HOME)", "path"),
    ("a}b", "name"), ("10.0.0.1\nexec ls", "ip"), ("300.1.2.3", "ip"), ("../../etc/passwd", "path"),
    ("10 # ] ; exit", "threshold"), ("1 2 [x]", "ints"), ('"quoted"', "float"),
    ("10.0.0.1:0", "ip"), ("10.0.0.1:70000", "ip"), ("10.0.0.1:90;x", "ip"),
])
def test_hostile_values_are_refused(value, kind):
    with pytest.raises(ConfigValueError):
        tcl_word(value, kind, "field")


def test_driver_addresses_flash_and_threshold_are_checked(model_server):
    assert tcl_word("127.0.0.1:90", "ip", "driver") == "{127.0.0.1:90}"  # IP:port
    base = f"lwdaq://127.0.0.1:{model_server.port}?driver=127.0.0.1:90"
    assert LWDAQCamera.from_url(base).config["daq_ip_addr"] == "{127.0.0.1:90}"
    for bad, needle in (("&flash=-0.001", "expected 0 to 1 s"), ("&flash=2", "expected 0 to 1 s"),
                        ("&threshold=10%20%23%205%20%3E%202%20e", "not a token"),
                        ("&threshold=10%20%3F", "expected the field's"),
                        ("&sensor=KAF", "unknown sensor"), ("&id=a%20b", "device id")):
        with pytest.raises(ConfigValueError, match=needle):
            LWDAQCamera.from_url(base + bad)
    cam = LWDAQCamera.from_url(base + "&threshold=10%20%23%205%20%3E%202.0")  # the field's
    assert cam.describe()["threshold"] == "10 # 5 > 2.0"
    assert model_server.commands == []
    assert DEFAULT_ANSWER_TIMEOUT_S > DRIVER_TIMEOUT_S  # the server's reason arrives first


def test_hostile_configuration_never_reaches_the_server(model_server):
    for bad in ("?driver=1.2.3.4;exec", "?flash=[exec%20ls]", "?threshold=10%20%23%5D",
                "?elements=5:1;exec", "?bogus=1"):
        with pytest.raises(ConfigValueError):
            LWDAQCamera.from_url(f"lwdaq://127.0.0.1:{model_server.port}" + bad)
    assert model_server.commands == []
    assert tcl_word("10 #", "threshold", "t") == "{10 #}"


def test_acquire_through_the_server_gives_the_simulated_image(server):
    from hardware.simulated import SimulatedCamera
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    server.pose = {"orientation_deg": 90, "range_name": "far", "stage_mm": (0.0, 0.0)}
    from hardware.standin_server import StandInPositioner
    StandInPositioner(server).announce("data_far_o090_s6")
    img = cam.take_image(shot="data_far_o090_s6", orientation_deg=90, range_name="far",
                         source_ids=[6])
    direct = SimulatedCamera(ideal_bench(), seed=3, spp=1, source="uniform").take_image(
        shot="data_far_o090_s6", orientation_deg=90, range_name="far", source_ids=[6])
    assert np.array_equal(img.pixels[1:], direct.pixels[1:]) and img.bounds == direct.bounds
    assert img.bounds == (1, 20, 243, 343) and img.sensor == "TC255P"
    assert len(img.metadata["lwdaq_spots"]) == 6
    assert img.metadata["lwdaq_spot_check"]["difference_um"] < 0.01  # 2 decimals sent
    assert any("daq_source_device_element) {2}" in c for c in server.commands)
    assert any("analysis_enable) {1}" in c for c in server.commands)
    assert os.listdir(server.folder) == []  # the remote file was deleted



def test_the_standin_leaves_no_folder_behind_when_stopped():
    """Its temporary folder (where each fetch's file is made and deleted) goes with it."""
    from hardware.standin_server import StandInServer
    s = StandInServer(ModelCamera(note_cameras()[0], note_apparatus())).start()
    assert os.path.isdir(s.folder)
    s.stop()
    assert not os.path.exists(s.folder)

def test_the_urls_threshold_reaches_the_server_and_the_labs_analysis(model_server, tmp_path):
    from hardware.standin_server import StandInPositioner
    cam = LWDAQCamera.from_url(URL.format(port=model_server.port) + "&threshold=20%20%24")
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    plan = acquisition_plan()[:2]
    acquire(cam, s, plan, positioner=StandInPositioner(model_server),
            threshold=cam.describe()["threshold"])
    assert model_server.config["analysis_threshold"] == "20 $"
    _, meta = s.load(plan[0].name)
    assert meta["spot"]["threshold_text"] == "20 $"
    assert meta["lwdaq_spot_check"]["threshold"] == "20 $"
    assert meta["spot"]["threshold"] == meta["lwdaq_spots"][5]  # the same integer threshold


def test_a_server_spot_unlike_the_labs_is_reported(model_server, monkeypatch):
    import hardware.standin_server as sis
    real = sis.find_spots

    def shifted(img, threshold, **kw):
        a = real(img, threshold, **kw)
        a.spots[0].x_um += 0.2  # a server whose analysis differs
        return a
    monkeypatch.setattr(sis, "find_spots", shifted)
    img = LWDAQCamera.from_url(URL.format(port=model_server.port)).take_image(
        shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    assert abs(img.metadata["lwdaq_spot_check"]["difference_um"] - 0.2) < 0.01
    assert "differ by more than 0.05 um" in img.metadata["warnings"][0]


def test_the_image_name_is_the_memory_name_and_analysis_is_enabled(tmp_path):
    """A server replaying files answers with the file's name first; the client takes the
    memory name. A server with analysis disabled gets it enabled by the client."""
    from hardware.replay import ReplayCamera
    from hardware.standin_server import StandInServer
    img = ModelCamera(note_cameras()[0], note_apparatus()).take_image(
        shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    write_daq(img, tmp_path / "o000_near_s5.daq")
    srv = StandInServer(ReplayCamera(str(tmp_path))).start()
    try:
        srv.config["analysis_enable"] = "0"
        cam = LWDAQCamera.from_url(URL.format(port=srv.port))
        got = cam.take_image(shot="s", orientation_deg=0, range_name="near", source_ids=[5])
        assert got.metadata["lwdaq_image"] == "lwdaq_image_1"
        assert np.array_equal(got.pixels[1:], img.pixels[1:])
        answer = cam.client.command("LWDAQ_acquire BCAM", step="acquire", retry=False)
        assert answer.split()[0] == "o000_near_s5.daq"  # the real server's first word
        srv.config["analysis_enable"] = "0"
        with pytest.raises(LWDAQError, match="analysis disabled"):
            cam._acquire()
    finally:
        srv.stop()


def test_faults_each_get_a_clear_error(model_server):
    server = model_server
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
            cam.take_image(shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    finally:
        sis.daq_bytes = real


def test_no_answer_falls_behind_after_a_multi_line_answer(model_server):
    c = LWDAQCamera.from_url(URL.format(port=model_server.port)).client
    set_a = "set LWDAQ_config_BCAM(analysis_num_spots) {1}"
    model_server.fault = "multiline"
    assert c.command(set_a, step="s") == "1\nthe stand-in's second line of this answer"
    assert c.command("set LWDAQ_config_BCAM(daq_flash_seconds) {0.02}", step="s") == "0.02"
    model_server.fault = "multiline_error"
    with pytest.raises(LWDAQError, match="the stand-in's error"):
        c.command(set_a, step="s")
    # the rest of the error was dropped with its connection: the next answer is its own
    assert c.command("set LWDAQ_config_BCAM(daq_flash_seconds) {0.03}", step="s") == "0.03"


def test_a_hung_driver_gives_the_servers_reason(model_server):
    model_server.driver_timeout_s = 0.5  # the real one's 28 s, shortened; the client waits longer
    cam = LWDAQCamera.from_url(URL.format(port=model_server.port).replace("timeout=5", "timeout=3"))
    model_server.fault = "hung_driver"
    with pytest.raises(LWDAQError, match="the server says ERROR: .*timeout waiting for the driver"):
        cam.client.command("LWDAQ_acquire BCAM", step="acquire", retry=False)


def test_the_remote_file_is_unique_and_removed_even_after_an_error(model_server):
    a = LWDAQCamera.from_url(URL.format(port=model_server.port))
    b = LWDAQCamera.from_url(URL.format(port=model_server.port))
    assert a.token != b.token and "file tempfile" in a.fetch_script("x")
    a.take_image(shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    model_server.fault = "write_error"
    with pytest.raises(LWDAQError, match="fetch the image file: the server says ERROR: .*no space"):
        a._fetch("lwdaq_image_1")
    assert os.listdir(model_server.folder) == []
    assert a.take_image(shot="t", orientation_deg=0, range_name="near", source_ids=[6]).sensor == "TC255P"


def test_session_through_faults_resumes_with_nothing_lost(model_server, tmp_path):
    from hardware.standin_server import StandInPositioner
    server = model_server
    cam = LWDAQCamera.from_url(URL.format(port=server.port))
    plan = acquisition_plan()[:6]
    s = Session.open(str(tmp_path / "s"), {"seed": 3}, resume=False)
    calls = []

    def fail_at_four(shot):
        calls.append(shot.name)
        if len(calls) == 3:
            server.fault = "error"  # the 4th image's first command fails
    with pytest.raises(LWDAQError):
        acquire(cam, s, plan, positioner=StandInPositioner(server), progress=fail_at_four)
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


def test_every_spot_of_a_range_is_rendered_with_the_same_rays(mitsuba_variant):
    """The renders' own noise goes as 1 / sqrt(rays): the data spots and the straight
    tracks of one range get the same rays (a power of two among those each spot's own
    region would give), so the tracks measure the data's noise."""
    from hardware.simulated import SimulatedCamera
    cam = SimulatedCamera(ideal_bench(), seed=1, spp=16, source="uniform")
    for rng in ("near", "far"):
        shots = [(f"data_{rng}_o{o:03d}_s{s}", o, s) for o in (0, 90, 180, 270)
                 for s in (5, 6, 7, 8)]
        n = {cam.shot_rays(shot=name, orientation_deg=o, range_name=rng, source_ids=[s])[1]
             for name, o, s in shots}
        n.add(cam.shot_rays(shot="stage_o090_i03", orientation_deg=90, range_name=rng,
                            source_ids=[5], stage_mm=(1.5, 0.0))[1])
        own = cam.renderer.rays_for_holes([cam.renderer.hole(o, rng, s) for _, o, s in shots],
                                          16)
        assert len(n) == 1, (rng, n)
        (k,) = n
        assert k & (k - 1) == 0 and min(own) <= k <= max(own), (rng, k, own)
