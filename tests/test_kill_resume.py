"""Kill -9 and resume: a real `bcam-lab calibrate` subprocess (cheap settings: the reference
tracer, a uniformly lit hole, 1 ray per pixel, --quick) killed with SIGKILL at random
points, resumed each time, ends byte for byte as an uninterrupted run of the same seed
(tests/hostile.py, `kill_and_resume`).

Compared: every file of both folders (images, sidecars, calibration.json, constants.json,
calibration.txt, cameras.txt, bench.json, session.json, figures). Not compared, and why
(hostile.NOT_COMPARED): job.json and report.md (and report.html, the same as one page)
hold the seconds each stage took and how many images the last process took (lab.results
keeps them out of the other files); .bcam-lab.lock holds the pid of its last holder. Both runs start with the same
SOURCE_DATE_EPOCH (the session's start time, which its database entries carry). The kill
points are drawn from a seeded Random; the seed is in the test's id."""
import pytest

import hostile

KILLS = 5


@pytest.mark.slow
@pytest.mark.parametrize("seed", [20240611])
def test_killed_at_random_points_and_resumed_is_byte_identical(tmp_path, seed):
    r = hostile.kill_and_resume(str(tmp_path), seed, KILLS)
    assert r["final"] == 0, r["final_err"]
    assert sum(c == "killed" for _, c in r["kills"]) >= KILLS - 1, r["kills"]
    assert r["missing"] == [] and r["differ"] == [], r
    assert r["images"] == 93 and set(r["not_compared"]) == {"job.json", "report.md",
                                                             "report.html", ".bcam-lab.lock"}
