"""Hostile inputs for every parser and command of bcam-lab, and how a command's outcome is
classed. Used by tests/test_fuzz.py (driven by Hypothesis: each generator takes the
`random.Random` that `st.randoms()` gives, so Hypothesis chooses and replays the cases) and
by benchmarks/fault_campaign.py (the campaign's counts, from a seeded Random).

Order of calls: `Workspace(folder)` writes the valid files the cases mutate (a database
file, a constants JSON, a bench TOML, an image) and a user's folder of files that no
command may touch; a generator (`threshold_text(rng)`, `camera_string(rng)`, ...) or a
case builder (`CASES[name](rng, ws)`) gives an argv; `ws.run(argv)` runs it in-process
through `virtual_bench.lab.cli.main` and returns its `Outcome`, classed by `classify`:
- "ok": exit 0, stdout free of NaN, nothing touched that the command did not create;
- "error N": exit N (1, 2 or 3, the documented codes) with exactly one line on stderr,
  `bcam-lab: error: ...`, not an internal error, nothing touched, and for N = 2 no new
  file or folder at all (a refused command creates nothing);
- "result N": exit N where the command documents N as a result (RESULT_CODES: regress's
  1, a set that moved), said on stdout, with no error line and nothing touched;
- otherwise the failure it is: "traceback" (an exception escaped main), "internal error"
  (main caught a bug), "several lines", "NaN printed", "file touched", "exit N".
Every address is 127.0.0.1; a port nothing listens on answers at once (connection refused).
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import random
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
import traceback
import zlib
from dataclasses import dataclass
from urllib.parse import quote

import numpy as np

from virtual_bench.core.bench import SCHEMA
from virtual_bench.core.database import calibration_text
from virtual_bench.core.images import Image, write_daq
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.synthetic import synthetic_measurements
from virtual_bench.lab.cli import main as bcam_lab_main

#: Numbers that break what does not check them.
HOSTILE_NUMBERS = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e999", "-1e999", "1e-320",
                   "0", "-0", "-1", "1e6", "99999999999999999999", "2147483648", "4294967296",
                   "0x10", "1_000", "", " ", "1,5", "١", "1e", ".", "-", "+", "1e+308", "3.4e38"]
HOSTILE_WORDS = ["", " ", "a b", "{", "}", "a{b", "[exec ls]", "$x", ";", "\\", "\n", "a\nb",
                 "é", "\x00", "x" * 300, "..", "../..", "/etc/passwd", "-", "--help"]
CLASSES_OK = ("ok", "error 1", "error 2", "error 3", "result 1")
#: Exit codes that are a command's result, not an error (README, Exit codes).
RESULT_CODES = {"regress": (1,)}
#: The shipped reference set of two renders (`bcam-lab regress` reads it).
REFERENCE_SET = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "reference",
                             "renders")


def results_of(argv) -> tuple:
    """The exit codes that are argv's command's result (RESULT_CODES)."""
    return RESULT_CODES.get(str(argv[0]), ()) if argv else ()


def free_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def hostile_number(rng: random.Random) -> str:
    """A hostile number text, or a plain random one."""
    if rng.random() < 0.7:
        return rng.choice(HOSTILE_NUMBERS)
    return repr(rng.uniform(-1e4, 1e4)) if rng.random() < 0.5 else str(rng.randint(-10, 10**6))


def hostile_word(rng: random.Random) -> str:
    return rng.choice(HOSTILE_WORDS) if rng.random() < 0.8 else "".join(
        rng.choice("ab_9{}[]$; \t.-") for _ in range(rng.randint(0, 12)))


def threshold_text(rng: random.Random) -> str:
    """A threshold string: the field's syntax with hostile parts, or noise."""
    sym = rng.choice(["", " ", "*", "%", "#", "$", "&", "@", "?", "e", "##"])
    parts = [hostile_number(rng) + (sym if rng.random() < 0.5 else "")]
    if rng.random() < 0.5:
        parts.append(rng.choice([hostile_number(rng), str(rng.randint(0, 100))]))
        parts.append(rng.choice([">", "<", "", ">>", "e"]))
    if rng.random() < 0.3:
        parts.append(hostile_number(rng))
    return " ".join(p for p in parts if p is not None)


