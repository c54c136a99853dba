"""Sessions and --out: nothing lost, nothing repeated, nothing overwritten. The folder rules
(lab.outdir), the lock, crash leftovers, checksums on resume and replay, and a resumed
acquisition equal to an uninterrupted one (in-process, the model camera; the subprocess
kill test is tests/test_kill_resume.py)."""
import contextlib
import hashlib
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from hardware.replay import ReplayCamera, ReplayError
from model_camera import ModelCamera
from virtual_bench.core.database import append_entries, read_database
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.lab.acquire import acquire
from virtual_bench.lab.cli import main
from virtual_bench.lab.outdir import LOCK_FILE, OutDirError, check_out
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.session import Session, SessionError

import hostile

PLAN = acquisition_plan()


def camera():
    return ModelCamera(note_cameras()[0], note_apparatus(), seed=7)


def digests(folder):
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            if f != LOCK_FILE:
                p = os.path.join(root, f)
                out[os.path.relpath(p, folder)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


class Stop(Exception):
    pass


def test_a_resumed_acquisition_is_the_uninterrupted_one(tmp_path, monkeypatch):
    """Interrupted after 10, 40 and 70 images (a new camera object each time: a new
    process), resumed: every file is the same bytes as an uninterrupted session's (both
    started at the same second, which session.json holds). Shots of one pose
    (stage_o000_i10, block_o000_s5, data_near_o000_s5 ...) are each their own image; with
    a per-pose count restarting at each resume they were copies."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    whole = Session.open(str(tmp_path / "whole"), {"seed": 7}, resume=False)
    acquire(camera(), whole, PLAN)
    parts = str(tmp_path / "parts")
    for stop in (10, 40, 70, None):
        s = Session.open(parts, {"seed": 7}, resume=stop != 10)
        seen = []

        def progress(shot):
            seen.append(shot)
            if len(seen) == stop:
                raise Stop
        try:
            acquire(camera(), s, PLAN, progress=progress)
        except Stop:
            pass
        s.close()
    a, b = digests(str(tmp_path / "whole")), digests(parts)
    assert a.keys() == b.keys() and len(a) == 3 * len(PLAN) + 1
    assert [k for k in a if a[k] != b[k]] == []
    shared = [s.name for s in PLAN if (s.orientation_deg, s.range_name, s.source_id,
                                       s.stage_mm) == (0, "near", 5, (0.0, 0.0))]
    assert len(shared) >= 2 and len({a[f"images/{n}.daq"] for n in shared}) == len(shared)



def test_a_diffraction_kernel_is_its_holes_whatever_was_rendered_before():
    """A resumed process renders the images an uninterrupted one did only if no image
    depends on what the process rendered earlier: the diffraction kernel of a hole 10 um
    from one already cached is that hole's own (as a fresh process computes it), not the
    cached neighbour's (with a cache by position to 0.5 mm, a killed and resumed
    `bcam-lab calibrate` gave other pixels for a whole image set)."""
    from dataclasses import replace

    import scenes.diffraction as D
    from scenes.render import BenchRenderer
    from virtual_bench.core.bench import default_bench
    renderer = BenchRenderer(default_bench(), tracer="reference", source="uniform")
    a = renderer.hole(90, "far", 7)
    b = replace(a, centre=a.centre + 0.01)
    D._KERNELS.clear()
    fresh = renderer.diffraction.kernel(b)[0].copy()
    D._KERNELS.clear()
    renderer.diffraction.kernel(a)
    after = renderer.diffraction.kernel(b)[0]
    assert np.array_equal(after, fresh)
    assert not np.array_equal(renderer.diffraction.kernel(a)[0], fresh)  # b has its own
    D._KERNELS.clear()

def test_out_rules_refuse_before_anything_is_written(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "calibration.txt").write_text("REAL CMM DATA\n")
    (tmp_path / "f").write_text("a file\n")
    for path, kind, needle in ((str(user), "session", "not empty and not a session"),
                               ("", "session", "expected a folder name"),
                               (str(tmp_path / "f"), "model", "is a file"),
                               (str(tmp_path / "f" / "x"), "render", "is a file"),
                               (str(user), "model", "not empty"),
                               (str(user), "acquire", "not empty"),
                               (str(tmp_path / "none"), "report", "no such folder")):
        with pytest.raises(OutDirError, match=needle):
            check_out(path, kind)
    check_out(str(tmp_path / "new" / "deeper"), "session")  # new: fine, nothing created
    assert sorted(os.listdir(tmp_path)) == ["f", "user"]
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    with pytest.raises(OutDirError, match="use --resume"):
        check_out(s.root, "session")
    check_out(s.root, "session", resume=True)
    with pytest.raises(OutDirError, match="not empty"):
        check_out(s.root, "model")
    assert (user / "calibration.txt").read_text() == "REAL CMM DATA\n"


def test_commands_refuse_a_users_folder_and_create_no_out(tmp_path, capsys):
    """The issue's cases: calibrate into a folder holding the user's calibration.txt,
    --out '', calibrate-model into a session, acquire over an earlier image."""
    user = tmp_path / "user"
    user.mkdir()
    (user / "calibration.txt").write_text("REAL CMM DATA\n")
    (user / "report.md").write_text("mine\n")
    before = hostile.Workspace.snapshot(type("W", (), {"folder": str(tmp_path)})())
    for argv in (["calibrate", "--out", str(user)], ["calibrate", "--out", ""],
                 ["calibrate-model", "--out", str(user)],
                 ["render", "--orientation", "0", "--range", "near", "--out", str(user)],
                 ["calibrate-model", "--seed", "-3", "--out", str(tmp_path / "new")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("bcam-lab: error:"), err
    after = hostile.Workspace.snapshot(type("W", (), {"folder": str(tmp_path)})())
    assert after == before  # nothing touched, no --out created
    out = tmp_path / "m"
    assert main(["calibrate-model", "--out", str(out)]) == 0
    capsys.readouterr()
    text = (out / "calibration.txt").read_bytes()
    assert main(["calibrate-model", "--out", str(out)]) == 2  # never over its own files
    assert (out / "calibration.txt").read_bytes() == text


def test_acquire_never_overwrites_an_image(tmp_path, capsys):
    out = str(tmp_path / "a")
    replay = tmp_path / "r"
    replay.mkdir()
    from virtual_bench.core.images import write_daq
    write_daq(camera().take_image(shot="x", orientation_deg=0, range_name="near",
                                  source_ids=[5]), replay / "o000_near_s5.daq")
    argv = ["acquire", "--camera", f"replay:{replay}", "--sources", "5", "--out", out]
    assert main(argv) == 0
    first = digests(out)
    assert main(argv) == 2 and "never overwritten" in capsys.readouterr().err
    assert digests(out) == first
    assert main([*argv[:-4], "--sources", "5", "--orientation", "90", "--out", out]) == 2


@contextlib.contextmanager
def lock_held_elsewhere(folder: str):
    """Another process holding folder's lock (`lab.outdir.Lock`) while the block runs;
    yields its pid; SIGKILLed after (the kernel drops its lock, the file stays)."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from virtual_bench.lab.outdir import Lock; "
         "Lock.take(sys.argv[1]); print('held', flush=True); time.sleep(60)", folder],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        yield holder.pid
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_keeps_a_second_process_out_and_dies_with_its_holder(tmp_path):
    folder = str(tmp_path / "s")
    Session.open(folder, {"seed": 1}, resume=False).close()
    with lock_held_elsewhere(folder) as pid:
        with pytest.raises(SessionError, match=f"in use by another bcam-lab .pid {pid}"):
            Session.open(folder, {"seed": 1}, resume=True)
    assert os.path.exists(os.path.join(folder, LOCK_FILE))
    Session.open(folder, {"seed": 1}, resume=True).close()  # the stale lock is no obstacle


