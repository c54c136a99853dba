"""A real BCAM through the field's LWDAQ System Server: a TCP client and the camera adapter.

Order of calls: `LWDAQCamera.from_url("lwdaq://HOST:PORT?driver=IP[:PORT]&socket=8&...")`
(validates every value before anything is sent) -> `camera.take_image(...)`:
1. configure the BCAM instrument (`LWDAQ_config_BCAM(...)`: driver address, sockets,
   elements, flash time, the sources to flash, the threshold, analysis enabled);
2. `LWDAQ_acquire BCAM`: the server's own analysis, six numbers per spot;
3. the image's name from `LWDAQ_config_BCAM(memory_name)` (not from the result's first
   word, which is a file's name when the server replays files);
4. one command that has the server make a unique temporary file itself (Tcl's `file
   tempfile`, in the folder the server's platform names: no fixed name, no Unix path),
   write the image into it, read it back as base64 and delete it, the delete inside a
   `catch` so that it runs even when writing or reading fails; nothing is left behind by a
   killed client, since it is all one command;
5. the lab's analysis of the fetched image with the same threshold, compared with the
   server's: a difference above SPOT_CHECK_UM is recorded in the image's warnings.

The line protocol: every command ends with a marker that carries the command's sequence
number (`<bcam-lab N>`), because the server sends no line for an empty result; an answer
may span lines (read up to the marker). An answer that ends with another command's marker
is a late answer to that command and is dropped, never taken for this one's. After any
protocol error (an `ERROR:` answer, garbage, a missing marker, a timeout, a broken
connection) the connection is closed and the next command opens a new one. A command that
only reads or sets is retried once on a new connection; `LWDAQ_acquire` is not (it flashes
the LEDs). The fetch is safe to retry: the image stays in the server's memory, and its
temporary file is deleted with `file delete`, which succeeds whether or not the file is
there (an idempotent delete: a retried fetch never fails on a file a lost answer already
removed). The default answer timeout
(40 s) outlasts the server's own driver timeout (about 28 s measured on a real server), so
the server's reason reaches the user.

The server runs whatever it is sent: every value goes through `hardware.tcl.tcl_word`.
Never point this at anything but loopback or a trusted lab network. It does not move the
camera (see `hardware.positioner`).
"""
from __future__ import annotations

import base64
import re
import secrets
import socket
import time
from collections.abc import Sequence
from urllib.parse import parse_qs, urlparse

from virtual_bench.core.images import ImageFileError, image_from_daq_bytes
from virtual_bench.core.sensors import sensor_by_name
from virtual_bench.core.spots import find_spots, parse_threshold

from .adapter import CameraAdapter, check_shot
from .tcl import ConfigValueError, tcl_word

MARKER = "<bcam-lab {seq}>"  # the answer's end, with the command's sequence number
MARKER_RE = re.compile(r"<bcam-lab (\d+)>$")
CLOSE = b"\x04\n"
DEFAULT_PORT = 1090
#: Outlasts the System Server's own driver timeout (about 28 s measured), so that the
#: server's reason, not this client's timeout, reaches the user.
DEFAULT_ANSWER_TIMEOUT_S = 40.0
#: The rest of a multi-line answer arrives with its first line; this long is waited for it.
CONTINUATION_S = 2.0
#: Flash times accepted, s. SPEC gives no limit: a negative flash is meaningless, and a
#: BCAM's flashes are milliseconds; 1 s is far above any and far below the driver timeout.
FLASH_LIMITS_S = (0.0, 1.0)
#: A server spot and the lab's spot of the same image differing by more is reported (um).
SPOT_CHECK_UM = 0.05
#: Answer timeouts accepted (the URL's timeout=), s.
TIMEOUT_LIMITS_S = (0.1, 600.0)
#: The field's usual driver address, which a URL must still name (driver=): no silent
#: default address.
FIELD_DRIVER_ADDRESS = "10.0.0.37"


class LWDAQError(RuntimeError):
    """A step of talking to the System Server failed; the message names the step."""


