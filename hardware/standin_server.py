"""A STAND-IN for the LWDAQ System Server, for tests and examples only.

No BCAM exists here, so this small TCP server speaks the System Server's line protocol
(execute mode) for exactly the commands `hardware.lwdaq` sends: `set` of and reads from
`LWDAQ_config_BCAM(...)`/`LWDAQ_info_BCAM(...)`, `LWDAQ_acquire BCAM`, and the one fetch
command (a `file tempfile` the server names, `LWDAQ_write_image_file` into it, read back
as base64, deleted inside a `catch`), inside the client's marker wrapper. It is not Tcl and
not LWDAQ: it must not be used outside tests and examples, and it binds to 127.0.0.1 only.

It reproduces the real server on each point where a client can go wrong, so that a test
that passes against it would pass against the real one:
- one line per answer, nothing for an empty result, `ERROR: ...` for what it cannot do,
  a close on a line holding only the close character (0x04); an answer or error may span
  several lines (faults "multiline", "multiline_error"), as the real server's do;
- the acquired image carries the driver's analysis bounds (`core.sensors`, e.g. TC255P
  top 1, left 20, bottom 243, right 343), whatever the camera behind it gave;
- image files are written short, trailing zero bytes dropped, as the field writes them;
- `LWDAQ_acquire BCAM` answers the result's first word as the real server does (a replayed
  file's name when the image came from a file, else the memory name) and the image's
  memory name is in `LWDAQ_config_BCAM(memory_name)`; with `analysis_enable` 0 the result
  is empty; the spot numbers are the field's analysis with the configured threshold;
- temporary files are made in its own temporary folder under unique names and deleted
  even when writing fails (fault "write_error");
- a hung driver (fault "hung_driver") answers after DRIVER_TIMEOUT_S (28 s, as measured on
  a real server; `server.driver_timeout_s` shortens it for tests) with an `ERROR:` line;
  the words of its error messages are the stand-in's own, not LWDAQ's.

Order of calls: `StandInServer(camera)` (any CameraAdapter: the simulated camera or a
replay folder) -> `server.start()` -> `server.port`; the pose (orientation, range, stage)
is set by `StandInPositioner(server)` in-process or `StandInNetworkPositioner` over a
connection (a stand-in-only command), as an operator would move the real camera, and
each image's shot is announced to it the same way (`bcamlab_standin_shot NAME`, so that
its simulated camera renders that shot: a resumed session through the stand-in is the
session it resumes; without a stand-in positioner each image is its own
`lwdaq_image_N`);
`server.fault = "close" | "silent" | "garbage" | "error" | "multiline" | "multiline_error"
| "hung_driver" | "write_error" | "lost" | "late"` makes the next answer fail ("silent":
the command is not run and not answered; "lost": it is run, its answer lost, as on a
dropped connection; "late": a stale answer with an earlier command's marker comes first;
`server.fault_on = TEXT` keeps the fault for the next line holding TEXT);
`server.stop()`.
"""
from __future__ import annotations

import argparse
import base64
import dataclasses
import os
import re
import shutil
import socketserver
import tempfile
import threading
import time

from virtual_bench.core.images import daq_bytes
from virtual_bench.core.sensors import sensor_for_size
from virtual_bench.core.spots import find_spots

from .adapter import Positioner, check_shot
from .lwdaq import SystemServerClient
from .replay import ReplayCamera

#: The real server's driver timeout, about 28 s as measured.
DRIVER_TIMEOUT_S = 28.0
MARK = re.compile(r"^set bcamlab_r \[(?P<cmd>.*)\]; append bcamlab_r \{ (?P<m><bcam-lab \d+>)\}$",
                  re.S)
SET = re.compile(r"^set (LWDAQ_(?:config|info)_BCAM)\((\w+)\) \{([^{}]*)\}$")
GET = re.compile(r"^set (LWDAQ_(?:config|info)_BCAM)\((\w+)\)$")
_T = r"bcamlab_[0-9a-f]{8}"
FETCH = re.compile(
    rf"^close \[file tempfile (?P<t>{_T})_p bcamlab\.daq\]; "
    r"set (?P=t)_e \[catch \{LWDAQ_write_image_file \{(?P<name>\w+)\} \$(?P=t)_p; "
    r"set (?P=t)_f \[open \$(?P=t)_p rb\]; "
    r"set (?P=t)_d \[binary encode base64 \[read \$(?P=t)_f\]\]; close \$(?P=t)_f\} (?P=t)_m\]; "
    r"file delete -- \$(?P=t)_p; if \{\$(?P=t)_e\} \{error \$(?P=t)_m\}; "
    r"lindex \[list \$(?P=t)_d \[unset (?P=t)_d (?P=t)_e (?P=t)_m (?P=t)_p\]\] 0$")
