#!/usr/bin/env bash
# Set up the lab on a fresh Debian machine, as root or as a user; safe to run again.
#  1. libLLVM 19 for Mitsuba's LLVM variants: installed with apt-get when we are root (or
#     have password-less sudo), otherwise only detected; without it the forward tracer falls
#     back to Mitsuba's scalar_rgb variant (one ray at a time, about 30 times slower) and
#     says so; the backward tracer (--tracer mitsuba-ccd) then refuses, with the reason.
#  2. A virtual environment in .venv with the project installed (editable) and its extras,
#     at the versions of constraints.txt (those the stored renders were made with).
#  3. A check of which Mitsuba variant runs here.
# Usage: scripts/setup.sh [--no-render]   (--no-render: skip Mitsuba and libLLVM)
set -euo pipefail
cd "$(dirname "$0")/.."
render=1
[ "${1:-}" = "--no-render" ] && render=0
say() { echo "setup: $*"; }

have_llvm19() { ls /usr/lib/*-linux-gnu/libLLVM*.so.19* /usr/lib/*-linux-gnu/libLLVM-19.so >/dev/null 2>&1; }
as_root() {
  if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then sudo -n "$@"; else return 1; fi
}

if [ "$render" = 1 ]; then
  if have_llvm19; then
    say "libLLVM 19 found: $(ls /usr/lib/*-linux-gnu/libLLVM*19* | head -n 1)"
  elif command -v apt-get >/dev/null && as_root true; then
    say "installing Debian's libllvm19 (apt-get) for Mitsuba's LLVM variants"
    as_root apt-get update -qq >/dev/null || say "apt-get update failed; trying the install anyway"
    if as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null; then
      say "installed libllvm19"
    else
      say "could not install libllvm19: Mitsuba will render with its scalar variant (slow)"
    fi
  else
    say "libLLVM 19 not found and no root to install it: ask for 'apt-get install libllvm19';"
    say "until then Mitsuba renders with its scalar variant (about 30 times slower)"
  fi
fi

py=""
for c in python3.13 python3.12 python3.11 python3; do
  if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then py=$c; break; fi
done
[ -n "$py" ] || { say "error: Python >= 3.11 is needed (Debian: apt-get install python3)"; exit 1; }
if [ ! -x .venv/bin/python ]; then
  if ! "$py" -m venv .venv 2>/dev/null; then
    rm -rf .venv
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null \
      && "$py" -m venv .venv \
      || { say "error: cannot create a virtual environment (Debian: apt-get install python3-venv)"; exit 1; }
  fi
  say "created .venv with $("$py" --version)"
fi
extras="test"
[ "$render" = 1 ] && extras="render,test"
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e ".[$extras]"
say "installed bcam-lab[$extras] into .venv"
if [ "$render" = 1 ]; then
  .venv/bin/python -m scenes.render_backend | sed 's/^/setup: /' || true
fi