class SystemServerClient:
    """A line-based client of the LWDAQ System Server (execute mode)."""

    def __init__(self, host: str, port: int = DEFAULT_PORT, *, connect_timeout_s: float = 5.0,
                 answer_timeout_s: float = DEFAULT_ANSWER_TIMEOUT_S):
        self.host, self.port = host, int(port)
        self.connect_timeout_s, self.answer_timeout_s = connect_timeout_s, answer_timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""
        self._seq = 0  # the last command's sequence number

    def connect(self) -> None:
        """Open the connection (a refused or unreachable server raises LWDAQError)."""
        self.close()
        try:
            self._sock = socket.create_connection((self.host, self.port),
                                                  timeout=self.connect_timeout_s)
        except OSError as e:
            raise LWDAQError(f"connect to the System Server at {self.host}:{self.port}: "
                             f"{e.strerror or e}") from None
        self._buf = b""

    def close(self) -> None:
        """Send the close character and close the socket (anything unread is dropped)."""
        if self._sock is not None:
            try:
                self._sock.sendall(CLOSE)
            except OSError:
                pass
            self._sock.close()
            self._sock = None
        self._buf = b""

    def _line(self, step: str, timeout_s: float) -> str | None:
        """The next line, or None when none arrives within timeout_s."""
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(65536)
            except socket.timeout:
                return None
            except OSError as e:
                raise LWDAQError(f"{step}: connection lost: {e}") from None
            if not chunk:
                raise LWDAQError(f"{step}: the server closed the connection mid-answer")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode("latin-1").rstrip("\r")

    def _answer(self, step: str, seq: int) -> str:
        """One whole answer of command `seq`: lines up to the one ending with its marker,
        or an `ERROR:` line; an earlier command's late answer is dropped; LWDAQError for
        garbage or silence."""
        deadline = time.monotonic() + self.answer_timeout_s
        mine = MARKER.format(seq=seq)
        while True:
            first = self._line(step, max(deadline - time.monotonic(), 0.0))
            if first is None:
                raise LWDAQError(f"{step}: no answer within {self.answer_timeout_s:g} s")
            if first.startswith("ERROR:"):
                raise LWDAQError(f"{step}: the server says {first}")
            lines = [first]
            while not MARKER_RE.search(lines[-1]):
                more = self._line(step, min(CONTINUATION_S, self.answer_timeout_s))
                if more is None:
                    raise LWDAQError(f"{step}: unexpected answer {first[:80]!r} (no end "
                                     "marker): is this an LWDAQ System Server in execute "
                                     "mode?")
                lines.append(more)
            if lines[-1].endswith(mine):
                return "\n".join(lines)[: -len(mine)].rstrip(" ")
            # another command's marker: a late answer, never this command's

    def command(self, tcl: str, *, step: str, retry: bool = True) -> str:
        """Run one Tcl command; returns its result (the marker removed). An `ERROR:`
        answer, a garbage answer or a broken connection raises LWDAQError naming step and
        closes the connection first."""
        for attempt in (0, 1):
            self._seq += 1
            wrapped = (f"set bcamlab_r [{tcl}]; append bcamlab_r "
                       f"{{ {MARKER.format(seq=self._seq)}}}")
            try:
                if self._sock is None:
                    self.connect()
                self._sock.sendall(wrapped.encode("latin-1") + b"\n")
                return self._answer(step, self._seq)
            except LWDAQError as e:
                self.close()  # no later reply may be read as this one's
                said = "the server says" in str(e)
                if not retry or attempt == 1 or said:
                    raise


def _flash(value: str) -> str:
    """The flash time, checked against FLASH_LIMITS_S."""
    word = tcl_word(value, "float", "flash")
    lo, hi = FLASH_LIMITS_S
    if not lo <= float(value) <= hi:
        raise ConfigValueError(f"flash = {value!r}: expected {lo:g} to {hi:g} s (a BCAM's "
                               "flash is milliseconds); refused, nothing was sent")
    return word


def _threshold(value: str) -> str:
    """The threshold, checked as the field's syntax and as a safe word."""
    try:
        parse_threshold(value)
    except ValueError as e:
        raise ConfigValueError(f"threshold: {e}; refused, nothing was sent") from None
    return tcl_word(value, "threshold", "threshold")


