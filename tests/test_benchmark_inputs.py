"""The benchmark scripts' bad input: one line on stderr naming the flag or file, exit 2,
before any work (benchmarks/_args.py); a --from that is a FIFO or a folder is refused,
not read until it blocks."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(script, *argv):
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", script), *argv],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    return p.returncode, p.stdout, p.stderr


@pytest.mark.parametrize("script,argv,needle", [
    ("closure.py", ["--from", "FIFO"], "found a FIFO"),
    ("sigma_honesty.py", ["--from", "FIFO"], "found a FIFO"),
    ("sigma_honesty.py", ["--from", "DIR"], "found a folder"),
    ("sigma_honesty.py", ["--from", "EMPTY"], "not a results.json of this benchmark"),
    ("job_time.py", ["--keep", "EMPTY"], "--keep"),
    ("job_time.py", ["--spp", "0"], "--spp 0: expected 1 to 4096"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, script, argv, needle):
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "empty").write_text("")
    names = {"FIFO": str(tmp_path / "fifo"), "DIR": str(tmp_path),
             "EMPTY": str(tmp_path / "empty")}
    code, out, err = run(script, *[names.get(a, a) for a in argv])
    assert code == 2 and out == "" and len(err.splitlines()) == 1, err
    assert err.startswith(f"{script}: error: ") and needle in err, err
