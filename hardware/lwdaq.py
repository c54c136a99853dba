"""A real BCAM through the field's LWDAQ System Server: a TCP client and the camera adapter.

Order of calls: `LWDAQCamera.from_url("lwdaq://HOST:PORT?driver=IP&socket=8&...")`
(validates every value) -> `camera.take_image(...)`: configure the BCAM instrument
(`LWDAQ_config_BCAM(...)`: driver address, sockets, elements, flash time, the sources to
flash, threshold), `LWDAQ_acquire BCAM` (the image name and six numbers per spot), then
`LWDAQ_write_image_file` into the server's temporary folder and the file's bytes back
(base64), then the file deleted. Every command ends with a marker, because the server
sends no line for an empty result. Timeouts on connect and on every answer; a lost
connection is re-opened and a command that only reads or sets is retried once;
`LWDAQ_acquire` is not retried blindly (it flashes the LEDs).

The server runs whatever it is sent: every value goes through `hardware.tcl.tcl_word`.
Never point this at anything but loopback or a trusted lab network.
"""
from __future__ import annotations

import base64
import socket
import time
from collections.abc import Sequence
from urllib.parse import parse_qs, urlparse

from virtual_bench.core.images import ImageFileError, image_from_daq_bytes

from .adapter import CameraAdapter
from .tcl import ConfigValueError, tcl_word

MARKER = "<bcam-lab>"
CLOSE = b"\x04\n"
DEFAULT_PORT = 1090


class LWDAQError(RuntimeError):
    """A step of talking to the System Server failed; the message names the step."""


class SystemServerClient:
    """A line-based client of the LWDAQ System Server (execute mode)."""

    def __init__(self, host: str, port: int = DEFAULT_PORT, *, connect_timeout_s: float = 5.0,
                 answer_timeout_s: float = 30.0):
        self.host, self.port = host, int(port)
        self.connect_timeout_s, self.answer_timeout_s = connect_timeout_s, answer_timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""

    def connect(self) -> None:
        """Open the connection (a refused or unreachable server raises LWDAQError)."""
        self.close()
        try:
            self._sock = socket.create_connection((self.host, self.port),
                                                  timeout=self.connect_timeout_s)
        except OSError as e:
            raise LWDAQError(f"connect to the System Server at {self.host}:{self.port}: "
                             f"{e.strerror or e}") from None
        self._sock.settimeout(self.answer_timeout_s)
        self._buf = b""

    def close(self) -> None:
        """Send the close character and close the socket."""
        if self._sock is not None:
            try:
                self._sock.sendall(CLOSE)
            except OSError:
                pass
            self._sock.close()
            self._sock = None

    def _line(self, step: str) -> str:
        deadline = time.monotonic() + self.answer_timeout_s
        while b"\n" not in self._buf:
            if time.monotonic() > deadline:
                raise LWDAQError(f"{step}: no answer within {self.answer_timeout_s:g} s")
            try:
                chunk = self._sock.recv(65536)
            except socket.timeout:
                raise LWDAQError(f"{step}: no answer within {self.answer_timeout_s:g} s") \
                    from None
            except OSError as e:
                raise LWDAQError(f"{step}: connection lost: {e}") from None
            if not chunk:
                raise LWDAQError(f"{step}: the server closed the connection mid-answer")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode("latin-1").rstrip("\r")

    def command(self, tcl: str, *, step: str, retry: bool = True) -> str:
        """Run one Tcl command; returns its result (the marker removed). An `ERROR:`
        answer, a garbage answer or a broken connection raises LWDAQError naming step."""
        wrapped = f"set bcamlab_r [{tcl}]; append bcamlab_r {{ {MARKER}}}"
        for attempt in (0, 1):
            try:
                if self._sock is None:
                    self.connect()
                self._sock.sendall(wrapped.encode("latin-1") + b"\n")
                answer = self._line(step)
                break
            except LWDAQError:
                self.close()
                if not retry or attempt == 1:
                    raise
        if answer.startswith("ERROR:"):
            raise LWDAQError(f"{step}: the server says {answer}")
        if not answer.endswith(MARKER):
            raise LWDAQError(f"{step}: unexpected answer {answer[:80]!r} (no end marker): "
                             "is this an LWDAQ System Server in execute mode?")
        return answer[: -len(MARKER)].rstrip(" ")


