"""The fuzz and fault campaign of issue 11: hostile inputs to every command, corrupted
sessions, kill -9 and resume, a full disk and the network's faults; prints its counts.

Run: .venv/bin/python benchmarks/fault_campaign.py [--seed 11] [--per-kind 130] [--kills 5]
     [--quick]   (--quick: 20 per kind, 2 kills; about a minute)
Prints figures; asserts nothing. Every outcome is classed as tests/hostile.py says: "ok",
"error N" (one line on stderr, exit code N, nothing touched), "result N" (a code the
command documents as its result: regress's 1), or what went wrong
("traceback", "internal error", "several lines", "NaN printed", "file touched", "exit N").
Parts:
1. fuzzed inputs of every kind through bcam-lab's main, in-process (tests/hostile.py
   CASES: threshold strings, image files, camera strings, constants JSON, database files,
   bench TOML, camera URLs, flags, record options, report, regress), each in one
   workspace with a user's files that no command may touch;
2. a sample of them again through the console script (a real process: stdout at the file
   descriptor, the exit code as the shell sees it);
3. corrupted sessions: one real session (calibrate --quick, reference tracer) copied and
   damaged in each way below, then resumed or redrawn;
4. kill -9 at random points and resume, compared byte for byte with an uninterrupted run;
5. a full disk: a real 2 MB tmpfs where this process may mount one (root), filling up
   mid-session, then grown and the session resumed and compared with part 4's uninterrupted
   one; else a size-limited file (RLIMIT_FSIZE) in a subprocess;
6. the network's faults against the stand-in server (127.0.0.1 only): each fault at each
   kind of command of one image, and acquisitions against images.
"""
import argparse
import collections
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import hostile  # noqa: E402
from model_camera import ModelCamera  # noqa: E402

from hardware.lwdaq import LWDAQCamera, LWDAQError  # noqa: E402
from hardware.standin_server import FAULTS, StandInPositioner, StandInServer  # noqa: E402
from virtual_bench.core.note_bench import note_apparatus, note_cameras  # noqa: E402
from virtual_bench.lab.acquire import acquire  # noqa: E402
from virtual_bench.lab.plan import acquisition_plan  # noqa: E402
from virtual_bench.lab.session import Session  # noqa: E402


def fuzz(ws, rng, per_kind, counts, examples):
    """Part 1; returns the argvs run, for part 2."""
    argvs = []
    for name, case in hostile.CASES.items():
        for _ in range(per_kind):
            argv, allowed = case(rng, ws)
            o, before, after = ws.run(argv)
            c = hostile.classify(o, before, after, allowed, hostile.results_of(argv))
            counts[name][c] += 1
            argvs.append((name, argv, allowed))
            if c not in hostile.CLASSES_OK and len(examples) < 10:
                examples.append((name, c, argv, (o.escaped or o.err)[-300:]))
    return argvs


def through_the_console_script(ws, argvs, n, rng, counts):
    """Part 2: n of part 1's inputs in real processes."""
    for name, argv, allowed in rng.sample(argvs, min(n, len(argvs))):
        if name == "camera URLs" or any("\0" in str(a) for a in argv):
            continue  # a second session; a NUL byte, which no process's argv can hold
        before = ws.snapshot()
        p = subprocess.run([*hostile.bcam_lab(), *map(str, argv)], cwd=ws.folder,
                           capture_output=True, text=True, stdin=subprocess.DEVNULL,
                           timeout=300)
        o = hostile.Outcome(p.returncode, p.stdout, p.stderr)
        counts["console script"][hostile.classify(o, before, ws.snapshot(), allowed,
                                                  hostile.results_of(argv))] += 1


def _session(folder):
    code, err = hostile.run_killed(folder)
    if code != 0:
        raise RuntimeError(f"the campaign's session failed: {err}")


def _flip(path, n=200):
    data = bytearray(open(path, "rb").read())
    for i in range(n):
        data[2000 + 37 * i] ^= 0xFF
    open(path, "wb").write(bytes(data))


