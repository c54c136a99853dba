"""Values for Tcl commands sent to the LWDAQ System Server: validated, then braced.

Order of calls: `tcl_word(value, kind, field)` -> the value as one Tcl word (in braces),
or `ConfigValueError` naming the field and what was expected. Nothing from a user reaches
a command any other way: a value must match its kind's pattern (no braces, brackets,
dollars, backslashes, semicolons, quotes, newlines or spaces where a kind forbids them),
so no configuration value can end the word and start a command.
"""
from __future__ import annotations

import re

PATTERNS = {
    "int": r"-?\d{1,9}",
    "float": r"-?\d{1,9}(\.\d{1,9})?([eE][-+]?\d{1,3})?",
    "ip": r"\d{1,3}(\.\d{1,3}){3}(:\d{1,5})?",  # IPv4, optionally :port
    "name": r"[A-Za-z_][A-Za-z0-9_]{0,63}",
    "ints": r"-?\d{1,9}( -?\d{1,9}){0,31}",  # a space-separated list of integers
    "path": r"[A-Za-z0-9_./-]{1,200}",
    # the field's 't [symbol] [N [>|<]] [max eccentricity]' (core.thresholds)
    "threshold": r"-?\d{1,6}(\.\d{1,6})?( ?[*%#$&@])?( \d{1,6}( [<>])?)?( \d{1,3}(\.\d{1,6})?)?",
}


class ConfigValueError(ValueError):
    """A value that cannot be sent to the server safely or sensibly."""


def tcl_word(value, kind: str, field: str) -> str:
    """value as one braced Tcl word, after checking it against PATTERNS[kind]."""
    if kind not in PATTERNS:
        raise ValueError(f"unknown kind {kind!r}: expected one of {', '.join(PATTERNS)}")
    text = str(value)
    if not re.fullmatch(PATTERNS[kind], text):
        raise ConfigValueError(f"{field} = {text!r}: expected {kind} (pattern "
                               f"{PATTERNS[kind]}); refused, nothing was sent")
    if kind == "ip":
        addr, _, port = text.partition(":")
        if not all(0 <= int(p) <= 255 for p in addr.split(".")) or \
                (port and not 1 <= int(port) <= 65535):
            raise ConfigValueError(f"{field} = {text!r}: not an IPv4 address (with an "
                                   "optional :port, 1-65535)")
    if kind == "path" and (".." in text.split("/")):
        raise ConfigValueError(f"{field} = {text!r}: '..' is not allowed in a path")
    return "{" + text + "}"