class LWDAQCamera(CameraAdapter):
    """A BCAM read out by LWDAQ (see the module docstring).

    config: driver_ip, driver_socket, mux_socket, device_element, source_driver_socket,
    source_mux_socket, flash_seconds, threshold, and elements: {source id: LED element}.
    """

    KINDS = {"daq_ip_addr": "ip", "daq_driver_socket": "int", "daq_mux_socket": "int",
             "daq_device_element": "ints", "daq_source_driver_socket": "int",
             "daq_source_mux_socket": "int", "daq_flash_seconds": "float",
             "analysis_threshold": "threshold", "analysis_num_spots": "int"}

    def __init__(self, client: SystemServerClient, config: dict, elements: dict,
                 *, remote_dir: str = "/tmp", id: str = "BCAM"):
        self.client, self.elements, self.id = client, dict(elements), id
        self.remote_dir = tcl_word(remote_dir, "path", "remote_dir")[1:-1]
        self.config = {}
        for key, value in config.items():
            if key not in self.KINDS:
                raise ConfigValueError(f"unknown BCAM configuration {key!r}: expected one of "
                                       + ", ".join(self.KINDS))
            self.config[key] = tcl_word(value, self.KINDS[key], key)
        for sid, el in self.elements.items():
            tcl_word(el, "int", f"element of source {sid}")
        self._n = 0

    @classmethod
    def from_url(cls, url: str) -> "LWDAQCamera":
        """lwdaq://HOST:PORT?driver=IP&socket=N&element=N&source_socket=N&flash=S&
        threshold=T&elements=5:1,6:2,7:3,8:4&timeout=S"""
        u = urlparse(url)
        if u.scheme != "lwdaq" or not u.hostname:
            raise ConfigValueError(f"camera {url!r}: expected lwdaq://HOST:PORT?...")
        q = {k: v[-1] for k, v in parse_qs(u.query).items()}
        known = {"driver", "socket", "mux", "element", "source_socket", "source_mux",
                 "flash", "threshold", "elements", "timeout", "id"}
        bad = sorted(set(q) - known)
        if bad:
            raise ConfigValueError(f"camera {url!r}: unknown option {bad[0]!r}; expected "
                                   + ", ".join(sorted(known)))
        config = {"daq_ip_addr": q.get("driver", "10.0.0.37"),
                  "daq_driver_socket": q.get("socket", "1"), "daq_mux_socket": q.get("mux", "1"),
                  "daq_device_element": q.get("element", "2"),
                  "daq_source_driver_socket": q.get("source_socket", "2"),
                  "daq_source_mux_socket": q.get("source_mux", "1"),
                  "daq_flash_seconds": q.get("flash", "0.001"),
                  "analysis_threshold": q.get("threshold", "10 #"),
                  "analysis_num_spots": "1"}
        try:
            elements = dict(tuple(int(x) for x in pair.split(":"))
                            for pair in q.get("elements", "5:1,6:2,7:3,8:4").split(","))
        except ValueError:
            raise ConfigValueError(f"camera {url!r}: elements: expected SOURCE:ELEMENT pairs "
                                   "like 5:1,6:2") from None
        timeout = float(q.get("timeout", "30"))
        client = SystemServerClient(u.hostname, u.port or DEFAULT_PORT, answer_timeout_s=timeout)
        return cls(client, config, elements, id=q.get("id", "BCAM"))

    def describe(self) -> dict:
        return {"kind": "lwdaq", "id": self.id, "server": f"{self.client.host}:{self.client.port}",
                "sensor": "TC255P", "pitch_um": 10.0,
                "config": {k: v[1:-1] for k, v in self.config.items()}}

    def take_image(self, *, orientation_deg: int, range_name: str, source_ids: Sequence[int],
                   stage_mm=(0.0, 0.0)):
        try:
            flash = " ".join(str(self.elements[int(s)]) for s in source_ids)
        except KeyError as e:
            raise ConfigValueError(f"source {e.args[0]} has no LED element: expected one of "
                                   + ", ".join(map(str, self.elements))) from None
        c = self.client
        settings = dict(self.config, daq_source_device_element=tcl_word(flash, "ints", "flash"),
                        image_source="{daq}")
        for key, word in settings.items():
            c.command(f"set LWDAQ_config_BCAM({key}) {word}", step=f"configure {key}")
        answer = c.command("LWDAQ_acquire BCAM", step="acquire", retry=False)
        fields = answer.split()
        if not fields or fields[0].startswith("ERROR"):
            raise LWDAQError(f"acquire: unexpected result {answer[:80]!r}")
        name = tcl_word(fields[0], "path", "image name")
        try:
            numbers = [float(x) for x in fields[1:]]
        except ValueError:
            raise LWDAQError(f"acquire: spot results are not numbers: {answer[:80]!r}") from None
        self._n += 1
        remote = tcl_word(f"{self.remote_dir}/bcamlab_{self._n}.daq", "path", "remote file")
        c.command(f"LWDAQ_write_image_file {name} {remote}", step="write the image file")
        b64 = c.command(f"set bcamlab_f [open {remote} rb]; set bcamlab_d [binary encode "
                        f"base64 [read $bcamlab_f]]; close $bcamlab_f; set bcamlab_d",
                        step="fetch the image file")
        c.command(f"file delete {remote}", step="delete the remote image file")
        try:
            data = base64.b64decode(b64, validate=True)
            img = image_from_daq_bytes(data, f"{self.describe()['server']}:{name[1:-1]}")
        except (ValueError, ImageFileError) as e:
            raise LWDAQError(f"fetch the image file: {e}") from None
        img.metadata.update({"camera": self.describe(), "lwdaq_image": name[1:-1],
                             "lwdaq_spots": numbers, "orientation_deg": orientation_deg,
                             "range": range_name, "sources": list(source_ids),
                             "stage_mm": list(stage_mm)})
        return img