def camera_string(rng: random.Random) -> str:
    """A camera string with hostile fields (9 or 11 or another count of them)."""
    good = note_cameras()[0].to_string(with_distortion=rng.random() < 0.5).split()
    n = rng.choice([len(good)] * 4 + [0, 1, 8, 10, 12])
    fields = (good + good)[:n]
    for _ in range(rng.randint(1, 3)):
        if fields:
            fields[rng.randrange(len(fields))] = hostile_number(rng) if rng.random() < 0.8 \
                else hostile_word(rng)
    return " ".join(fields)


def json_value(rng: random.Random, depth: int = 0):
    """A random JSON value (what a constants JSON file might hold instead)."""
    kind = rng.choice(["null", "num", "str", "list", "dict", "bool"] if depth < 3 else
                      ["null", "num", "str", "bool"])
    if kind == "null":
        return None
    if kind == "num":
        return rng.choice([0, -1, 1e308, 2**70, 3.5, -1e-300])
    if kind == "str":
        return hostile_word(rng)
    if kind == "bool":
        return rng.random() < 0.5
    if kind == "list":
        return [json_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    return {hostile_word(rng): json_value(rng, depth + 1) for _ in range(rng.randint(0, 4))}


def constants_json_text(rng: random.Random, good: dict) -> str:
    """A constants JSON file: the good one with a hostile value, or any JSON, or no JSON."""
    r = rng.random()
    if r < 0.25:
        return json.dumps(json_value(rng))
    if r < 0.35:
        return rng.choice(["", "{", "NaN", '{"pivot_mm": NaN}', "[" * 5000, "\xff"])
    d = json.loads(json.dumps(good))
    key = rng.choice(list(d))
    d[key] = rng.choice([json_value(rng), float("nan"), float("inf"), 1e308, [1e308] * 3,
                         [None, 1, 2], "12"])
    if rng.random() < 0.2:
        d.pop(rng.choice(list(d)), None)
    return json.dumps(d)


def database_text(rng: random.Random, good: str) -> str:
    """The good database file with hostile edits: numbers, words, lines, braces."""
    lines = good.split("\n")
    for _ in range(rng.randint(1, 4)):
        i = rng.randrange(len(lines))
        r = rng.random()
        words = lines[i].split(" ")
        if r < 0.45 and words:
            words[rng.randrange(len(words))] = hostile_number(rng)
            lines[i] = " ".join(words)
        elif r < 0.6:
            lines[i] = hostile_word(rng)
        elif r < 0.7:
            del lines[i]
        elif r < 0.8:
            lines.insert(i, lines[i])
        elif r < 0.9:
            lines[i] = lines[i] + rng.choice(["{", "}", " {c}", " end."])
        else:
            data = " ".join(rng.choice(["0", "0", "1e308", "nan", "-0"]) for _ in range(64))
            lines[i] = data if any(c.isdigit() for c in lines[i]) else lines[i]
    text = "\n".join(lines)
    return text[: rng.randint(0, len(text))] if rng.random() < 0.1 else text


def bench_toml(rng: random.Random) -> str:
    """A bench TOML with a hostile value in a field of the schema (or broken TOML)."""
    table = rng.choice([t for t in SCHEMA if t and SCHEMA[t]])
    key = rng.choice(list(SCHEMA[table]))
    kind, shape = SCHEMA[table][key]
    value = rng.choice(["nan", "inf", "-inf", "1e308", "-1e308", "20000", "1e20", "0", "-1",
                        '"x"', "[]", "[1, 2, 3, 4, 5]", "true", '"a b{"', "9223372036854775807"])
    if shape is not None and rng.random() < 0.6:
        n = int(np.prod(shape))
        flat = [rng.choice(["nan", "inf", "1e308", "0", "1.0"]) for _ in range(n)]
        rows = [flat[i:i + shape[-1]] for i in range(0, n, shape[-1])]
        value = "[" + ", ".join("[" + ", ".join(r) + "]" for r in rows) + "]" if len(shape) == 2 \
            else "[" + ", ".join(flat) + "]"
    text = f"[{table}]\n{key} = {value}\n"
    return text if rng.random() < 0.9 else text.replace("]", "", 1)


def _png(width: int, height: int, bit_depth: int = 8, body: bytes = b"\0" * 10) -> bytes:
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(body))
            + chunk(b"IEND", b""))