def test_resume_cleans_leftovers_and_checks_every_image_and_setting(tmp_path):
    root = str(tmp_path / "s")
    s = Session.open(root, {"seed": 1, "spp": 4}, resume=False)
    acquire(camera(), s, PLAN[:3])
    s.close()
    for where in (root, s.images):
        open(os.path.join(where, ".tmp-abc" + "x.json"), "w").write("{half")
    s = Session.open(root, {"seed": 1, "spp": 4}, resume=True)
    assert not [n for n in os.listdir(s.images) + os.listdir(root) if n.startswith(".tmp-")]
    s.close()
    with pytest.raises(SessionError, match="another --spp"):
        Session.open(root, {"seed": 1, "spp": 8}, resume=True)
    daq = os.path.join(s.images, PLAN[1].name + ".daq")
    data = bytearray(open(daq, "rb").read())
    data[5000] ^= 0xFF  # one flipped pixel byte
    open(daq, "wb").write(bytes(data))
    with pytest.raises(SessionError, match=PLAN[1].name + ".daq: its content differs"):
        Session.open(root, {"seed": 1, "spp": 4}, resume=True)
    with pytest.raises(ReplayError, match="differs from the SHA-256"):
        ReplayCamera(root).take_image(shot=PLAN[1].name, orientation_deg=0, range_name="near",
                                      source_ids=[PLAN[1].source_id],
                                      stage_mm=PLAN[1].stage_mm)


