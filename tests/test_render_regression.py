"""The lab's own regression test against stored renders: the reference set
tests/data/reference/renders (two single renders, `lab.reference_sets`), through the same
machinery as `bcam-lab regress`. Regenerate it when a deliberate change of the renderer
moves the spots (and say why in the commit):

    rm -r tests/data/reference/renders
    .venv/bin/bcam-lab reference-sets --out tests/data/reference --sets renders

The same seed gives the same bytes on the machine that rendered the set; on a CPU with
other vector instructions a few rays that land within ~1e-6 of a pixel border fall in the
neighbouring pixel (10 of 16384 between an AVX-512 and an AVX2 machine), and the set's
stamp then makes the render checks statistical (`lab.rerender`)."""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from virtual_bench.core.images import daq_bytes, read_image
from virtual_bench.core.spots import find_spots
from virtual_bench.lab.reference_sets import load_reference
from virtual_bench.lab.regress import regress, text_report

SET = os.path.join(os.path.dirname(__file__), "data", "reference", "renders")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_the_stored_images_are_what_the_set_says():
    """Without Mitsuba: every stored image analyses as the set expects (regress), its
    expected spot is the field's analysis of it (core.spots directly), and that spot lies
    within 4 seed-to-seed sigma of the light's true centroid (the float64 tracer)."""
    ref = load_reference(SET)
    reg = regress(ref)
    assert reg.passed, text_report(reg)
    assert {c.kind for c in reg.checks} == {"file", "spot"} and len(reg.checks) == 4
    for name, e in ref.images.items():
        s = find_spots(read_image(os.path.join(SET, e["file"])), ref.data["settings"]["threshold"]
                       ).spots[0]
        assert (s.x_um, s.y_um) == (e["spot"]["x_um"], e["spot"]["y_um"])
        off = (np.array([s.x_um, s.y_um]) - e["truth_um"]) / np.array(e["spread_um"])
        assert np.all(np.abs(off) < 4), (name, off)


def test_renders_reproduce_the_stored_images(mitsuba_variant):
    """Rendered again from their sidecars: the same bytes where the set's stamp matches
    this machine's, else within the statistics of rays moved across pixel borders."""
    from virtual_bench.lab.rerender import render_checks
    reg = regress(load_reference(SET), render_checks=render_checks)
    assert reg.passed, text_report(reg)
    renders = [c for c in reg.checks if c.kind == "render"]
    assert len(renders) == 2
    if renders[0].values["mode"] == "exact":
        assert all(c.detail == "the same bytes" for c in renders)


@pytest.mark.slow
def test_a_render_that_does_not_reproduce_is_named(tmp_path, mitsuba_variant):
    """The sidecar's seed changed: the render made again has other rays and noise; both
    modes name it (the statistical one by its pixels)."""
    from virtual_bench.lab.rerender import render_checks
    folder = tmp_path / "renders"
    shutil.copytree(SET, folder)
    side = folder / "images" / "default_o090_far_s7.json"
    d = json.loads(side.read_text())
    d["seed"] += 1
    side.write_text(json.dumps(d))
    for elsewhere in (False, True):
        if elsewhere:
            ref_path = folder / "reference.json"
            r = json.loads(ref_path.read_text())
            r["stamp"]["variant"] = "scalar_rgb"  # rendered elsewhere: statistical
            ref_path.write_text(json.dumps(r))
        reg = regress(load_reference(str(folder)), render_checks=render_checks)
        moved = [c.name for c in reg.findings if c.kind == "render"]
        assert moved == ["default_o090_far_s7"], text_report(reg)


@pytest.mark.slow
def test_the_same_seed_gives_the_same_bytes_in_another_process(mitsuba_variant):
    """One stored image rendered again in a child process and here: identical bytes."""
    from virtual_bench.lab.rerender import rerender
    code = ("import sys; from virtual_bench.lab.reference_sets import load_reference; "
            "from virtual_bench.lab.rerender import rerender; "
            "from virtual_bench.core.images import daq_bytes; "
            f"img = rerender(load_reference({SET!r}), 'ideal_o000_near_s5', {{}})[0]; "
            "sys.stdout.buffer.write(daq_bytes(img))")
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, cwd=ROOT,
                           timeout=300, check=True)
    here = daq_bytes(rerender(load_reference(SET), "ideal_o000_near_s5", {})[0])
    assert len(child.stdout) == len(here) and child.stdout == here


@pytest.mark.slow
def test_another_variant_reproduces_the_renders_statistically(mitsuba_variant):
    """Mitsuba's scalar_rgb variant (another float32 code path) renders the set again: the
    stamp differs, the renders are compared by statistics and pass (measured: 14-23
    pixels differ, benchmarks/reproducibility.py)."""
    env = dict(os.environ, BCAM_LAB_VARIANT="scalar_rgb")
    out = subprocess.run([sys.executable, "-m", "virtual_bench.lab.cli", "regress", SET,
                          "--render", "--json"], capture_output=True, text=True, cwd=ROOT,
                         env=env, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    js = json.loads(out.stdout)
    assert any("variant: llvm_ad_mono there, scalar_rgb here" in n for n in js["notes"])
    renders = [c for c in js["all"] if c["kind"] == "render"]
    assert all(c["mode"] == "statistical" and 0 < c["pixels_changed"] <= c["pixels_allowed"]
               for c in renders), renders