# stand-in only (no LWDAQ command): where the "operator" has put the camera and block
POSE = re.compile(r"^bcamlab_standin_pose (0|90|180|270) (near|far) (-?[\d.]+) (-?[\d.]+)$")
# stand-in only: the shot the next acquisition is of (its camera renders that shot)
SHOT = re.compile(r"^bcamlab_standin_shot ([A-Za-z0-9_.-]{1,64})$")
FAULTS = ("close", "silent", "garbage", "error", "multiline", "multiline_error", "hung_driver",
          "write_error", "lost", "late")


class StandInServer:
    """The stand-in (module docstring). elements: {LED element: source id}."""

    def __init__(self, camera, *, elements=None, port: int = 0):
        self.camera = camera
        self.elements = elements or {1: 5, 2: 6, 3: 7, 4: 8}
        self.config = {"image_source": "daq", "analysis_enable": "1"}
        self.info = {"daq_image_width": "344", "daq_image_height": "244"}
        self.images: dict[str, object] = {}
        self.pose = {"orientation_deg": 0, "range_name": "near", "stage_mm": (0.0, 0.0)}
        self.shot: str | None = None  # announced by a stand-in positioner, else its own name
        self.fault: str | None = None
        self.fault_on: str | None = None  # the fault waits for a line holding this text
        self.driver_timeout_s = DRIVER_TIMEOUT_S
        self.commands: list[str] = []
        self.folder = tempfile.mkdtemp(prefix="bcam-standin-")
        self._n = 0
        self._tcp = self._make_tcp(port)
        self.port = self._tcp.server_address[1]
        self._thread = threading.Thread(target=self._tcp.serve_forever, daemon=True)

    def _make_tcp(self, port: int):
        server = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self):
                for raw in self.rfile:
                    line = raw.decode("latin-1").rstrip("\r\n")
                    if line == "\x04":
                        return
                    answer = server.answer(line)
                    if answer == "__close__":
                        return
                    if answer is not None:
                        self.wfile.write((answer + "\n").encode("latin-1"))

        class TCP(socketserver.ThreadingTCPServer):
            allow_reuse_address = True
            daemon_threads = True  # a client that never closes does not hold stop()
            block_on_close = False

        return TCP(("127.0.0.1", port), Handler)

    def start(self) -> "StandInServer":
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stops serving and removes its temporary folder (the fetches' files, each
        deleted already, and the folder itself)."""
        self._tcp.shutdown()
        self._tcp.server_close()
        shutil.rmtree(self.folder, ignore_errors=True)

    def answer(self, line: str) -> str | None:
        """The line(s) the real server would send for one received line (None: none)."""
        self.commands.append(line)
        fault = None
        if self.fault is not None and (self.fault_on is None or self.fault_on in line):
            fault, self.fault, self.fault_on = self.fault, None, None
        if fault is not None and fault not in FAULTS:
            raise ValueError(f"fault {fault!r}: expected one of {', '.join(FAULTS)}")
        if fault == "silent":
            return None
        if fault == "close":
            return "__close__"
        if fault == "garbage":
            return "\x00\x7f<<garbage>>"
        if fault == "multiline_error":
            return "ERROR: the stand-in's error\n    while executing its first line"
        m = MARK.match(line)
        if fault == "error" or not m:
            return "ERROR: invalid command name \"" + line.split(" ")[0][:40] + "\""
        try:
            result = self._run(m.group("cmd"), fault)
        except Exception as e:  # the real server reports a Tcl error the same way
            return None if fault == "lost" else f"ERROR: {e}"
        if fault == "lost":
            return None
        if fault == "late":
            result = f"a stale answer <bcam-lab 0>\n{result}"
        if fault == "multiline":
            result = f"{result}\nthe stand-in's second line of this answer"
        return (result + " " + m.group("m")) if result is not None else None

    def _run(self, cmd: str, fault: str | None) -> str:
        if (m := SET.match(cmd)):
            table = self.config if m.group(1).endswith("config_BCAM") else self.info
            table[m.group(2)] = m.group(3)
            return m.group(3)
        if (m := GET.match(cmd)):
            table = self.config if m.group(1).endswith("config_BCAM") else self.info
            if m.group(2) not in table:
                raise KeyError(f"can't read \"{m.group(1)}({m.group(2)})\": no such element")
            return table[m.group(2)]
        if (m := POSE.match(cmd)):
            self.pose = {"orientation_deg": int(m.group(1)), "range_name": m.group(2),
                         "stage_mm": (float(m.group(3)), float(m.group(4)))}
            return "pose"
        if (m := SHOT.match(cmd)):
            self.shot = m.group(1)
            return "shot"
        if cmd == "LWDAQ_acquire BCAM":
            return self._acquire(hung=fault == "hung_driver")
        if (m := FETCH.match(cmd)):
            return self._fetch(m.group("name"), fail=fault == "write_error")
        raise ValueError(f"invalid command name \"{cmd.split(' ')[0][:40]}\"")

    def _fetch(self, name: str, *, fail: bool) -> str:
        """file tempfile, LWDAQ_write_image_file (short), read back, delete: always."""
        fd, path = tempfile.mkstemp(prefix="bcamlab", suffix=".daq", dir=self.folder)
        os.close(fd)
        try:
            if name not in self.images:
                raise KeyError(f"image \"{name}\" does not exist")
            if fail:
                raise OSError(f"error writing \"{path}\": no space left on device")
            with open(path, "wb") as f:
                f.write(daq_bytes(self.images[name], short=True))
            with open(path, "rb") as f:
                return base64.b64encode(f.read()).decode("ascii")
        finally:
            os.remove(path)

    def _acquire(self, *, hung: bool) -> str:
        if hung:
            time.sleep(self.driver_timeout_s)
            raise TimeoutError(f"timeout waiting for the driver at "
                               f"{self.config.get('daq_ip_addr', '?')} (stand-in)")
        els = [int(e) for e in self.config.get("daq_source_device_element", "").split()]
        ids = [self.elements[e] for e in els]
        shot, self.shot = self.shot or f"lwdaq_image_{self._n + 1}", None
        img = self.camera.take_image(shot=shot, source_ids=ids, **self.pose)
        sensor = sensor_for_size(img.pixels.shape[1], img.pixels.shape[0])
        if sensor is not None:  # a real acquisition analyses the driver's bounds
            img = dataclasses.replace(img, bounds=sensor.driver_bounds)
            self.info.update(daq_image_width=str(sensor.columns),
                             daq_image_height=str(sensor.rows))
        self._n += 1
        name = f"lwdaq_image_{self._n}"
        self.images[name] = img
        self.config["memory_name"] = name
        if self.config.get("analysis_enable") == "0":
            return ""
        a = find_spots(img, self.config.get("analysis_threshold", "10 #"),
                       num_spots=int(self.config.get("analysis_num_spots", "1")))
        nums = " ".join("%.2f %.2f %d %d %.3f %d" % tuple(s.field_values()) for s in a.spots)
        replayed = img.metadata.get("replayed_from")
        first = os.path.basename(replayed) if replayed else name
        return f"{first} {nums}".strip()


class StandInPositioner(Positioner):
    """Moves the stand-in's camera: what an operator does to the real one."""

    def __init__(self, server: StandInServer):
        self.server = server

    def move_to(self, *, orientation_deg: int, range_name: str, stage_mm) -> str:
        self.server.pose = {"orientation_deg": orientation_deg, "range_name": range_name,
                            "stage_mm": tuple(stage_mm)}
        return "confirm"

    def announce(self, shot: str) -> None:
        self.server.shot = shot