def test_replay_serves_the_shot_asked_for_and_reads_only_inside(tmp_path):
    root = str(tmp_path / "s")
    s = Session.open(root, {"seed": 1}, resume=False)
    acquire(camera(), s, PLAN)
    cam = ReplayCamera(root)
    for shot in (PLAN[10], PLAN[42], PLAN[-32]):  # stage_o000_i10, block_o000_s5, data
        img = cam.take_image(shot=shot.name, orientation_deg=shot.orientation_deg,
                             range_name=shot.range_name, source_ids=[shot.source_id],
                             stage_mm=shot.stage_mm)
        assert os.path.basename(img.metadata["replayed_from"]) == shot.name + ".daq"
    with pytest.raises(ReplayError, match="no image of shot nothing"):
        cam.take_image(shot="nothing", orientation_deg=0, range_name="near", source_ids=[5])
    with pytest.raises(ReplayError, match="was taken at"):
        cam.take_image(shot=PLAN[-1].name, orientation_deg=0, range_name="near",
                       source_ids=[5])
    outside = tmp_path / "secret.daq"
    outside.write_bytes(open(os.path.join(s.images, PLAN[0].name + ".daq"), "rb").read())
    side = os.path.join(s.images, PLAN[0].name + ".json")
    meta = json.load(open(side))
    for bad in ("../../secret.daq", str(outside)):
        meta["files"] = [bad]
        json.dump(meta, open(side, "w"))
        with pytest.raises(ReplayError, match="refused"):
            ReplayCamera(root)
    os.remove(side)
    os.symlink(outside, os.path.join(s.images, "link.daq"))
    meta["files"], meta["shot"]["name"] = ["link.daq"], "linked"
    json.dump(meta, open(os.path.join(s.images, "linked.json"), "w"))
    with pytest.raises(ReplayError, match="leads outside"):
        ReplayCamera(root)
    deep = tmp_path / "deep"  # JSON nested past Python's recursion limit (the campaign's)
    deep.mkdir()
    (deep / "x.json").write_text("[" * 5000)
    with pytest.raises(ReplayError, match="corrupt sidecar"):
        ReplayCamera(str(deep))


def test_appending_the_same_calibration_again_adds_nothing(tmp_path):
    db = tmp_path / "db.txt"
    text = hostile.good_database_text()
    append_entries(db, text)
    first = db.read_bytes()
    assert append_entries(db, text) == [] and db.read_bytes() == first
    assert len(read_database(db)) == 2


def test_source_date_epoch_is_the_start_time_and_is_checked(tmp_path, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1000000000")
    s = Session.open(str(tmp_path / "a"), {"seed": 1}, resume=False)
    assert s.started_unix_s() == 1000000000
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "soon")
    with pytest.raises(SessionError, match="SOURCE_DATE_EPOCH"):
        Session.open(str(tmp_path / "b"), {"seed": 1}, resume=False)
    assert time.time() > 1000000000


