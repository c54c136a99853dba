"""How a command ends: its exit code and, on an error, one line on stderr.

Order of calls: `bcam-lab`'s `main` runs a command inside `guarded()` (numpy's floating
point warnings silenced, every other warning one named line on stderr, and whatever a
library writes on the process's standard output, such as LAPACK's DLASCL message, sent to
stderr, so that stdout holds nothing but the result), and turns any exception into
`(exit code, line)` with `outcome(exception)`.

The exit codes (EXIT), documented in the README:
- 0: done;
- 1 (FAULT): a runtime or hardware fault: the camera's server, a full disk, a folder that
  became unwritable, an operator's abort, no memory, the render extra not installed (a
  rendering command names the missing module and the install command), and a bug (an "internal error",
  named as one; BCAM_LAB_DEBUG=1 shows its traceback instead); and `regress` whose set
  moved (its result, on stdout, says what: no error line);
- 2 (USAGE): bad input: a flag, a file, a URL, an --out the command may not write into;
  refused with the file, the field and what was expected;
- 3 (FAIL): `calibrate --strict` whose verdict FAILs;
- 130: interrupted (Ctrl-C); what was written is kept, and the line gives the command
  that goes on (the same one with `--resume`) where the command has one.
It decides nothing about the commands themselves (see `lab.cli`).
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import sys
import warnings

import numpy as np

EXIT = {"ok": 0, "fault": 1, "usage": 2, "fail": 3, "interrupted": 130}
RENDER_MODULES = {"mitsuba", "drjit"}  # the render extra's (pyproject.toml)
PREFIX = "bcam-lab"


class UsageError(Exception):
    """Bad input from the user: one line, exit code 2."""


class Fault(Exception):
    """A runtime or hardware fault: one line, exit code 1."""


#: The longest error line (characters): a 100 kB flag value is named, not echoed whole.
MAX_LINE = 1000


def one_line(text: str) -> str:
    """text with its line breaks turned into spaces, any other character that does not
    print (an escape sequence a user pasted) written as Python escapes it, and cut to
    MAX_LINE characters."""
    flat = " ".join(str(text).replace("\r", " ").split("\n")).strip()
    flat = "".join(c if c.isprintable() else repr(c)[1:-1] for c in flat)
    cut = " ... (cut short)"
    return flat if len(flat) <= MAX_LINE else flat[:MAX_LINE - len(cut)] + cut


def _os_line(e: OSError) -> str:
    where = e.filename if e.filename is not None else ""
    what = e.strerror or str(e)
    if e.errno == errno.ENOSPC:
        what = "no space left on device (free some and go on with --resume)"
    elif e.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        what = f"{what} (read-only or not writable)"
    return f"{where}: {what}" if where else what


def _fault_classes() -> tuple[type, ...]:
    """The runtime faults of the hardware (imported lazily: the CLI's start-up time)."""
    out: list[type] = []
    for module, name in (("hardware.lwdaq", "LWDAQError"), ("hardware.adapter", "OperatorAbort")):
        mod = sys.modules.get(module)
        if mod is not None:
            out.append(getattr(mod, name))
    return tuple(out)


def outcome(e: BaseException) -> tuple[int, str | None]:
    """(exit code, the line for stderr or None) of an exception that ended a command."""
    if isinstance(e, SystemExit):  # argparse's --help
        return (e.code if isinstance(e.code, int) else 0), None
    if isinstance(e, KeyboardInterrupt):
        return EXIT["interrupted"], "interrupted; what was written is kept (go on with --resume)"
    if isinstance(e, Fault) or isinstance(e, _fault_classes()):
        return EXIT["fault"], one_line(e)
    if isinstance(e, UsageError):
        return EXIT["usage"], one_line(e)
    session_error = getattr(sys.modules.get("virtual_bench.lab.session"), "SessionError", ())
    if isinstance(e, (ValueError, LookupError)) or (session_error and isinstance(e, session_error)):
        return EXIT["usage"], one_line(e)
    if isinstance(e, ModuleNotFoundError) and (e.name or "").split(".")[0] in RENDER_MODULES:
        return EXIT["fault"], (f"this command renders, and the render extra is missing (no "
                               f"Python module {e.name!r}): pip install 'bcam-lab[render]', "
                               "or run scripts/setup.sh")
    if type(e).__name__ == "KilledWorker" and type(e).__module__.startswith("distributed"):
        return EXIT["fault"], ("a Dask worker died while it ran the command's tasks (out of "
                               "memory?): " + one_line(e)[:200])
    if isinstance(e, MemoryError):
        return EXIT["fault"], "out of memory (the input asks for more than this machine has)"
    if isinstance(e, OSError):
        return EXIT["fault"], one_line(_os_line(e))
    if isinstance(e, RecursionError):
        return EXIT["fault"], "internal error: recursion too deep"
    return EXIT["fault"], one_line(f"internal error (a bug: please report it; BCAM_LAB_DEBUG=1 "
                                   f"shows its traceback): {type(e).__name__}: {e}")


def warn(lines) -> None:
    """Each of lines as one `bcam-lab: warning: ...` line on stderr."""
    for w in lines:
        print(one_line(f"{PREFIX}: warning: {w}"), file=sys.stderr)


def print_json(obj) -> None:
    """obj as one line of JSON on stdout; a non-finite number is null, never NaN."""
    from virtual_bench.core.atomic import jsonable
    print(json.dumps(jsonable(obj), allow_nan=False))


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(one_line(f"{PREFIX}: warning: {category.__name__}: {message}"), file=sys.stderr)


@contextlib.contextmanager
def guarded():
    """The command's surroundings (module docstring)."""
    swapped = _swap_stdout()
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy's: results are checked
            warnings.showwarning = _show_warning
            yield
    finally:
        _restore_stdout(swapped)


def _swap_stdout():
    """Point the process's fd 1 at stderr and Python's sys.stdout at the real stdout, when
    sys.stdout is the process's own (not under a test's capture). Returns what to undo."""
    out = sys.stdout
    try:
        real = out is sys.__stdout__ and out.fileno() == 1
    except (AttributeError, ValueError, OSError):
        real = False
    if not real:
        return None
    out.flush()
    keep = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = open(keep, "w", encoding=out.encoding, errors=out.errors, closefd=False)
    return out, keep


def _restore_stdout(swapped) -> None:
    if swapped is None:
        return
    out, keep = swapped
    try:
        sys.stdout.flush()
    finally:
        sys.stdout.close()
        os.dup2(keep, 1)
        os.close(keep)
        sys.stdout = out


def resume_hint(line: str | None, argv: list[str] | None) -> str | None:
    """The interrupted line, with the command that goes on when argv (sys.argv[1:] when
    None) is a calibrate or calibrate-block with --out: the same one with --resume."""
    import shlex
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in ("calibrate", "calibrate-block") or "--out" not in args:
        return line
    again = args if "--resume" in args else [*args, "--resume"]
    return f"interrupted; what was written is kept: go on with bcam-lab " \
           f"{' '.join(shlex.quote(a) for a in again)}"