def image_bytes(rng: random.Random) -> tuple[str, bytes]:
    """(file name, content): a .daq with a hostile header, a PNG claiming a hostile size
    (an 85-byte file can claim gigapixels), or bytes that are no image."""
    r = rng.random()
    if r < 0.45:
        head = [rng.choice([243, 519, 0, -1, 32767, 1, rng.randint(-40000, 40000) % 32768])
                for _ in range(2)] + [rng.randint(-5, 400) for _ in range(4)]
        head = [h if -32768 <= h <= 32767 else 0 for h in head]
        body = bytes(rng.randrange(256) for _ in range(rng.choice([0, 12, 100, 5000])))
        return "x.daq", struct.pack(">6h", *head)[: rng.choice([12, 12, 12, 5])] + body
    if r < 0.8:
        w = rng.choice([1, 13, 344, 700, 5000, 70000, 2**31 - 1, 0])
        h = rng.choice([1, 2, 244, 520, 5000, 70000, 2**31 - 1, 0])
        return "x.png", _png(w, h, rng.choice([1, 8, 16]))
    data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    return rng.choice(["x.png", "x.gif", "x.tif", "x.daq"]), data


def camera_url(rng: random.Random, port: int) -> str:
    """An lwdaq:// URL (to 127.0.0.1 only) or replay: spec with hostile options."""
    if rng.random() < 0.15:
        return rng.choice(["replay:", "replay:/nonexistent", "replay:.", "lwdaq://", "lwdaq:/x",
                           "http://127.0.0.1", "simulated ", "LWDAQ://127.0.0.1"])
    opts = {"driver": "127.0.0.1", "socket": "8", "element": "2", "flash": "0.005",
            "elements": "5:1,6:2,7:3,8:4", "timeout": "2"}
    if rng.random() < 0.25:  # a valid URL: the camera is refused at once (nothing listens)
        return f"lwdaq://127.0.0.1:{port}?" + "&".join(f"{k}={v}" for k, v in opts.items())
    for _ in range(rng.randint(1, 3)):
        key = rng.choice(list(opts) + ["threshold", "id", "sensor", "mux", "bogus"])
        opts[key] = rng.choice([hostile_number(rng), hostile_word(rng), "10 # ] ; exit",
                                "127.0.0.1;exec", "5:1;x", "5:1:2", "0:0", "ICX424"])
    if rng.random() < 0.2:
        opts.pop("driver")
    query = "&".join(f"{k}={_quote(v)}" for k, v in opts.items())
    host = rng.choice([f"127.0.0.1:{port}", f"127.0.0.1:{port}", "127.0.0.1:0",
                       "127.0.0.1:99999", "127.0.0.1:x"])
    return f"lwdaq://{host}?{query}"


def _quote(text: str) -> str:
    return quote(text, safe="")


@dataclass
class Outcome:
    code: int | None
    out: str
    err: str
    escaped: str | None = None  # a traceback that escaped main


def good_database_text() -> str:
    """A valid database file: the note's apparatus and a note camera's 64 numbers."""
    cam, app = note_cameras()[0], note_apparatus()
    meas, _ = synthetic_measurements(cam, app, seed=5, block_offset_mm=(0.2, -0.1))
    return calibration_text(app, meas, device_id="B1", calibration_type="black_polar_fc",
                            time_s=1700000000, operator_name="me")