CORRUPTIONS = {
    "200 flipped pixel bytes": lambda s: _flip(f"{s}/images/data_near_o090_s6.daq"),
    "a truncated image": lambda s: open(f"{s}/images/block_o000_s7.daq", "r+b").truncate(900),
    "a sidecar that is no JSON": lambda s: open(f"{s}/images/granite_i03.json", "w").write("{"),
    "a sidecar's SHA-256 removed": lambda s: _edit_json(f"{s}/images/stage_o000_i04.json",
                                                        lambda d: d.pop("sha256")),
    "a sidecar naming a file outside": lambda s: _edit_json(
        f"{s}/images/stage_o000_i05.json", lambda d: d.update(files=["../../etc/passwd"])),
    "session.json of another spp": lambda s: _edit_json(f"{s}/session.json",
                                                        lambda d: d.update(spp=8)),
    "session.json that is a list": lambda s: open(f"{s}/session.json", "w").write("[]"),
    "constants.json that is null": lambda s: open(f"{s}/constants.json", "w").write("null"),
    "job.json missing": lambda s: os.remove(f"{s}/job.json"),
    "calibration.json truncated": lambda s: open(f"{s}/calibration.json", "r+").truncate(100),
    "a lock held by a live process": None,  # below
    ".tmp-* leftovers of a crash": lambda s: [open(f"{s}/{w}.tmp-x{i}.json", "w").write("{")
                                             for i, w in enumerate(["images/", ""])],
    "a sidecar missing (its image interrupted)": lambda s: os.remove(
        f"{s}/images/data_far_o270_s8.json"),
    "an image file missing (its sidecar kept)": lambda s: os.remove(
        f"{s}/images/data_near_o180_s5.daq"),
    "an image swapped with another's": lambda s: shutil.copyfile(
        f"{s}/images/data_near_o000_s5.daq", f"{s}/images/block_o000_s5.daq"),
    "a sidecar recording another shot's pose": lambda s: _edit_json(
        f"{s}/images/data_far_o000_s6.json", lambda d: d["shot"].update(orientation_deg=90)),
    "images/ deleted": lambda s: shutil.rmtree(f"{s}/images"),
    "calibration.txt replaced by other text": lambda s: open(
        f"{s}/calibration.txt", "w").write("my notes\n"),
}
#: What a corruption must give: refused (error 2), or resumed to the original bytes (ok).
EXPECTED_OK = {".tmp-* leftovers of a crash", "a sidecar missing (its image interrupted)",
               "images/ deleted", "calibration.txt replaced by other text"}


def _edit_json(path, change):
    d = json.load(open(path))
    change(d)
    json.dump(d, open(path, "w"))


def corrupted_sessions(root, counts, notes):
    """Part 3: each corruption of a copy of one session, then `calibrate --resume` (with
    the session's settings) or `report`."""
    base = os.path.join(root, "base")
    _session(base)
    good = hostile.digests(base)
    for name, damage in CORRUPTIONS.items():
        s = os.path.join(root, name.replace(" ", "_").replace("/", "_")[:40])
        shutil.copytree(base, s)
        holder = None
        if damage is None:
            holder = subprocess.Popen(
                [sys.executable, "-c", "import sys, time; from virtual_bench.lab.outdir import "
                 "Lock; Lock.take(sys.argv[1]); print(1, flush=True); time.sleep(600)", s],
                stdout=subprocess.PIPE, text=True)
            holder.stdout.readline()
        else:
            damage(s)
        command = ["report", s] if name.startswith(("constants", "job", "calibration.json")) \
            else [*hostile.KILL_ARGS, "--out", s, "--resume"]
        p = subprocess.run([*hostile.bcam_lab(), *command], capture_output=True, text=True,
                           env=dict(os.environ, SOURCE_DATE_EPOCH="1700000000"), timeout=600)
        if holder is not None:
            holder.kill()
            holder.wait()
        c = hostile.classify(hostile.Outcome(p.returncode, p.stdout, p.stderr), {}, {})
        if c == "ok":
            after = hostile.digests(s)
            same = all(after.get(k) == v for k, v in good.items() if k not in hostile.NOT_COMPARED)
            c = "ok, resumed to the original bytes" if same else "ok, but other bytes"
        want = "ok, resumed to the original bytes" if name in EXPECTED_OK else "error 2"
        counts["corrupted sessions"][c if c == want else f"{c} (expected {want})"] += 1
        notes.append(f"  {name}: {c}: {p.stderr.strip().splitlines()[-1][:150] if p.stderr.strip() else ''}")


