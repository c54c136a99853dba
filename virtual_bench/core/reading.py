"""Opening the files a user names for reading: regular files only, found out before a read
can block.

Order of calls: `open_regular(path, mode, encoding=..., max_bytes=...)` where
`open(path, mode, ...)` would be, for a file a user names (a database, an image, a bench,
a manifest) or one in a folder a user names (a session's sidecars and images, a reference
set, a sweep's rows); `load_json(path)` and `sha256_file(path, max_bytes=...)` for those
files' JSON and checksums. A FIFO
opened by `open()` waits for a writer, a character device (/dev/zero) never ends, and a
folder fails only at the read: `open_regular` opens without blocking, checks the file's
kind on the open descriptor (no race with a rename), and raises `NotRegularFile` (an
OSError whose strerror says what was found) before any byte is read, so the callers'
`except OSError` paths name it; a file larger than max_bytes (by its size on the
descriptor, before any read) raises `FileTooLarge`, an OSError too.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import stat

#: The largest JSON file of a session, a reference set or a sweep that is read (a session's
#: job.json is ~100 kB, a sweep's rows file a few MB)
MAX_JSON_BYTES = 64 << 20

#: What a non-regular file was, by its stat kind (the message's words)
_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class NotRegularFile(OSError):
    """A path to read that is not a regular file (its strerror says what it is; str()
    gives the strerror alone, since the callers' messages name the path)."""

    def __str__(self) -> str:
        return str(self.strerror)


class FileTooLarge(OSError):
    """A file to read larger than its reader takes (its strerror says the limit)."""

    def __str__(self) -> str:
        return str(self.strerror)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def open_regular(path, mode: str = "rb", *, encoding: str | None = None,
                 errors: str | None = None, max_bytes: int | None = None):
    """The file at path opened for reading as `open(path, mode, encoding=..., errors=...)`
    does, if it is a regular file (symbolic links followed) of at most max_bytes (None: no
    limit); NotRegularFile (errno EINVAL, strerror "expected a regular file, found a FIFO
    (named pipe)" etc.) or FileTooLarge (EFBIG) otherwise, and the OSError of `os.open`
    for a missing or unreadable path. Reading modes only."""
    if any(c in mode for c in "wax+"):
        raise ValueError(f"open_regular mode {mode!r}: expected a reading mode ('r' or 'rb')")
    fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFile(errno.EINVAL,
                                 f"expected a regular file, found {_kind(st.st_mode)}",
                                 os.fspath(path))
        if max_bytes is not None and st.st_size > max_bytes:
            raise FileTooLarge(errno.EFBIG, f"{st.st_size} bytes, larger than the "
                               f"{max_bytes} this reader takes", os.fspath(path))
        os.set_blocking(fd, True)
        return os.fdopen(fd, mode, encoding=encoding, errors=errors)
    except BaseException:
        os.close(fd)
        raise


#: The largest number (in size) a file the lab wrote holds: its figures are physical
#: (mm, um, urad, s, counts) or seeds and condition numbers, all far below it
MAX_NUMBER = 1e100


def load_json(path, *, max_bytes: int = MAX_JSON_BYTES, finite: bool = False):
    """The JSON value of the regular file at path (UTF-8, at most max_bytes): OSError
    (`open_regular`'s), UnicodeDecodeError, ValueError (json's) or RecursionError as
    json.load raises them. finite (for the files the lab wrote): a NaN, an Infinity, a
    number that overflows a float (1e400) or any number beyond +-MAX_NUMBER (1e308, an
    integer of 200 digits) is a ValueError too (the lab writes none: `core.atomic.jsonable`
    writes null for a number it cannot state). It checks nothing else of the value."""
    hooks = {"parse_constant": _no_constant, "parse_float": _finite_float,
             "parse_int": _small_int} if finite else {}
    with open_regular(path, "r", encoding="utf-8", max_bytes=max_bytes) as f:
        return json.load(f, **hooks)


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number (expected a number or null)")


def _within(v, text: str):
    """v, the number JSON text gives, unless it is beyond +-MAX_NUMBER."""
    if abs(v) > MAX_NUMBER:
        raise ValueError(f"{text} is beyond +-{MAX_NUMBER:g}, which the lab never writes")
    return v


def _finite_float(text: str) -> float:
    v = float(text)
    if v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"{text[:40]} is not a finite number")
    return _within(v, text[:40])


def _small_int(text: str) -> int:
    if len(text) > 101:  # more digits than MAX_NUMBER has: int() of them would be slow too
        _within(float("inf"), f"{text[:40]}... ({len(text)} digits)")
    return _within(int(text), text[:40])


def sha256_file(path, *, max_bytes: int) -> str:
    """The SHA-256 (hex) of the regular file at path, read in blocks: `open_regular`'s
    OSError for a file that is not regular or larger than max_bytes."""
    with open_regular(path, "rb", max_bytes=max_bytes) as f:
        return hashlib.file_digest(f, "sha256").hexdigest()