class Workspace:
    """A folder with the valid inputs the cases mutate and a user's files (module
    docstring). Every case runs in it (its cwd)."""

    def __init__(self, folder: str):
        self.folder = folder
        os.makedirs(folder, exist_ok=True)
        cam = note_cameras()[0]
        self.db_text = good_database_text()
        self.db = self._write("cal.txt", self.db_text)
        self.constants = {"method": "joint", "device_id": "B1", **cam.constants_json(),
                          "sensor_code": 1, "camera_string": cam.to_string()}
        self.cj = self._write("c.json", json.dumps(self.constants))
        self.user = os.path.join(folder, "user")
        os.makedirs(self.user, exist_ok=True)
        self._write("user/calibration.txt", "REAL CMM DATA\n")
        self._write("user/report.md", "my notes\n")
        self.afile = self._write("a_file", "not a folder\n")
        self.image = sample_image(folder)
        self.port = free_port()  # nothing listens: a camera there is refused at once
        self.n = 0

    def _write(self, name: str, text) -> str:
        path = os.path.join(self.folder, name)
        with open(path, "wb") as f:
            f.write(text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text)
        return path

    def new_file(self, suffix: str, content) -> str:
        """A fresh file of the workspace holding content."""
        self.n += 1
        return self._write(f"case{self.n}{suffix}", content)

    def new_out(self) -> str:
        """A folder name that does not exist yet."""
        self.n += 1
        return os.path.join(self.folder, f"out{self.n}")

    def snapshot(self) -> dict[str, tuple]:
        out = {}
        for root, dirs, files in os.walk(self.folder):
            for d in dirs:
                out[os.path.join(root, d)] = ("dir",)
            for f in files:
                p = os.path.join(root, f)
                with open(p, "rb") as fh:
                    out[p] = (os.stat(p).st_mtime_ns, hashlib.sha256(fh.read()).hexdigest())
        return out

    def run(self, argv: list[str]) -> tuple[Outcome, dict, dict]:
        """argv through main in the workspace, stdin empty; (outcome, before, after)."""
        before = self.snapshot()
        out, err = io.StringIO(), io.StringIO()
        here, stdin = os.getcwd(), sys.stdin
        escaped, code = None, None
        try:
            os.chdir(self.folder)
            sys.stdin = io.StringIO("")
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = bcam_lab_main([str(a) for a in argv])
        except BaseException:  # noqa: BLE001 -- what escaped main is what is classed
            escaped = traceback.format_exc()
        finally:
            os.chdir(here)
            sys.stdin = stdin
        return Outcome(code, out.getvalue(), err.getvalue(), escaped), before, self.snapshot()


NAN = re.compile(r"(?<![A-Za-z_])(nan|inf|infinity)(?![A-Za-z_])", re.IGNORECASE)


def classify(o: Outcome, before: dict, after: dict, allowed=(), results=()) -> str:
    """The class of one outcome (module docstring); allowed: files the command may change
    (the --append-to database it was asked to append to); results: the exit codes that
    are the command's result (`results_of(argv)`)."""
    if o.escaped is not None:
        return "traceback"
    if "Traceback (most recent call last)" in o.err:
        return "traceback"
    if "internal error" in o.err:
        return "internal error"
    changed = [p for p, v in before.items() if after.get(p) != v and p not in allowed]
    if changed:
        return "file touched"
    if NAN.search(o.out):
        return "NaN printed"
    if o.code == 0:
        return "ok"
    if o.code not in (1, 2, 3):
        return f"exit {o.code}"
    lines = [ln for ln in o.err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("bcam-lab: error: ")]
    if o.code in results and not errors and o.out.strip():
        ok = all(ln.startswith("bcam-lab: ") for ln in lines)
        return f"result {o.code}" if ok else "several lines"
    if len(errors) != 1 or any(not ln.startswith("bcam-lab: ") for ln in lines):
        return "several lines"
    if o.code == 2 and set(after) - set(before):
        return "file touched"  # a refused command created something
    return f"error {o.code}"


