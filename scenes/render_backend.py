"""Which Mitsuba variant this machine can run: libLLVM >= 19 for the LLVM variants, else scalar.

Order of calls: `find_libllvm()` -> path or None; `probe_variant(name)` runs the variant in
a child process (a wrong libLLVM aborts the process, so it is never tried in-process);
`choose_variant()` picks the first that works and says why, which the set-up script prints
(`python -m scenes.render_backend`); `jit_target()` says what CPU the LLVM variants'
kernels are compiled for (a reference set's stamp: Dr.Jit compiles for the CPU at hand, so
the same seed gives the same bytes only on a machine whose target is the same). It does
not import Mitsuba itself.
"""
from __future__ import annotations

import ctypes
import glob
import os
import re
import subprocess
import sys

MIN_LLVM = 19


class RenderBackendError(RuntimeError):
    """No Mitsuba variant that the lab's tracers can use; the message says why."""
PREFERRED = ("llvm_ad_mono", "scalar_rgb")  # the PyPI wheels ship no scalar_mono
_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib")


def find_libllvm() -> str | None:
    """Path of a libLLVM shared library of version >= 19, or None.

    DRJIT_LIBLLVM_PATH wins when it names an existing file."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env and os.path.isfile(env):
        return env
    found = []
    for d in _LIB_DIRS:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")):
            m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
            if m and int(m.group(1)) >= MIN_LLVM:
                found.append((int(m.group(1)), path))
    return max(found)[1] if found else None


def jit_target(lib: str | None = None) -> dict | None:
    """What Dr.Jit's LLVM backend compiles for here, asked of libLLVM (lib, default
    `find_libllvm()`) as Dr.Jit asks it when it starts: {"libllvm": path, "llvm_version":
    "19.1.7", "cpu": LLVMGetHostCPUName, "features": the enabled LLVMGetHostCPUFeatures
    (sorted), "vector_width": Dr.Jit's rule, 16 lanes with +avx512vl, 8 with +avx, 4 with
    +sse4.2}. None without libLLVM. It loads the library but starts no Dr.Jit; a CPU
    mitsuba's scalar variants were compiled for is not named here (fixed by the wheel)."""
    lib = lib or find_libllvm()
    if lib is None:
        return None
    try:
        llvm = ctypes.CDLL(lib)
    except OSError:
        return None
    for name in ("LLVMGetHostCPUName", "LLVMGetHostCPUFeatures"):
        getattr(llvm, name).restype = ctypes.c_void_p
    out = {"libllvm": lib}
    for key, name in (("cpu", "LLVMGetHostCPUName"), ("features", "LLVMGetHostCPUFeatures")):
        p = getattr(llvm, name)()
        out[key] = ctypes.string_at(p).decode() if p else ""
        if p:
            llvm.LLVMDisposeMessage(ctypes.c_void_p(p))
    feats = sorted(f[1:] for f in out["features"].split(",") if f.startswith("+"))
    out["features"] = feats
    out["vector_width"] = 16 if "avx512vl" in feats else 8 if "avx" in feats \
        else 4 if "sse4.2" in feats else 1
    try:
        v = [ctypes.c_uint() for _ in range(3)]
        llvm.LLVMGetVersion(*(ctypes.byref(x) for x in v))
        out["llvm_version"] = ".".join(str(x.value) for x in v)
    except AttributeError:  # LLVM before 16 has no LLVMGetVersion
        out["llvm_version"] = None
    return out


def probe_variant(variant: str, *, timeout_s: float = 120.0) -> tuple[bool, str]:
    """Run `variant` in a child process (set it, evaluate one kernel). (ok, message)."""
    code = ("import mitsuba as mi, drjit as dr; mi.set_variant(%r); "
            "import numpy as np; x = dr.arange(mi.Float, 8); "
            "print(float(np.asarray(dr.sum(x)).ravel()[0]))" % variant)
    env = dict(os.environ)
    lib = find_libllvm()
    if lib and variant.startswith("llvm"):
        env["DRJIT_LIBLLVM_PATH"] = lib
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        return False, f"{variant}: timed out after {timeout_s:.0f} s"
    if out.returncode == 0 and out.stdout.strip() == "28.0":
        return True, f"{variant}: works"
    tail = (out.stderr or out.stdout).strip().splitlines()[-1:] or ["no output"]
    return False, f"{variant}: fails (exit {out.returncode}): {tail[0][:200]}"


def choose_variant(preferred=PREFERRED) -> tuple[str | None, list[str]]:
    """The first working variant of `preferred` and the messages of every probe."""
    msgs = []
    lib = find_libllvm()
    msgs.append(f"libLLVM >= {MIN_LLVM}: {lib}" if lib else
                f"libLLVM >= {MIN_LLVM}: not found (Debian: apt-get install libllvm19); "
                "Mitsuba's LLVM variants are unavailable")
    for v in preferred:
        if v.startswith("llvm") and not lib:
            msgs.append(f"{v}: skipped, no libLLVM >= {MIN_LLVM}")
            continue
        ok, msg = probe_variant(v)
        msgs.append(msg)
        if ok:
            if not v.startswith("llvm"):
                msgs.append(f"falling back to {v}: the forward tracer renders one ray at a "
                            "time (about 30 times slower); the backward tracer refuses")
            return v, msgs
    return None, msgs


def main() -> int:
    try:
        import mitsuba  # noqa: F401  (only to tell whether it is installed)
    except ImportError:
        print("render backend: Mitsuba is not installed (pip install '.[render]')")
        return 1
    variant, msgs = choose_variant()
    for m in msgs:
        print("render backend: " + m)
    print(f"render backend: using {variant}" if variant else "render backend: no variant works")
    return 0 if variant else 1


if __name__ == "__main__":
    sys.exit(main())
