"""Where a command may write: the rules of `--out`, the lock that guards a session, and the
crash leftovers a resumed session cleans.

Order of calls: `check_out(path, kind, resume=...)` before anything is computed (it reads,
never writes: a refused command creates no folder); `claim(path, kind, resume=...)` then
creates the folder where needed and, for a session (and the report redrawn in one), takes
its `Lock` (held until the process ends or `lock.release()`; the other kinds write into a
new or empty folder without replacing any file, `core.atomic`'s overwrite=False, and leave
no lock file); `clean_leftovers(folder)` removes the `.tmp-*` files of an interrupted
atomic write (`core.atomic`); `no_clobber(paths)` refuses a file that exists already.

The rules (OutDirError, a ValueError, names the folder and what was expected):
- `--out` names a folder: not '', not a file, in a writable place (the nearest existing
  folder above a new one must be writable), with no control character and no name or
  length the file system refuses (`check_name`, which `--append-to` takes too);
- KINDS["session"] (`calibrate`): a new or empty folder, or a session (its session.json)
  that only `--resume` goes on with; anything else is refused;
- "render" and "model" (`render`, `calibrate-model`): a new or empty folder;
- "acquire": a new or empty folder, or one where only `acquire` wrote (`acquired_*`
  files), and never over an image already there;
- "report": a session's folder (the report redraws report.md, report.html and figures/,
  which the session's own command wrote, and nothing else);
- "sets" (`reference-sets`): any folder; each set goes into a new folder of its name
  there, and one that exists already is refused before anything is rendered
  (`lab.reference_sets.make_sets`), so nothing there is overwritten;
- "sweep" (`sweep`): the name and place only; `lab.studies.sweep.check_out` takes a new or
  empty folder or the same sweep's (to resume it), and the sweep is locked like a session.
Empty means nothing but this lab's lock file and crash leftovers. The lock is `fcntl.flock`
on LOCK_FILE: the kernel drops it when its process dies, however it dies, so a lock left by
a killed process is never in the way (the pid in the file only names the holder).
It decides nothing about what a session holds (see `lab.session`).
"""
from __future__ import annotations

import fcntl
import os
import re
import stat

LOCK_FILE = ".bcam-lab.lock"
LEFTOVER = re.compile(r"^\.tmp-")
KINDS = ("session", "render", "model", "acquire", "report", "sets", "sweep")
SESSION_HEADER = "session.json"
ACQUIRED = re.compile(r"^acquired_.*\.(daq|png|json)$")


class OutDirError(ValueError):
    """An --out that the command may not write into; the message says why and what to do."""


class SessionLockedError(OutDirError):
    """Another process holds the session's lock."""


def _ours(name: str) -> bool:
    """This lab's lock file or an interrupted write's leftover (not content)."""
    return name == LOCK_FILE or bool(LEFTOVER.match(name))


def _content(path: str) -> list[str]:
    return sorted(n for n in os.listdir(path) if not _ours(n))


def contents(path: str) -> list[str]:
    """The names in folder path, but this lab's lock file and crash leftovers."""
    return _content(path)


