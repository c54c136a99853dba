"""The stamp of a render (lab.stamp, scenes.render_backend.jit_target): what decides a
render's bytes, and the tolerance mode `bcam-lab regress --render` takes from it."""
import copy
import platform

import pytest

from scenes.render_backend import find_libllvm, jit_target
from virtual_bench.lab.stamp import differences, identity, render_stamp, tolerance_mode


def _cpu_flags() -> set:
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    return set()


@pytest.mark.skipif(find_libllvm() is None or platform.machine() != "x86_64",
                    reason="needs libLLVM >= 19 on x86-64 (/proc/cpuinfo's flags)")
def test_the_jit_target_is_this_cpus():
    """libLLVM's host features against the kernel's CPU flags: the vector width Dr.Jit
    takes (16 lanes with AVX-512VL, 8 with AVX, 4 with SSE4.2)."""
    t = jit_target()
    flags = _cpu_flags()
    want = 16 if "avx512vl" in flags else 8 if "avx" in flags else 4
    assert t["vector_width"] == want
    assert ("avx2" in t["features"]) == ("avx2" in flags)
    assert int(t["llvm_version"].split(".")[0]) >= 19 and t["cpu"]


def test_stamps_decide_exact_or_statistical():
    here = render_stamp(variant="llvm_ad_mono", tracer="mitsuba")
    assert tolerance_mode(here, copy.deepcopy(here)) == "exact"
    other = copy.deepcopy(here)
    jit = here["jit_target"] or {}
    width = 4 if jit.get("vector_width") == 16 else 16  # not here's (an AVX-512 CPU has 16)
    cpu = "haswell" if jit.get("cpu") == "skylake-avx512" else "skylake-avx512"
    other["jit_target"] = dict(jit, cpu=cpu, vector_width=width)
    other["machine"]["cpu_model"] = "another CPU"
    lines = differences(other, here)
    assert tolerance_mode(other, here) == "statistical"
    assert any(line.startswith(f"JIT target cpu: {cpu} there") for line in lines)
    assert any(line.startswith(f"JIT vector width: {width} there") for line in lines)
    assert not any("cpu_model" in line for line in lines)  # recorded, not deciding
    newer = copy.deepcopy(here)
    newer["versions"]["mitsuba"] = "9.9.9"
    assert differences(newer, here) == [f"mitsuba version: 9.9.9 there, "
                                        f"{here['versions']['mitsuba']} here"]


def test_a_scalar_or_numpy_render_does_not_depend_on_the_jit():
    a = render_stamp(variant="scalar_rgb", tracer="mitsuba")
    assert a["jit_target"] is None and "JIT target cpu" not in identity(a)
    b = render_stamp(variant="numpy-float64", tracer="reference")
    assert "variant: numpy-float64 there, scalar_rgb here" in differences(b, a)
