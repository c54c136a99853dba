"""What made a render, and whether a render here can give the same bytes: a reference
set's stamp.

Order of calls: `render_stamp(variant=..., tracer=...)` -> the stamp of this machine and
software (a dict, written into a reference set); `identity(stamp)` -> the parts of it that
decide a render's bytes; `differences(recorded, here)` -> what differs between two stamps
(names and both values), empty when byte identity can be asked for; `tolerance_mode(...)`
-> "exact" or "statistical", what `lab.regress` compares re-rendered images by.

What decides the bytes (measured: benchmarks/reproducibility.py): Mitsuba traces in
float32 with kernels that Dr.Jit's LLVM backend compiles for the CPU at hand (its name,
its features, the vector width), so the LLVM variants' images depend on that target and
on the libLLVM, Mitsuba and Dr.Jit versions; the scalar variants run code compiled into
the wheel (the Mitsuba version and the architecture); the diffraction, the sensor model
and the reference tracer are float64 numpy and scipy, whose SIMD dispatch picks kernels
for the CPU too. The CPU's model name, the Python build and the project's own version
are recorded but do not decide: a change of the project's code is what a regression test
is for. It measures nothing and renders nothing.
"""
from __future__ import annotations

import platform

import numpy as np

from scenes.render import software_versions
from scenes.render_backend import jit_target

#: Versions that decide a render's bytes (software_versions' keys).
DECIDING_VERSIONS = ("numpy", "scipy", "mitsuba", "drjit")
MODES = ("exact", "statistical")


def _cpu_model() -> str | None:
    """The CPU's model name from /proc/cpuinfo (Linux), else platform.processor()."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _numpy_simd() -> dict:
    """numpy's SIMD baseline and the extensions its dispatch found on this CPU."""
    simd = np.show_config(mode="dicts").get("SIMD Extensions", {})
    return {"baseline": list(simd.get("baseline", [])), "found": list(simd.get("found", []))}


def render_stamp(*, variant: str, tracer: str) -> dict:
    """The stamp of renders made here with Mitsuba variant `variant` ("numpy-float64" for
    the reference tracer) and `tracer` (module docstring): machine, JIT target (None
    without libLLVM), numpy's SIMD, software versions."""
    return {"variant": variant, "tracer": tracer,
            "machine": {"architecture": platform.machine(), "system": platform.system(),
                        "cpu_model": _cpu_model()},
            "jit_target": jit_target() if variant.startswith("llvm") else None,
            "numpy_simd": _numpy_simd(), "versions": software_versions()}


def identity(stamp: dict) -> dict:
    """{name: value} of what decides a render's bytes (module docstring), flat."""
    out = {"variant": stamp.get("variant"), "tracer": stamp.get("tracer"),
           "architecture": (stamp.get("machine") or {}).get("architecture"),
           "numpy_simd": stamp.get("numpy_simd")}
    versions = stamp.get("versions") or {}
    out.update({f"{k} version": versions.get(k) for k in DECIDING_VERSIONS})
    jit = stamp.get("jit_target")
    if str(stamp.get("variant", "")).startswith("llvm"):
        jit = jit or {}
        out.update({"JIT target cpu": jit.get("cpu"), "JIT target features": jit.get("features"),
                    "JIT vector width": jit.get("vector_width"),
                    "libLLVM version": jit.get("llvm_version")})
    return out


def differences(recorded: dict, here: dict) -> list[str]:
    """What differs between two stamps' identities, one line each ("JIT target cpu:
    skylake-avx512 there, znver2 here"); empty: the same bytes can be asked for."""
    a, b = identity(recorded), identity(here)
    out = []
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            out.append(f"{key}: {_short(a.get(key))} there, {_short(b.get(key))} here")
    return out


def _short(value) -> str:
    """A stamp value in a few words (a feature list by its count and extremes)."""
    if isinstance(value, list) and len(value) > 6:
        return f"{len(value)} features ({', '.join(value[:3])}, ...)"
    return str(value)


def tolerance_mode(recorded: dict, here: dict) -> str:
    """"exact" when nothing that decides the bytes differs, else "statistical"."""
    return MODES[0] if not differences(recorded, here) else MODES[1]