def test_reference_sets_refuse_a_bad_out_seed_or_spread_before_rendering(tmp_path, capsys):
    mine = tmp_path / "f"
    mine.write_text("mine\n")
    new = str(tmp_path / "o")
    for argv, needle in [(["--out", str(mine)], "is a file, expected a folder"),
                         (["--out", new, "--seed", "-1"], "--seed -1"),
                         (["--out", new, "--seed", "nan"], "--seed"),
                         (["--out", new, "--spread-seeds", "1"], "--spread-seeds 1"),
                         (["--out", "bad\0name"], "NUL")]:
        assert main(["reference-sets", "--sets", "renders", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, (argv, err)
    assert mine.read_text() == "mine\n" and sorted(os.listdir(tmp_path)) == ["f"]


def test_regress_junit_replaces_only_a_report_of_its_own(tmp_path, capsys):
    """--junit FILE: a new file, or the report regress wrote there before (a CI run
    again); a user's file of that name is refused before the set is read, unchanged."""
    from virtual_bench.lab.regress import JUNIT_ROOT
    reference_set = os.path.join(os.path.dirname(__file__), "data", "reference", "renders")
    mine = tmp_path / "report.xml"
    mine.write_text("<?xml version='1.0'?>\n<mine/>\n")
    assert main(["regress", reference_set, "--junit", str(mine)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "never overwritten" in err
    assert mine.read_text() == "<?xml version='1.0'?>\n<mine/>\n"
    ours = tmp_path / "ci.xml"
    assert main(["regress", reference_set, "--junit", str(ours)]) == 0
    capsys.readouterr()
    assert JUNIT_ROOT in ours.read_bytes()[:200]
    ours.write_bytes(ours.read_bytes().replace(b'failures="0"', b'failures="7"', 1))
    assert main(["regress", reference_set, "--junit", str(ours), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["passed"] is True
    assert b'failures="7"' not in ours.read_bytes()  # replaced by this run's report
    assert sorted(os.listdir(tmp_path)) == ["ci.xml", "report.xml"]


CYLINDER = "camera.mirror1.sag_cylindrical_waves"


def test_sweep_refuses_bad_numbers_and_huge_sweeps_before_anything(tmp_path, capsys):
    """sweep's flags as every command's (lab.inputs), a seeds range or grid too big to
    list refused at once (1-99999999999 tried to build a list of 1e11 seeds)."""
    out = str(tmp_path / "sweep")
    many = ",".join(str(i / 100) for i in range(101))
    for argv, needle in [(["--jobs", "1e3"], "--jobs"), (["--jobs", "999"], "--jobs 999"),
                         (["--spp", "0"], "--spp 0"), (["--spp", "nan"], "--spp"),
                         (["--seeds", "0-99999999999"], "--seeds 0-99999999999"),
                         (["--seeds", "4294967296"], "at most 10000 seeds from 0 to"),
                         (["--set", f"{CYLINDER}={many}", "--seeds", "1-100"],
                          "101 points x 100 seeds"),
                         (["--out", "a\0b"], "NUL")]:
        t0 = time.monotonic()
        assert main(["sweep", "--out", out, *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, (argv, err)
        assert time.monotonic() - t0 < 5, argv
    assert os.listdir(tmp_path) == []


def test_a_sweeps_folder_is_locked_against_a_second_sweep(tmp_path, capsys):
    folder = str(tmp_path / "sweep")
    os.makedirs(folder)
    with lock_held_elsewhere(folder) as pid:
        assert main(["sweep", "--out", folder, "--set", f"{CYLINDER}=0,1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"in use by another bcam-lab (pid {pid})" in err
        assert os.listdir(folder) == [LOCK_FILE]  # no sweep.json: nothing written


def test_plot_redraws_a_sweep_only_when_no_sweep_works_in_it(tmp_path, monkeypatch, capsys):
    """bcam-lab plot SWEEP writes the sweep's table and figures: under the sweep's lock
    (refused while another process holds it, nothing written), and a manifest that is
    nonsense (nested past the recursion limit) is one line."""
    import test_sweep
    from virtual_bench.lab.studies import sweep as sweep_mod
    monkeypatch.setattr(sweep_mod, "run_task", test_sweep.fake_task([]))
    out = tmp_path / "t"
    sweep_mod.run_sweep(test_sweep.spec([(CYLINDER, [0, 2])], seeds=[1]), str(out),
                        progress=False)
    (out / "summary.csv").unlink()
    with lock_held_elsewhere(str(out)):
        assert main(["plot", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "in use by another bcam-lab" in err
        assert not (out / "summary.csv").exists()
    assert main(["plot", str(out)]) == 0 and (out / "summary.csv").is_file()
    capsys.readouterr()
    (out / "sweep.json").write_text("[" * 5000)
    assert main(["plot", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a sweep's manifest" in err and "internal" not in err


def test_a_job_resumed_with_other_settings_is_refused_before_its_workers_start(tmp_path,
                                                                               monkeypatch):
    """run_job --resume on a session of another seed or error model: refused by the
    setting's name (the error model before the bench it changes), and no Dask cluster is
    started for it."""
    import virtual_bench.lab.job as job
    from virtual_bench.core.bench import default_bench
    from virtual_bench.lab.calibration import session_header
    bench = default_bench()
    model = bench.error_model()
    root = str(tmp_path / "s")
    kw = {"spp": 4, "tracer": "reference", "source": "uniform"}
    Session.open(root, session_header(bench, model, seed=1, **kw), resume=False).close()

    def no_cluster(**_):
        raise AssertionError("a cluster was started")
    monkeypatch.setattr(job, "dask_client", no_cluster)
    with pytest.raises(SessionError, match="another --seed"):
        job.run_job(bench, out_dir=root, seed=2, resume=True, **kw)
    with pytest.raises(SessionError, match=r"another error model \(--errors"):
        job.run_job(bench, out_dir=root, seed=1, resume=True,
                    errors=model.with_switches("all,-cmm"), **kw)


def test_the_progress_of_a_resumed_session_counts_each_image_once(tmp_path):
    """A session resumed with 3 of its shots taken: the progress lines count from 3 to the
    plan's length and never past it (they counted the taken ones again)."""
    import io

    from virtual_bench.lab.progress import ImageProgress
    root = str(tmp_path / "s")
    s = Session.open(root, {"seed": 1}, resume=False)
    acquire(camera(), s, PLAN[:3])
    s.close()
    out = io.StringIO()
    s = Session.open(root, {"seed": 1}, resume=True)
    acquire(camera(), s, PLAN[:10], progress=ImageProgress(stream=out))
    s.close()
    lines = out.getvalue().splitlines()
    assert lines[0].endswith("10 images, 3 already taken")
    counts = [int(line.split("image ")[1].split(" of ")[0]) for line in lines[1:]]
    assert counts[-1] == 10 and all(c <= 10 for c in counts) and "-0 s" not in out.getvalue()