def full_disk(root, counts, notes, reference):
    """Part 5: where a tmpfs can be mounted here (root), a real disk that fills mid-session
    (2 MB: about 20 images), then grows (remount, 256 MB) and the session resumes, compared
    with `reference` (an uninterrupted session of the same settings); else a size-limited
    file (RLIMIT_FSIZE, the kernel's EFBIG) in a subprocess, then resumed without the limit."""
    mnt = os.path.join(root, "tmpfs")
    os.makedirs(mnt)
    real = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", mnt],
                          capture_output=True).returncode == 0
    what = "a real 2 MB tmpfs" if real else "RLIMIT_FSIZE 50 kB"
    out = os.path.join(mnt, "s")

    def limit():
        if not real:
            resource.setrlimit(resource.RLIMIT_FSIZE, (50_000, 50_000))
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        env = dict(os.environ, SOURCE_DATE_EPOCH="1700000000")
        p = subprocess.run([*hostile.bcam_lab(), *hostile.KILL_ARGS, "--out", out],
                           preexec_fn=limit, capture_output=True, text=True, timeout=600,
                           env=env)
        c = hostile.classify(hostile.Outcome(p.returncode, p.stdout, p.stderr), {}, {})
        taken = len([f for f in os.listdir(os.path.join(out, "images")) if f.endswith(".json")]
                    ) if os.path.isdir(os.path.join(out, "images")) else 0
        left = [f for r, _, fs in os.walk(out) for f in fs if f.startswith(".tmp-")]
        counts[f"full disk ({what})"][c + (", .tmp-* left" if left else "")] += 1
        notes.append(f"  full disk ({what}): {c} after {taken} images: "
                     f"{p.stderr.strip().splitlines()[-1][:120] if p.stderr.strip() else ''}")
        if real:
            subprocess.run(["mount", "-o", "remount,size=256m", mnt], check=True)
        code, err = hostile.run_killed(out, "--resume")
        a, b = hostile.digests(reference), hostile.digests(out)
        differ = [k for k in a if a[k] != b.get(k) and k not in hostile.NOT_COMPARED]
        counts[f"full disk ({what})"][f"resumed with space: exit {code}, "
                                      f"{len(differ)} files differ"] += 1
    finally:
        if real:
            subprocess.run(["umount", mnt], capture_output=True)


def network(counts):
    """Part 6: every fault at each kind of command of one image; acquisitions counted."""
    kinds = {"configure": "LWDAQ_config_BCAM(daq_", "acquire": "LWDAQ_acquire",
             "memory name": "(memory_name)]", "fetch": "file tempfile"}
    for fault in FAULTS:
        for where, text in kinds.items():
            if fault == "hung_driver" and where != "acquire":
                continue
            s = StandInServer(ModelCamera(note_cameras()[0], note_apparatus())).start()
            s.driver_timeout_s = 0.2
            try:
                cam = LWDAQCamera.from_url(f"lwdaq://127.0.0.1:{s.port}?driver=127.0.0.1"
                                           "&timeout=0.5")
                s.fault, s.fault_on = fault, text
                try:
                    cam.take_image(shot="s", orientation_deg=0, range_name="near",
                                   source_ids=[5])
                    c = "image"
                except LWDAQError as e:
                    c = "one-line fault" if "\n" not in str(e) else "several lines"
                except Exception as e:  # noqa: BLE001 -- what else escapes is the finding
                    c = f"{type(e).__name__} (not a fault of the camera)"
                n = sum("LWDAQ_acquire BCAM" in x for x in s.commands)
                counts["network faults"][f"{c}, {n} acquisition{'s' * (n != 1)}"] += 1
                if os.listdir(s.folder):
                    counts["network faults"]["file left on the server"] += 1
            finally:
                s.stop()


class _FaultyPositioner(StandInPositioner):
    """The stand-in's positioner that, before an image, sets a fault at a random command of
    it with probability p (the faults counted in .n)."""

    WHERE = ["LWDAQ_config_BCAM(daq_", "LWDAQ_acquire", "(memory_name)]", "file tempfile"]

    def __init__(self, server, rng, p):
        super().__init__(server)
        self.rng, self.p, self.n = rng, p, 0

    def announce(self, shot):
        super().announce(shot)
        if self.rng.random() < self.p:
            self.server.fault = self.rng.choice(FAULTS)
            self.server.fault_on = self.rng.choice(self.WHERE)
            self.n += 1


