"""Files a user names: a FIFO, a device or a folder is refused before a read can block
(core/reading.py), and a path to write that the file system would refuse late is refused
first (lab/outdir.check_name, --append-to, the database words)."""
import os
import re
import stat

import pytest

from virtual_bench.core.height_map import HeightMapError, read_height_map
from virtual_bench.core.reading import NotRegularFile, open_regular
from virtual_bench.lab import cli
from virtual_bench.lab.outdir import OutDirError, check_name


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "pipe.txt"
    os.mkfifo(path)
    return path


def _char_devices() -> list[str]:
    """The endless character devices this machine has (a sandbox may have none)."""
    return [d for d in ("/dev/zero", "/dev/urandom")
            if os.path.exists(d) and stat.S_ISCHR(os.stat(d).st_mode)]


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_open_regular_reads_a_file_and_names_what_else_it_found(tmp_path, fifo, no_hang):
    (tmp_path / "a.txt").write_text("words")
    with open_regular(tmp_path / "a.txt", "r", encoding="utf-8") as f:
        assert f.read() == "words"
    for path, kind in ((fifo, "a FIFO"), (tmp_path, "a folder"),
                       *((d, "a character device") for d in _char_devices()[:1])):
        with pytest.raises(NotRegularFile, match=f"expected a regular file, found {kind}"):
            open_regular(path)
    with pytest.raises(FileNotFoundError):
        open_regular(tmp_path / "missing")
    with pytest.raises(ValueError, match="expected a reading mode"):
        open_regular(tmp_path / "a.txt", "w")


def test_every_file_reading_command_refuses_a_fifo_in_one_line(capsys, tmp_path, fifo,
                                                                no_hang):
    for argv in (("fit", fifo), ("compare", fifo), ("spots", fifo),
                 ("calibrate", "--quick", "--apparatus", fifo, "--out", tmp_path / "o1"),
                 ("bearing", fifo, "100", "100")):
        code, out, err = run(capsys, *argv)
        assert code == 2 and out == "" and len(err.splitlines()) == 1, (argv, err)
        assert "FIFO" in err and str(fifo) in err, (argv, err)
    assert not (tmp_path / "o1").exists()


def test_a_device_or_a_folder_given_as_a_database_is_refused(capsys, tmp_path, no_hang):
    cases = [(d, "character device") for d in _char_devices()[:1]] + [(tmp_path, "folder")]
    for path, kind in cases:
        code, out, err = run(capsys, "fit", path)
        assert code == 2 and f"found a {kind}" in err and len(err.splitlines()) == 1, err


def test_a_height_map_fifo_is_refused_by_name(tmp_path, no_hang):
    for name in ("h.npy", "h.csv"):
        os.mkfifo(tmp_path / name)
        with pytest.raises(HeightMapError, match=f"{name}: camera.mirror1.height_map_file: "
                           "cannot read: expected a regular file, found a FIFO"):
            read_height_map(str(tmp_path / name), where="camera.mirror1.height_map_file")


@pytest.mark.parametrize("where,needle", [
    ("fifo", "expected a database file, found no regular file"),
    ("under_file", "is a file; expected an existing folder"),
    ("no_folder", "does not exist; expected an existing folder"),
    ("long", "a name of 304 bytes; the file system takes at most"),
    ("control", "a control character ('\\x1b')"),
])
def test_append_to_is_checked_before_anything_is_computed(capsys, tmp_path, fifo, no_hang,
                                                           where, needle):
    (tmp_path / "afile").write_text("x")
    target = {"fifo": fifo, "under_file": tmp_path / "afile" / "x.db",
              "no_folder": tmp_path / "none" / "x.db", "long": tmp_path / ("a" * 301 + ".db"),
              "control": tmp_path / "x\x1b.db"}[where]
    before = sorted(os.listdir(tmp_path))
    code, out, err = run(capsys, "calibrate-model", "--append-to", target,
                         "--out", tmp_path / "o")
    assert code == 2 and out == "" and len(err.splitlines()) == 1, err
    assert needle in err and "--append-to" in err, err
    assert sorted(os.listdir(tmp_path)) == before, "a file was touched"


def test_check_name_refuses_what_the_file_system_would_refuse_late(tmp_path):
    check_name(str(tmp_path / "runs" / "new"), "--out", below=128)  # fine: nothing raised
    for path, needle in ((tmp_path / "a\tb", "a control character ('\\t')"),
                         (tmp_path / ("n" * 256), "a name of 256 bytes"),
                         (tmp_path.joinpath(*["d" * 200] * 20), "bytes long; expected under")):
        with pytest.raises(OutDirError, match=re.escape(needle)):
            check_name(str(path), "--out", below=128)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("flag,value,needle", [
    ("--out", "o\x1b[31m", "a control character ('\\x1b')"),
    ("--out", "n" * 300, "a name of 300 bytes"),
    ("--device-id", "x" * 101, "101 characters, expected at most 100"),
    ("--operator", "a\x07b", "no spaces, braces or control characters"),
])
def test_calibrate_refuses_names_it_could_not_write_before_starting(capsys, tmp_path,
                                                                    monkeypatch, flag, value,
                                                                    needle):
    monkeypatch.chdir(tmp_path)
    argv = ["calibrate", "--quick", flag, value] + ([] if flag == "--out" else ["--out", "o"])
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == "" and len(err.splitlines()) == 1 and needle in err, err
    assert os.listdir(tmp_path) == []
