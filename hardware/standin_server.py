"""A STAND-IN for the LWDAQ System Server, for tests and examples only.

No BCAM exists here, so this small TCP server speaks the System Server's line protocol
(execute mode) for exactly the commands `hardware.lwdaq` sends: `set` of and reads from
`LWDAQ_config_BCAM(...)`/`LWDAQ_info_BCAM(...)`, `LWDAQ_acquire BCAM`,
`LWDAQ_write_image_file`, reading a file back as base64 and `file delete`, inside the
client's marker wrapper. As the real server does, it sends one line per command, sends
nothing for an empty result, answers `ERROR: ...` for what it cannot do, and closes on a
line holding only the close character (0x04). It is not Tcl and not LWDAQ: it must not be
used outside tests and examples, and it binds to 127.0.0.1 only.

Order of calls: `StandInServer(camera)` (any CameraAdapter: the simulated camera or a
replay folder) -> `server.start()` -> `server.port`; the pose (orientation, range, stage)
is set by `StandInPositioner(server)` in-process or `StandInNetworkPositioner` over a
connection (a stand-in-only command), as an operator would move the real camera;
`server.fault = "close" | "silent" | "garbage" | "error"` makes the next answer fail;
`server.stop()`.
"""
from __future__ import annotations

import argparse
import base64
import os
import re
import socketserver
import tempfile
import threading
import time

from virtual_bench.core.images import daq_bytes
from virtual_bench.core.spots import find_spots

from .adapter import Positioner
from .lwdaq import SystemServerClient
from .replay import ReplayCamera

MARK = re.compile(r"^set bcamlab_r \[(?P<cmd>.*)\]; append bcamlab_r \{ (?P<m><bcam-lab>)\}$")
SET = re.compile(r"^set (LWDAQ_(?:config|info)_BCAM)\((\w+)\) \{([^{}]*)\}$")
GET = re.compile(r"^set (LWDAQ_(?:config|info)_BCAM)\((\w+)\)$")
WRITE = re.compile(r"^LWDAQ_write_image_file \{([\w.]+)\} \{([\w./-]+)\}$")
FETCH = re.compile(r"^set bcamlab_f \[open \{([\w./-]+)\} rb\]; set bcamlab_d \[binary encode "
                   r"base64 \[read \$bcamlab_f\]\]; close \$bcamlab_f; set bcamlab_d$")
DELETE = re.compile(r"^file delete \{([\w./-]+)\}$")
# stand-in only (no LWDAQ command): where the "operator" has put the camera and block
POSE = re.compile(r"^bcamlab_standin_pose (0|90|180|270) (near|far) (-?[\d.]+) (-?[\d.]+)$")


class StandInServer:
    """The stand-in (module docstring). elements: {LED element: source id}."""

    def __init__(self, camera, *, elements=None, port: int = 0):
        self.camera = camera
        self.elements = elements or {1: 5, 2: 6, 3: 7, 4: 8}
        self.config = {"image_source": "daq"}
        self.info = {"daq_image_width": "344", "daq_image_height": "244",
                     "analysis_pixel_size_um": "10"}
        self.images: dict[str, object] = {}
        self.pose = {"orientation_deg": 0, "range_name": "near", "stage_mm": (0.0, 0.0)}
        self.fault: str | None = None
        self.commands: list[str] = []
        self.folder = tempfile.mkdtemp(prefix="bcam-standin-")
        self._n = 0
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

        self._tcp = TCP(("127.0.0.1", port), Handler)
        self.port = self._tcp.server_address[1]
        self._thread = threading.Thread(target=self._tcp.serve_forever, daemon=True)

    def start(self) -> "StandInServer":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._tcp.shutdown()
        self._tcp.server_close()

    def answer(self, line: str) -> str | None:
        """The line the real server would send for one received line (None: no line)."""
        self.commands.append(line)
        fault, self.fault = self.fault, None
        if fault == "silent":
            return None
        if fault == "close":
            return "__close__"
        if fault == "garbage":
            return "\x00\x7f<<garbage>>"
        m = MARK.match(line)
        if fault == "error" or not m:
            return "ERROR: invalid command name \"" + line.split(" ")[0][:40] + "\""
        try:
            result = self._run(m.group("cmd"))
        except Exception as e:  # the real server reports a Tcl error the same way
            return f"ERROR: {e}"
        return (result + " " + m.group("m")) if result is not None else None

    def _run(self, cmd: str) -> str:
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
        if cmd == "LWDAQ_acquire BCAM":
            return self._acquire()
        if (m := WRITE.match(cmd)):
            if m.group(1) not in self.images:
                raise KeyError(f"image \"{m.group(1)}\" does not exist")
            path = self._local(m.group(2))
            with open(path, "wb") as f:
                f.write(daq_bytes(self.images[m.group(1)]))
            return ""
        if (m := FETCH.match(cmd)):
            with open(self._local(m.group(1)), "rb") as f:
                return base64.b64encode(f.read()).decode("ascii")
        if (m := DELETE.match(cmd)):
            os.remove(self._local(m.group(1)))
            return ""
        raise ValueError(f"invalid command name \"{cmd.split(' ')[0][:40]}\"")

    def _local(self, remote: str) -> str:
        """Remote paths land in the stand-in's own temporary folder, by base name."""
        return os.path.join(self.folder, os.path.basename(remote))

    def _acquire(self) -> str:
        els = [int(e) for e in self.config.get("daq_source_device_element", "").split()]
        ids = [self.elements[e] for e in els]
        img = self.camera.take_image(source_ids=ids, **self.pose)
        self._n += 1
        name = f"lwdaq_image_{self._n}"
        self.images[name] = img
        a = find_spots(img, self.config.get("analysis_threshold", "10 #"),
                       num_spots=int(self.config.get("analysis_num_spots", "1")))
        nums = " ".join("%.2f %.2f %d %d %.3f %d" % tuple(s.field_values()) for s in a.spots)
        return f"{name} {nums}".strip()


class StandInPositioner(Positioner):
    """Moves the stand-in's camera: what an operator does to the real one."""

    def __init__(self, server: StandInServer):
        self.server = server

    def move_to(self, *, orientation_deg: int, range_name: str, stage_mm) -> str:
        self.server.pose = {"orientation_deg": orientation_deg, "range_name": range_name,
                            "stage_mm": tuple(stage_mm)}
        return "confirm"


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