def network_session(counts, rng, p=0.4):
    """A whole session (the 93 shots) through the stand-in with a fault before each image
    with probability p, resumed after each stop: acquisitions against images, and its
    image files against those of a session without faults (the sidecars differ by what a
    real camera records: the server's address, its memory names)."""
    plan, root = acquisition_plan(), tempfile.mkdtemp(prefix="bcam-net-")
    images = {}
    try:
        for label, prob in (("clean", 0.0), ("faults", p)):
            s = StandInServer(ModelCamera(note_cameras()[0], note_apparatus())).start()
            s.driver_timeout_s = 0.2
            cam = LWDAQCamera.from_url(f"lwdaq://127.0.0.1:{s.port}?driver=127.0.0.1"
                                       "&timeout=0.5")
            pos = _FaultyPositioner(s, rng, prob)
            stops, folder = 0, os.path.join(root, label)
            while True:
                session = Session.open(folder, {"seed": 1}, resume=True)
                try:
                    acquire(cam, session, plan, positioner=pos)
                    break
                except LWDAQError:
                    stops += 1
            n = sum("LWDAQ_acquire BCAM" in x for x in s.commands)
            s.stop()
            images[label] = {k: v for k, v in hostile.digests(folder).items()
                             if k.endswith((".daq", ".png"))}
            counts["network session"][f"{label}: {pos.n} faults, {stops} stops resumed, "
                                      f"{len(plan)} images, {n} acquisitions"] += 1
        a, b = images["clean"], images["faults"]
        differ = [k for k in a if a[k] != b.get(k)]
        counts["network session"][f"image files differing from the clean session's: "
                                  f"{len(differ)} of {len(a)}"] += 1
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--per-kind", type=int, default=130)
    ap.add_argument("--kills", type=int, default=14)
    ap.add_argument("--console", type=int, default=40)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.quick:
        a.per_kind, a.kills, a.console = 20, 2, 10
    rng = random.Random(a.seed)
    counts, examples, notes = collections.defaultdict(collections.Counter), [], []
    root = tempfile.mkdtemp(prefix="bcam-campaign-")
    t = {}
    try:
        t0 = time.time()
        ws = hostile.Workspace(os.path.join(root, "ws"))
        argvs = fuzz(ws, rng, a.per_kind, counts, examples)
        t["1 fuzzed inputs"] = time.time() - t0
        t0 = time.time()
        through_the_console_script(ws, argvs, a.console, rng, counts)
        t["2 console script"] = time.time() - t0
        t0 = time.time()
        corrupted_sessions(os.path.join(root, "sessions"), counts, notes)
        t["3 corrupted sessions"] = time.time() - t0
        t0 = time.time()
        kr = hostile.kill_and_resume(os.path.join(root, "kill"), a.seed, a.kills)
        t["4 kill and resume"] = time.time() - t0
        t0 = time.time()
        full_disk(root, counts, notes, os.path.join(root, "kill", "whole"))
        t["5 full disk"] = time.time() - t0
        t0 = time.time()
        network(counts)
        network_session(counts, rng)
        t["6 network faults"] = time.time() - t0
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"fault campaign (seed {a.seed}, {a.per_kind} inputs per kind)")
    total = collections.Counter()
    for part, c in counts.items():
        print(f"{part}: {sum(c.values())} tried: " + ", ".join(f"{k} {v}" for k, v in
                                                               sorted(c.items())))
        if part in hostile.CASES:
            total.update(c)
    print(f"all fuzzed inputs (part 1): {sum(total.values())} tried: "
          + ", ".join(f"{k} {v}" for k, v in sorted(total.items())))
    print("corrupted sessions, one by one:")
    print("\n".join(notes))
    killed = sum(c == "killed" for _, c in kr["kills"])
    print(f"kill -9 and resume (seed {kr['seed']}): {killed} of {len(kr['kills'])} runs killed "
          f"at {[k for k, _ in kr['kills']]} s (uninterrupted: {kr['whole_s']:.1f} s), final "
          f"exit {kr['final']}; {kr['files']} files, {kr['images']} images; missing "
          f"{len(kr['missing'])}, differing {len(kr['differ'])} {kr['differ']}; not compared: "
          + ", ".join(f"{k} ({hostile.NOT_COMPARED[k]})" for k in kr["not_compared"]))
    for name, c, argv, why in examples:
        print(f"failure: {name}: {c}: {argv!r}: {why!r}")
    print("seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()))


if __name__ == "__main__":
    main()