class LWDAQCamera(CameraAdapter):
    """A BCAM read out by LWDAQ (see the module docstring).

    config: {LWDAQ_config_BCAM element: value}; elements: {source id: LED element};
    sensor: the sensor's name when the user says it (else the images' sizes say it)."""

    KINDS = {"daq_ip_addr": "ip", "daq_driver_socket": "int", "daq_mux_socket": "int",
             "daq_device_element": "ints", "daq_source_driver_socket": "int",
             "daq_source_mux_socket": "int", "daq_flash_seconds": "flash",
             "analysis_threshold": "threshold", "analysis_num_spots": "int"}

    def __init__(self, client: SystemServerClient, config: dict, elements: dict,
                 *, id: str = "BCAM", sensor: str | None = None):
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", str(id)):
            raise ConfigValueError(f"id = {id!r}: expected one word of letters, digits, "
                                   "'_', '.' or '-' (a device id)")
        self.client, self.elements, self.id = client, dict(elements), str(id)
        self.sensor = sensor_by_name(sensor).name if sensor else None
        self.config = {}
        for key, value in config.items():
            if key not in self.KINDS:
                raise ConfigValueError(f"unknown BCAM configuration {key!r}: expected one of "
                                       + ", ".join(self.KINDS))
            kind = self.KINDS[key]
            self.config[key] = _flash(value) if kind == "flash" else _threshold(value) \
                if kind == "threshold" else tcl_word(value, kind, key)
        for sid, el in self.elements.items():
            tcl_word(el, "int", f"element of source {sid}")
        self.token = "bcamlab_" + secrets.token_hex(4)  # this client's server variables
        self._last_sensor: str | None = None

    @classmethod
    def from_url(cls, url: str) -> "LWDAQCamera":
        """lwdaq://HOST:PORT?driver=IP[:PORT]&socket=N&element=N&source_socket=N&flash=S&
        threshold=T&elements=5:1,6:2,7:3,8:4&timeout=S&id=NAME&sensor=TC255P|ICX424"""
        try:
            u = urlparse(url)
            port = u.port
        except ValueError as e:
            raise ConfigValueError(f"camera {url!r}: {e}; expected lwdaq://HOST:PORT?...") from None
        if u.scheme != "lwdaq" or not u.hostname or port == 0:
            raise ConfigValueError(f"camera {url!r}: expected lwdaq://HOST:PORT?... (port "
                                   "1 to 65535)")
        pairs = parse_qs(u.query, keep_blank_values=True)
        twice = sorted(k for k, v in pairs.items() if len(v) > 1)
        if twice:
            raise ConfigValueError(f"camera {url!r}: option {twice[0]!r} given twice")
        q = {k: v[0] for k, v in pairs.items()}
        empty = sorted(k for k, v in q.items() if not v.strip())
        if empty:
            raise ConfigValueError(f"camera {url!r}: option {empty[0]!r} is empty; give it a "
                                   "value or leave it out")
        known = {"driver", "socket", "mux", "element", "source_socket", "source_mux",
                 "flash", "threshold", "elements", "timeout", "id", "sensor"}
        bad = sorted(set(q) - known)
        if bad:
            raise ConfigValueError(f"camera {url!r}: unknown option {bad[0]!r}; expected "
                                   + ", ".join(sorted(known)))
        if "driver" not in q:
            raise ConfigValueError(f"camera {url!r}: no driver=IP[:PORT]: the LWDAQ driver's "
                                   f"address is never guessed (the field's usual one is "
                                   f"driver={FIELD_DRIVER_ADDRESS})")
        config = {"daq_ip_addr": q["driver"],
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
            timeout = float(q.get("timeout", DEFAULT_ANSWER_TIMEOUT_S))
            sensor = sensor_by_name(q["sensor"]).name if "sensor" in q else None
        except ValueError as e:
            raise ConfigValueError(f"camera {url!r}: {e} (elements: SOURCE:ELEMENT pairs "
                                   "like 5:1,6:2; timeout: seconds; sensor: TC255P or ICX424)"
                                   ) from None
        lo, hi = TIMEOUT_LIMITS_S
        if not lo <= timeout <= hi:  # NaN and inf too
            raise ConfigValueError(f"camera {url!r}: timeout={q['timeout']}: expected {lo:g} "
                                   f"to {hi:g} s")
        if not elements or not all(0 < k < 1000 and 0 < v < 1000 for k, v in elements.items()):
            raise ConfigValueError(f"camera {url!r}: elements: expected SOURCE:ELEMENT pairs of "
                                   "positive integers below 1000, like 5:1,6:2")
        client = SystemServerClient(u.hostname, port or DEFAULT_PORT, answer_timeout_s=timeout)
        return cls(client, config, elements, id=q.get("id", "BCAM"), sensor=sensor)

    def describe(self) -> dict:
        sensor = self.sensor or self._last_sensor
        return {"kind": "lwdaq", "id": self.id, "server": f"{self.client.host}:{self.client.port}",
                "sensor": sensor, "pitch_um": sensor_by_name(sensor).pitch_um if sensor else None,
                "threshold": self.config["analysis_threshold"][1:-1],
                "config": {k: v[1:-1] for k, v in self.config.items()}}

    def _configure(self, flash: str) -> None:
        settings = dict(self.config, daq_source_device_element=tcl_word(flash, "ints", "flash"),
                        image_source="{daq}", analysis_enable="{1}")
        for key, word in settings.items():
            self.client.command(f"set LWDAQ_config_BCAM({key}) {word}", step=f"configure {key}")

    def _acquire(self) -> tuple[str, list[float]]:
        """(the image's memory name, the server's spot numbers)."""
        c = self.client
        answer = c.command("LWDAQ_acquire BCAM", step="acquire", retry=False)
        fields = answer.split()
        if not fields:
            raise LWDAQError("acquire: the server returned an empty result: is its BCAM "
                             "analysis disabled (LWDAQ_config_BCAM(analysis_enable))?")
        try:
            numbers = [float(x) for x in fields[1:]]
        except ValueError:
            raise LWDAQError(f"acquire: spot results are not numbers: {answer[:80]!r}") from None
        name = c.command("set LWDAQ_config_BCAM(memory_name)", step="the image's memory name")
        try:
            return tcl_word(name, "name", "image memory name")[1:-1], numbers
        except ConfigValueError:  # the server's answer, not the user's input: a fault
            c.close()
            raise LWDAQError(f"the image's memory name: the server answered {name[:80]!r}, "
                             "not an image name") from None

    def fetch_script(self, name: str) -> str:
        """The one command that writes image `name` to a unique temporary file the server
        names, reads it back as base64 and deletes it (module docstring, step 4)."""
        t, word = self.token, tcl_word(name, "name", "image name")
        return (f"close [file tempfile {t}_p bcamlab.daq]; "
                f"set {t}_e [catch {{LWDAQ_write_image_file {word} ${t}_p; "
                f"set {t}_f [open ${t}_p rb]; set {t}_d [binary encode base64 [read ${t}_f]]; "
                f"close ${t}_f}} {t}_m]; file delete -- ${t}_p; "
                f"if {{${t}_e}} {{error ${t}_m}}; "
                f"lindex [list ${t}_d [unset {t}_d {t}_e {t}_m {t}_p]] 0")

    def _fetch(self, name: str):
        """The image `name` fetched (step 4); an answer that is no image is fetched once
        more (the fetch is safe to repeat: the image stays in the server's memory)."""
        for attempt in (0, 1):
            b64 = self.client.command(self.fetch_script(name), step="fetch the image file")
            try:
                data = base64.b64decode(b64, validate=True)
                return image_from_daq_bytes(data, f"{self.describe()['server']}:{name}",
                                            sensor=self.sensor)
            except (ValueError, ImageFileError) as e:
                self.client.close()
                if attempt == 1:
                    raise LWDAQError(f"fetch the image file: {e}") from None

    def _check(self, img, numbers: list[float]) -> dict:
        """The server's first spot against the lab's analysis of the same image."""
        threshold = self.config["analysis_threshold"][1:-1]
        a = find_spots(img, threshold, num_spots=1)
        check = {"threshold": threshold, "server": numbers[:2],
                 "lab": [a.spots[0].x_um, a.spots[0].y_um] if a.spots else None}
        if len(numbers) >= 2 and a.spots:
            check["difference_um"] = float(max(abs(numbers[0] - a.spots[0].x_um),
                                               abs(numbers[1] - a.spots[0].y_um)))
        return check

    def take_image(self, *, shot: str, orientation_deg: int, range_name: str,
                   source_ids: Sequence[int], stage_mm=(0.0, 0.0)):
        """The image of shot `shot` (recorded in its metadata: the real server knows no
        shots) through steps 1-5 of the module docstring."""
        check_shot(shot)
        try:
            flash = " ".join(str(self.elements[int(s)]) for s in source_ids)
        except KeyError as e:
            raise ConfigValueError(f"source {e.args[0]} has no LED element: expected one of "
                                   + ", ".join(map(str, self.elements))) from None
        self._configure(flash)
        name, numbers = self._acquire()
        img = self._fetch(name)
        self._last_sensor = img.sensor
        check = self._check(img, numbers)
        warnings = []
        if check.get("difference_um", 0.0) > SPOT_CHECK_UM or check["lab"] is None:
            warnings.append(f"the server's spot {check['server']} and the lab's {check['lab']} "
                            f"of image {name} differ by more than {SPOT_CHECK_UM} um "
                            f"(threshold {check['threshold']!r})")
        img.metadata.update({"camera": self.describe(), "lwdaq_image": name,
                             "lwdaq_spots": numbers, "lwdaq_spot_check": check,
                             "warnings": warnings, "shot_name": shot,
                             "orientation_deg": orientation_deg,
                             "range": range_name, "sources": list(source_ids),
                             "stage_mm": list(stage_mm)})
        return img