class StandInNetworkPositioner(Positioner):
    """The stand-in's pose set over its own connection (`--positioner standin`): the
    operator's part, for a stand-in server in another process. Stand-in only."""

    def __init__(self, host: str, port: int):
        self.client = SystemServerClient(host, port)

    def move_to(self, *, orientation_deg: int, range_name: str, stage_mm) -> str:
        x, y = (float(v) for v in stage_mm)
        self.client.command(f"bcamlab_standin_pose {int(orientation_deg)} "
                            f"{'near' if range_name == 'near' else 'far'} {x:.6f} {y:.6f}",
                            step="set the stand-in's pose")
        return "confirm"

    def announce(self, shot: str) -> None:
        self.client.command(f"bcamlab_standin_shot {check_shot(shot)}",
                            step="tell the stand-in the shot")


def main(argv=None) -> int:
    """`python -m hardware.standin_server [--port 1090] [--seed S] [--replay DIR]`: serve
    the simulated camera (or a replay folder) on 127.0.0.1 until interrupted."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=1090)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--replay")
    a = ap.parse_args(argv)
    if a.replay:
        camera = ReplayCamera(a.replay)
    else:  # deferred: the simulated camera needs Mitsuba, a replay stand-in does not
        from virtual_bench.core.bench import default_bench

        from .simulated import SimulatedCamera
        camera = SimulatedCamera(default_bench(), seed=a.seed, spp=a.spp)
    server = StandInServer(camera, port=a.port).start()
    print(f"stand-in System Server (tests and examples only) on 127.0.0.1:{server.port}",
          flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
