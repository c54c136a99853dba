"""Opening the files a user names for reading: regular files only, found out before a read
can block.

Order of calls: `open_regular(path, mode, encoding=...)` where `open(path, mode, ...)`
would be, for a file a user names (a database, an image, a bench, a manifest). A FIFO
opened by `open()` waits for a writer, a character device (/dev/zero) never ends, and a
folder fails only at the read: `open_regular` opens without blocking, checks the file's
kind on the open descriptor (no race with a rename), and raises `NotRegularFile` (an
OSError whose strerror says what was found) before any byte is read, so the callers'
`except OSError` paths name it. It reads nothing itself and limits no size.
"""
from __future__ import annotations

import errno
import os
import stat

#: What a non-regular file was, by its stat kind (the message's words)
_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


class NotRegularFile(OSError):
    """A path to read that is not a regular file (its strerror says what it is; str()
    gives the strerror alone, since the callers' messages name the path)."""

    def __str__(self) -> str:
        return str(self.strerror)


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def open_regular(path, mode: str = "rb", *, encoding: str | None = None,
                 errors: str | None = None):
    """The file at path opened for reading as `open(path, mode, encoding=..., errors=...)`
    does, if it is a regular file (symbolic links followed); NotRegularFile (errno EINVAL,
    strerror "expected a regular file, found a FIFO (named pipe)" etc.) otherwise, and
    the OSError of `os.open` for a missing or unreadable path. Reading modes only."""
    if any(c in mode for c in "wax+"):
        raise ValueError(f"open_regular mode {mode!r}: expected a reading mode ('r' or 'rb')")
    fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFile(errno.EINVAL,
                                 f"expected a regular file, found {_kind(st.st_mode)}",
                                 os.fspath(path))
        os.set_blocking(fd, True)
        return os.fdopen(fd, mode, encoding=encoding, errors=errors)
    except BaseException:
        os.close(fd)
        raise