def sample_image(folder: str) -> str:
    """A TC255P .daq with one Gaussian spot, in folder."""
    jj, ii = np.mgrid[0:244, 0:344]
    pix = 20 + 150 * np.exp(-((ii - 170.3) ** 2 + (jj - 120.7) ** 2) / 8.0)
    path = os.path.join(folder, "spot.daq")
    write_daq(Image(np.round(pix).astype(np.uint8), bounds=(1, 20, 243, 343)), path)
    return path


def _outs(rng: random.Random, ws: "Workspace") -> str:
    """An --out: hostile (user's folder, a file, '', under a file) or new."""
    return rng.choice(["", " ", ws.user, ws.afile, os.path.join(ws.afile, "sub"), "a\0b",
                       ws.folder, ws.new_out(), ws.new_out()])


def case_threshold(rng, ws):
    return ["spots", "--threshold", threshold_text(rng), ws.image, *rng.choice(
        [[], ["--json"], ["--num-spots", hostile_number(rng)]])], ()


def case_image_file(rng, ws):
    name, data = image_bytes(rng)
    return ["spots", ws.new_file(name, data), *rng.choice(
        [[], ["--sensor", "TC255P"], ["--json"]])], ()


def case_camera_string(rng, ws):
    n = 3 if rng.random() < 0.5 else 2
    cmd = "image" if n == 3 else "bearing"
    nums = [hostile_number(rng) if rng.random() < 0.3 else str(rng.uniform(-50, 3000))
            for _ in range(n)]
    return [cmd, camera_string(rng), *nums, *rng.choice([[], ["--json"]])], ()


def case_constants_json(rng, ws):
    path = ws.new_file(".json", constants_json_text(rng, ws.constants))
    cmd, n = rng.choice([("image", 3), ("bearing", 2)])
    nums = ["12", "20", "1500"][:n] if rng.random() < 0.7 else \
        [hostile_number(rng) for _ in range(n)]
    return [cmd, path, *nums, *rng.choice([[], ["--json"]])], ()


def case_database(rng, ws):
    path = ws.new_file(".txt", database_text(rng, ws.db_text))
    opts = rng.choice([[], ["--json"], ["--method", rng.choice(["analytic", "global", "field",
                                                                 "x"])],
                       ["--sensor-code", hostile_number(rng)], ["--time", hostile_word(rng)],
                       ["--device-id", hostile_word(rng)]])
    return [rng.choice(["fit", "fit", "compare"]), path, *opts], ()


def case_bench(rng, ws):
    path = ws.new_file(".toml", bench_toml(rng))
    return ["calibrate", "--bench", path, "--spp", "0", "--out", ws.new_out()], ()


def case_camera_url(rng, ws):
    url = camera_url(rng, ws.port)
    cmd = rng.choice([["calibrate", "--quick"], ["acquire"]])
    return [*cmd, "--camera", url, "--positioner", rng.choice(["none", "manual"]),
            "--out", ws.new_out()], ()


def case_flags(rng, ws):
    pick = rng.random()
    if pick < 0.4:
        return ["calibrate-model", "--seed", hostile_number(rng), "--spot-sigma-um",
                hostile_number(rng), "--camera-id", rng.choice(["41", "99", "", "41 "]),
                "--out", _outs(rng, ws)], ()
    if pick < 0.7:
        return ["render", "--orientation", rng.choice(["0", "45", "1e999", ""]), "--range",
                rng.choice(["near", "mid"]), "--sources", hostile_word(rng), "--spp",
                rng.choice(["0", "-1", "1e6", "nan", "5000"]), "--seed", hostile_number(rng),
                "--out", _outs(rng, ws)], ()
    return ["calibrate", "--seed", hostile_number(rng), "--spp", hostile_number(rng),
            "--tracer", "reference", "--out", rng.choice(["", ws.user, ws.afile])], ()


