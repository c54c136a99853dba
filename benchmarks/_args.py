"""What the benchmark scripts share of bcam-lab's input rules: argparse's errors and a
bad --out in one line on stderr (exit 2) before any work, and --from files whose numbers
are all finite. Not a lab module: the scripts import it from their own folder."""
from __future__ import annotations

import argparse
import math
import os
import sys


def refuse(prog: str, line: str) -> None:
    """One line on stderr, exit 2 (bad input), as bcam-lab ends."""
    text = " ".join(str(line).split())
    print(f"{prog}: error: {text.encode('unicode_escape').decode('ascii')[:1000]}",
          file=sys.stderr)
    sys.exit(2)


class OneLineParser(argparse.ArgumentParser):
    """argparse, whose errors are one line (no usage), and '--OPTION=--' refused (argparse
    gives the option an empty list)."""

    def error(self, message):
        refuse(self.prog, message)

    def parse_known_args(self, args=None, namespace=None):
        for arg in (sys.argv[1:] if args is None else args):
            if isinstance(arg, str) and arg.startswith("--") and arg.endswith("=--"):
                refuse(self.prog, f"{arg}: '--' is not a value of {arg[:-3]}")
        return super().parse_known_args(args, namespace)


def check_out(prog: str, out: str) -> None:
    """--out: a folder that exists or can be made here (its nearest existing ancestor a
    writable folder), checked before the run, so that no result is lost at its end."""
    if os.path.exists(out) and not os.path.isdir(out):
        refuse(prog, f"--out {out}: not a folder (results.json goes into it)")
    parent = os.path.abspath(out)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        refuse(prog, f"--out {out}: {parent} is not a writable folder")


def all_finite(value) -> bool:
    """Whether every number in a JSON value (nested lists and dicts) is finite."""
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(all_finite(v) for v in value)
    if isinstance(value, float):
        return math.isfinite(value)
    return value is not None