def _writable_place(path: str, option: str) -> None:
    """path (or, for a new folder, the nearest existing folder above it) is a writable
    folder."""
    probe = _nearest_existing(path)
    if not os.path.isdir(probe):
        raise OutDirError(f"{option} {path}: {probe} is a file, expected a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutDirError(f"{option} {path}: {probe} is not writable (read-only?)")


#: The longest path a command writes below its --out (repeat/images/, a `.tmp-` name of an
#: atomic write, an image's sidecar: ~70 characters), with room to spare
BELOW_OUT = 128


def _nearest_existing(path: str) -> str:
    probe = os.path.abspath(path)
    while not os.path.exists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    return probe


def check_name(path: str, option: str, *, below: int = 0) -> None:
    """OutDirError, before anything is written, for a path to write that the file system
    would refuse only later: a control character in it (it would reach the terminal in
    the progress lines), a name longer than the nearest existing folder's NAME_MAX, or
    the absolute path plus below (the longest path written under it) beyond PATH_MAX.
    It does not check that the place is writable (`check_out` does)."""
    if not path.isprintable():
        bad = next(c for c in path if not c.isprintable())
        raise OutDirError(f"{option} {path!r}: a control character ({bad!r}) in a file name "
                          "is not allowed")
    probe, full = _nearest_existing(path), os.path.abspath(path)
    name_max = _pathconf(probe, "PC_NAME_MAX", 255)
    long = [n for n in full.split(os.sep) if len(os.fsencode(n)) > name_max]
    if long:
        raise OutDirError(f"{option} {_short(path)}: a name of {len(os.fsencode(long[0]))} "
                          f"bytes; the file system takes at most {name_max}")
    path_max = _pathconf(probe, "PC_PATH_MAX", 4096)
    if len(os.fsencode(full)) + below >= path_max:
        raise OutDirError(f"{option} {_short(path)}: {len(os.fsencode(full))} bytes long; "
                          f"expected under {path_max - below} (the file system's PATH_MAX "
                          f"{path_max}, less {below} for what is written under it)")


def _short(path: str) -> str:
    return path if len(path) <= 80 else path[:80] + "..."


def _pathconf(path: str, name: str, default: int) -> int:
    try:
        return int(os.pathconf(path, name))
    except (OSError, ValueError):
        return default


def check_out(path, kind: str, *, resume: bool = False, option: str = "--out") -> None:
    """Refuse, before anything is written, an out folder that the command of `kind` may not
    write into (module docstring). Writes nothing."""
    if kind not in KINDS:
        raise ValueError(f"out-folder kind {kind!r}: expected one of {', '.join(KINDS)}")
    if not isinstance(path, str) or not path.strip():
        raise OutDirError(f"{option} {path!r}: expected a folder name")
    if "\0" in path:
        raise OutDirError(f"{option} {path!r}: a NUL byte is not allowed in a folder name")
    check_name(path, option, below=BELOW_OUT)
    _writable_place(path, option)
    if not os.path.exists(path):
        if kind in ("report",):
            raise OutDirError(f"{option} {path}: no such folder, expected a session")
        return
    _check_lock_file(path, option)
    if kind in ("sets", "sweep"):  # what they hold: lab.reference_sets, lab.studies.sweep
        return
    content = _content(path)
    if kind == "report":
        if SESSION_HEADER not in content:
            raise OutDirError(f"{path}: not a session folder (no {SESSION_HEADER})")
        _check_report_paths(path, option)
        return
    if not content:
        return
    if kind == "session":
        if SESSION_HEADER not in content:
            raise OutDirError(f"{option} {path}: not empty and not a session (it holds "
                              f"{_listing(content)}); nothing of it is overwritten: choose "
                              "a new or empty folder")
        if not resume:
            raise OutDirError(f"{option} {path}: a session exists here; use --resume to go on "
                              "with it or choose another --out")
        return
    if kind == "acquire" and all(ACQUIRED.match(n) for n in content):
        return
    what = " (or one holding only acquire's images)" if kind == "acquire" else ""
    raise OutDirError(f"{option} {path}: not empty (it holds {_listing(content)}); expected a "
                      f"new or empty folder{what}: nothing of it is overwritten, choose "
                      "another --out")


def _check_lock_file(folder: str, option: str) -> None:
    """A lock file that is a symbolic link, a FIFO or a folder is refused: the lock is
    written into (its holder's pid), and a link would write into another file."""
    lock = os.path.join(folder, LOCK_FILE)
    if os.path.lexists(lock) and (os.path.islink(lock) or not os.path.isfile(lock)):
        raise OutDirError(f"{option} {folder}: its {LOCK_FILE} is not a regular file (a "
                          "symbolic link, a FIFO or a folder); remove it: this lab writes "
                          "its lock there")


#: What `report` rewrites in a session: the report's two files and its figures' folder
REPORT_FILES, REPORT_FIGURES = ("report.md", "report.html"), "figures"


def _check_report_paths(folder: str, option: str) -> None:
    """The report's files and figures folder, where they exist, are what the session's
    command wrote: files, and a real folder (a symbolic link there would have the report
    write into another folder)."""
    figures = os.path.join(folder, REPORT_FIGURES)
    if os.path.islink(figures) or (os.path.lexists(figures) and not os.path.isdir(figures)):
        raise OutDirError(f"{option} {folder}: its {REPORT_FIGURES} is not the session's "
                          "own folder (a symbolic link or a file); nothing is written "
                          "through it")
    for name in REPORT_FILES:
        if os.path.isdir(os.path.join(folder, name)):
            raise OutDirError(f"{option} {folder}: its {name} is a folder, expected the "
                              "report's file")


def _listing(names: list[str]) -> str:
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def no_clobber(paths) -> None:
    """OutDirError naming the first of paths that exists (nothing is overwritten)."""
    for p in paths:
        if os.path.lexists(p):
            raise OutDirError(f"{p}: exists already; it is never overwritten: choose another "
                              "--out")


class Lock:
    """The exclusive lock of one folder (module docstring). `Lock.take(folder)` takes it,
    or gives the one this process holds already (a second session object of the same
    folder in one process shares it: the lock guards against other processes); it is held
    until `release()` or the end of the process."""

    _held: dict[str, "Lock"] = {}

    def __init__(self, folder: str, fd: int):
        self.folder, self.path, self.fd = folder, os.path.join(folder, LOCK_FILE), fd

    @classmethod
    def take(cls, folder: str) -> "Lock":
        key = os.path.realpath(folder)
        if key in cls._held and cls._held[key].fd is not None:
            return cls._held[key]
        path = os.path.join(folder, LOCK_FILE)
        try:  # never through a link: the lock is written into
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
                         | os.O_NONBLOCK, 0o644)
        except OSError as e:
            raise OutDirError(f"{path}: cannot take the lock ({e.strerror}): expected this "
                              "lab's lock file or none") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise OutDirError(f"{path}: not a regular file: expected this lab's lock file "
                              "or none")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise SessionLockedError(f"{folder}: in use by another bcam-lab (pid {holder}); "
                                     "wait until it ends") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        cls._held[key] = lock = cls(folder, fd)
        return lock

    def release(self) -> None:
        """Drop the lock (the file stays: removing it could let two processes lock two
        files of one name)."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
            Lock._held.pop(os.path.realpath(self.folder), None)


def clean_leftovers(folder: str) -> list[str]:
    """Remove the `.tmp-*` files of interrupted atomic writes in folder (only files, only
    that pattern); returns their names. Call it only under the folder's lock."""
    if not os.path.isdir(folder):
        return []
    gone = []
    for name in sorted(os.listdir(folder)):
        path = os.path.join(folder, name)
        if LEFTOVER.match(name) and os.path.isfile(path) and not os.path.islink(path):
            os.remove(path)
            gone.append(name)
    return gone


LOCKED_KINDS = ("session", "report", "sweep")


def claim(path: str, kind: str, *, resume: bool = False, option: str = "--out") -> Lock | None:
    """check_out, then the folder created (with its parents) and, for LOCKED_KINDS, locked;
    returns the lock (None for the other kinds)."""
    check_out(path, kind, resume=resume, option=option)
    os.makedirs(path, exist_ok=True)
    if kind not in LOCKED_KINDS:
        return None
    lock = Lock.take(path)
    check_out(path, kind, resume=resume, option=option)  # as it is now that it is ours
    return lock