def case_record(rng, ws):
    target = rng.choice([ws.user, ws.afile, os.path.join(ws.user, "calibration.txt"),
                         os.path.join(ws.folder, "nodir", "db.txt"), ws.new_file(".txt", ws.db_text)])
    argv = ["calibrate-model", "--device-id", hostile_word(rng), "--operator", hostile_word(rng),
            "--calibration-type", rng.choice(["black_polar_fc", "icx424_fc", hostile_word(rng)]),
            "--append-to", target, "--out", ws.new_out()]
    return argv, (target,)


def case_report(rng, ws):
    return ["report", _outs(rng, ws)], ()


def reference_json_text(rng: random.Random, good: dict) -> str:
    """A set's reference.json: the good one with 1-3 hostile values or a key gone, or any
    JSON, or no JSON."""
    r = rng.random()
    if r < 0.15:
        return json.dumps(json_value(rng))
    if r < 0.25:
        return rng.choice(["", "{", "NaN", '{"format": NaN}', "[" * 5000, "\xff"])
    d = json.loads(json.dumps(good))
    places = []

    def walk(node):
        for k in (list(node) if isinstance(node, dict) else range(len(node))):
            places.append((node, k))
            if isinstance(node[k], (dict, list)):
                walk(node[k])
    walk(d)
    for _ in range(rng.randint(1, 3)):
        node, k = rng.choice(places)
        node[k] = rng.choice([json_value(rng), float("nan"), float("inf"), 1e308, -1.0, 0,
                              "12", None, [], {}, [1e308] * 3])
    if rng.random() < 0.2:
        node, k = rng.choice([(n, k) for n, k in places if isinstance(n, dict)])
        node.pop(k, None)
    return json.dumps(d)


def set_spots_text(folder: str) -> str:
    """The field's spot line of each image of a set (what --spots-from reads), by this lab."""
    from virtual_bench.core.images import read_image
    from virtual_bench.core.spots import field_line, find_spots
    names = sorted(n[:-4] for n in os.listdir(os.path.join(folder, "images"))
                   if n.endswith(".daq"))
    return "".join(field_line(n, find_spots(read_image(os.path.join(folder, "images", n + ".daq")),
                                            "10 #"), 1) + "\n" for n in names)


def case_regress(rng, ws):
    """regress on the shipped set (restored to its bytes first, one copy per workspace)
    with a hostile reference.json, spots file, threshold or image, or --junit path."""
    folder = os.path.join(ws.folder, "refset")
    shutil.copytree(REFERENCE_SET, folder, dirs_exist_ok=True)
    argv, r = ["regress", folder], rng.random()
    if r < 0.35:
        path = os.path.join(folder, "reference.json")
        with open(path, encoding="utf-8") as f:
            good = json.load(f)
        ws._write(os.path.relpath(path, ws.folder), reference_json_text(rng, good))
    elif r < 0.6:
        argv += ["--spots-from", ws.new_file(".txt", database_text(rng, set_spots_text(folder)))]
    elif r < 0.8:
        argv += ["--threshold", threshold_text(rng)]
    else:
        images = sorted(n for n in os.listdir(os.path.join(folder, "images")) if n.endswith(".daq"))
        ws._write(os.path.join("refset", "images", rng.choice(images)), image_bytes(rng)[1])
    argv += rng.choice([[], ["--json"], ["--junit", rng.choice(
        [ws.new_out() + ".xml", ws.afile, ws.user, os.path.join(ws.afile, "x.xml"), ""])]])
    return argv, ()


CASES = {"threshold strings": case_threshold, "image files": case_image_file,
         "camera strings": case_camera_string, "constants JSON": case_constants_json,
         "database files": case_database, "bench TOML": case_bench,
         "camera URLs": case_camera_url, "flags": case_flags, "record options": case_record,
         "report": case_report, "regress": case_regress}


# --- kill -9 and resume (tests/test_kill_resume.py, benchmarks/fault_campaign.py) ---------

