"""Which camera a command drives: `--camera simulated | lwdaq://HOST:PORT?... | replay:DIR`.

Order of calls: `open_camera(spec, bench, seed=..., spp=...)` -> (camera adapter, kind);
`open_positioner(name, spec)` -> the positioner for a non-simulated camera ("manual": the
operator at a terminal; "standin": the stand-in server's own pose command, tests and
examples only; "none": nobody moves anything, e.g. for a replay).
"""
from __future__ import annotations

from urllib.parse import urlparse

from hardware.adapter import CameraAdapter, Positioner
from hardware.lwdaq import LWDAQCamera
from hardware.positioner import ManualPositioner
from hardware.replay import ReplayCamera
from hardware.simulated import SimulatedCamera
from hardware.standin_server import StandInNetworkPositioner

KINDS = ("simulated", "lwdaq", "replay")
POSITIONERS = ("manual", "none", "standin")


def camera_kind(spec: str) -> str:
    """The kind of a camera spec, or ValueError listing the valid forms."""
    if spec == "simulated":
        return "simulated"
    if spec.startswith("lwdaq://"):
        return "lwdaq"
    if spec.startswith("replay:"):
        return "replay"
    raise ValueError(f"--camera {spec!r}: expected simulated, lwdaq://HOST:PORT?... or "
                     "replay:DIR")


def open_camera(spec: str, bench, *, seed: int, spp: int) -> tuple[CameraAdapter, str]:
    """The camera adapter of spec (see the module docstring) and its kind."""
    kind = camera_kind(spec)
    if kind == "simulated":
        return SimulatedCamera(bench, seed=seed, spp=spp), kind
    if kind == "lwdaq":
        return LWDAQCamera.from_url(spec), kind
    return ReplayCamera(spec[len("replay:"):]), kind


def open_positioner(name: str | None, spec: str) -> Positioner | None:
    """The positioner `name` (default: manual for lwdaq, none otherwise)."""
    kind = camera_kind(spec)
    name = name or ("manual" if kind == "lwdaq" else "none")
    if name not in POSITIONERS:
        raise ValueError(f"--positioner {name!r}: expected one of {', '.join(POSITIONERS)}")
    if name == "none":
        return None
    if name == "manual":
        return ManualPositioner()
    if kind != "lwdaq":
        raise ValueError("--positioner standin: needs an lwdaq:// camera (the stand-in server)")
    u = urlparse(spec)
    return StandInNetworkPositioner(u.hostname, u.port or 1090)