#: The cheap calibration that is killed: the reference tracer, a uniformly lit hole, 1 ray
#: per pixel, no repeat and no budget.
KILL_ARGS = ["calibrate", "--quick", "--spp", "1", "--tracer", "reference", "--source",
             "uniform", "--seed", "3"]
#: Files that must differ between a resumed and an uninterrupted session, and why.
NOT_COMPARED = {"job.json": "the seconds each stage took and how many images this process "
                            "took", "report.md": "the same, in its tables",
                "report.html": "report.md as one page",
                ".bcam-lab.lock": "the pid of its last holder"}


def bcam_lab() -> list[str]:
    """The console script of this environment."""
    exe = os.path.join(os.path.dirname(sys.executable), "bcam-lab")
    return [exe] if os.path.exists(exe) else [sys.executable, "-m", "virtual_bench.lab.cli"]


def run_killed(out: str, *extra, kill_after_s: float | None = None, args=KILL_ARGS):
    """(exit code, or "killed" when SIGKILL ended it after kill_after_s; its stderr). Both
    runs of a comparison share SOURCE_DATE_EPOCH (the session's start time)."""
    env = dict(os.environ, SOURCE_DATE_EPOCH="1700000000")
    p = subprocess.Popen([*bcam_lab(), *args, "--out", out, *extra], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _, err = p.communicate(timeout=600 if kill_after_s is None else kill_after_s)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGKILL)
        p.communicate()
        return "killed", ""
    return p.returncode, err.decode(errors="replace")


def digests(folder: str) -> dict[str, str]:
    """{path relative to folder: SHA-256} of every file under folder."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            path = os.path.join(root, f)
            with open(path, "rb") as fh:
                out[os.path.relpath(path, folder)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def _sidecars(folder: str) -> int:
    """How many images a session folder holds (their sidecars)."""
    images = os.path.join(folder, "images")
    return sum(f.endswith(".json") for f in os.listdir(images)) if os.path.isdir(images) \
        else 0


def kill_and_resume(folder: str, seed: int, kills: int) -> dict:
    """An uninterrupted run, and one killed `kills` times at random points and resumed to
    the end; what differs between their files. Each run is killed at a point drawn from
    random.Random(seed) in 0.3 s to 80 % of the time it is expected to take: the fixed
    part (a resumed run of the finished session, timed on a copy of it: start, analysis,
    Freiburg, report) plus the uninterrupted run's rest in the share of images still
    missing (a resumed run takes only those)."""
    whole = os.path.join(folder, "whole")
    t0 = time.monotonic()
    code, err = run_killed(whole)
    whole_s = time.monotonic() - t0
    if code != 0:
        raise RuntimeError(f"the uninterrupted run failed: {err}")
    shutil.copytree(whole, os.path.join(folder, "done"))
    t0 = time.monotonic()
    code, err = run_killed(os.path.join(folder, "done"), "--resume")
    fixed_s = min(time.monotonic() - t0, whole_s)
    if code != 0:
        raise RuntimeError(f"the resumed run of a finished session failed: {err}")
    total = _sidecars(whole)
    rng, parts, outcomes = random.Random(seed), os.path.join(folder, "parts"), []
    for i in range(kills):
        expected = fixed_s + (whole_s - fixed_s) * (1 - _sidecars(parts) / total)
        after = round(rng.uniform(0.3, 0.8 * expected), 2)
        outcomes.append((after, run_killed(parts, *(["--resume"] if i else []),
                                           kill_after_s=after)[0]))
    final, err = run_killed(parts, "--resume")
    a, b = digests(os.path.join(folder, "whole")), digests(parts)
    return {"seed": seed, "kills": outcomes, "final": final, "final_err": err,
            "whole_s": whole_s, "fixed_s": fixed_s, "files": len(a), "missing": sorted(set(a) ^ set(b)),
            "images": sum(k.startswith("images/") and k.endswith(".daq") for k in a),
            "differ": sorted(k for k in a if k in b and a[k] != b[k] and k not in NOT_COMPARED),
            "not_compared": sorted(k for k in a if k in NOT_COMPARED)}
