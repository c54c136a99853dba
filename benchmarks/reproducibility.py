"""What a render reproduces: across processes, Mitsuba variants and tracers, and the noise.

Run: .venv/bin/python benchmarks/reproducibility.py [--set tests/data/reference/renders]
     [--images N] [--sets-dir sets]
Prints figures; asserts nothing. On the first N images of a reference set (default: the
lab's own two renders), each rendered again from its sidecar (`lab.rerender`, the same
seed, rays and exposure) in child processes:
1. the same seed in two child processes: the .daq bytes equal?
2. against the stored render (made by llvm_ad_mono here), each other way of rendering:
   Mitsuba's scalar_rgb variant (BCAM_LAB_VARIANT) and the float64 reference tracer (the
   same rays, numpy instead of Mitsuba): the rays' landing points (largest and RMS
   difference, rays that fall in another pixel), the pixels that differ, the counts, the
   spot's move (um and seed-to-seed sigmas);
3. the noise draws: pixels changed by a change of 1e-5 of all the light of a spot with
   faint wings (160 x 120), numpy's Poisson sampler with one stream for shot and read
   noise (the lab's before) against the lab's (inversion, two streams), over 20 seeds;
4. with --sets-dir: each reference set's images, size on disk and the time it took.
A machine with other vector instructions (AVX-512) was measured before this benchmark
existed: 10 of 16384 rays moved into another pixel (tests/test_render_regression.py); a
GPU variant or another Mitsuba version was not available here.
"""
import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from scenes.sensor_model import expose  # noqa: E402
from virtual_bench.core.bench import default_bench  # noqa: E402
from virtual_bench.core.images import read_image  # noqa: E402
from virtual_bench.lab.measure import spot_of  # noqa: E402
from virtual_bench.lab.reference_sets import load_reference  # noqa: E402
from virtual_bench.lab.rerender import image_arguments, rerender  # noqa: E402

from _args import OneLineParser, refuse  # noqa: E402


def child(set_dir: str, names: list[str], tracer: str | None, out: str) -> None:
    """In a child process: render each image again, save its pixels and its first
    source's landing points and flux (npz)."""
    ref = load_reference(set_dir)
    cache, data = {}, {}
    for name in names:
        img, side, R = rerender(ref, name, cache, tracer=tracer)
        args = image_arguments(ref, side)
        o, r, ids = args["pose"]
        hole = R.hole(o, r, ids[0], shift_global_mm=args["options"]["shift_global_mm"])
        t = R.trace(hole, n_rays=side["n_rays"], seed=side["seed"])
        data[name + ":pixels"] = img.pixels
        data[name + ":xy"] = np.where(t["ok"][:, None], t["image_um"], np.nan)
        data[name + ":variant"] = np.array(R.variant)
    np.savez(out, **data)


def run_child(set_dir, names, tracer, out, variant=None) -> dict:
    env = dict(os.environ)
    if variant:
        env["BCAM_LAB_VARIANT"] = variant
    cmd = [sys.executable, __file__, "--child", out, "--set", set_dir, "--names", ",".join(names)]
    if tracer:
        cmd += ["--tracer", tracer]
    subprocess.run(cmd, check=True, env=env, cwd=ROOT)
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def compare(ref, names, base: dict, other: dict, label: str) -> None:
    print(f"\n{label} ({other[names[0] + ':variant']}) against llvm ({base[names[0] + ':variant']})")
    print(f"{'image':<22} {'rays':>6} {'max dxy um':>10} {'rms um':>8} {'other px':>8} "
          f"{'pixels':>7} {'counts':>7} {'spot um (x, y)':>18} {'sigma':>14}")
    thr = ref.data["settings"]["threshold"]
    for name in names:
        a, b = base[name + ":xy"], other[name + ":xy"]
        both = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
        d = a[both] - b[both]
        pitch = _image(base[name + ":pixels"], ref, name).pitch_um
        cross = int(np.sum(np.any(np.floor(a[both] / pitch) != np.floor(b[both] / pitch), axis=1)))
        pa, pb = base[name + ":pixels"][1:].astype(int), other[name + ":pixels"][1:].astype(int)
        sa = spot_of(_image(base[name + ":pixels"], ref, name), threshold=thr)
        sb = spot_of(_image(other[name + ":pixels"], ref, name), threshold=thr)
        move = np.array([sb["x_um"] - sa["x_um"], sb["y_um"] - sa["y_um"]])
        sig = move / np.array(ref.images[name]["spread_um"])
        print(f"{name:<22} {int(both.sum()):>6} {np.abs(d).max():>10.4f} {d.std():>8.4f} "
              f"{cross:>8} {np.count_nonzero(pa != pb):>7} {int((pb - pa).sum()):>+7} "
              f"{move[0]:>+8.4f} {move[1]:>+8.4f} {sig[0]:>+6.2f} {sig[1]:>+6.2f}")


def _image(pixels, ref, name):
    """The stored image of `name` with other pixels (its bounds and pitch kept)."""
    stored = read_image(os.path.join(ref.folder, ref.images[name]["file"]))
    stored.pixels = pixels
    return stored


def noise_draws() -> None:
    """Step 3 of the module docstring."""
    exp = default_bench()["exposure"]
    jj, ii = np.indices((120, 160))
    r2 = (ii - 80) ** 2 + (jj - 60) ** 2
    e = np.exp(-r2 / 200.0) + 1e-4 / (1 + r2 / 100.0)

    def old(x, seed):
        rng = np.random.default_rng(seed)
        shot = rng.poisson(x * 150000.0).astype(float)
        read = rng.normal(0, exp["read_noise_electrons"], x.shape)
        return np.clip(np.rint(25 + (np.minimum(shot, 3e5) + read) / 1000), 0, 255)

    def new(x, seed):
        return expose(x, exp, rng=np.random.default_rng(seed), scale=150000.0)[0]

    f = e * (1 + 1e-5)
    for label, fn in (("numpy Poisson, one stream (before)", old),
                      ("inversion, two streams (now)", new)):
        n = [int(np.count_nonzero(fn(e, s) != fn(f, s))) for s in range(20)]
        print(f"  {label:<36} pixels changed by 1e-5 of the light: median {np.median(n):.0f}, "
              f"max {max(n)} of {e.size} (20 seeds)")


def sets_table(sets_dir: str) -> None:
    print(f"\nreference sets in {sets_dir}")
    for name in sorted(os.listdir(sets_dir)):
        path = os.path.join(sets_dir, name, "reference.json")
        if not os.path.exists(path):
            continue
        d = json.load(open(path))
        size = sum(os.path.getsize(os.path.join(dp, f)) for dp, _, fs in
                   os.walk(os.path.join(sets_dir, name)) for f in fs)
        print(f"  {name:<10} {len(d['images']):>3} images, {size / 2**20:6.1f} MiB, made in "
              f"{d.get('made_in_s', float('nan')):.0f} s ({len(d['settings']['spread_seeds'])} "
              f"spread seeds; {d['stamp']['machine']['cpu_model']})")


def main() -> None:
    p = OneLineParser(prog="reproducibility.py")
    p.add_argument("--set", default=os.path.join(ROOT, "tests", "data", "reference", "renders"))
    p.add_argument("--images", type=int, default=2)
    p.add_argument("--sets-dir")
    p.add_argument("--child")
    p.add_argument("--names")
    p.add_argument("--tracer")
    a = p.parse_args()
    if a.child:
        return child(a.set, a.names.split(","), a.tracer, a.child)
    try:
        ref = load_reference(a.set)
    except ValueError as e:  # ReferenceError: names the folder and what was expected
        refuse("reproducibility.py", f"--set {e}")
    if not 1 <= a.images <= 1000:
        refuse("reproducibility.py", f"--images {a.images}: expected 1 to 1000")
    names = list(ref.images)[:a.images]
    tmp = os.path.join("/tmp", f"bcam-lab-repro-{os.getpid()}")
    os.makedirs(tmp, exist_ok=True)
    first = run_child(a.set, names, None, os.path.join(tmp, "a.npz"))
    second = run_child(a.set, names, None, os.path.join(tmp, "b.npz"))
    same = all(np.array_equal(first[n + ":pixels"], second[n + ":pixels"]) for n in names)
    print(f"set {a.set}, images {', '.join(names)}")
    print(f"1. the same seed in two processes: {'the same bytes' if same else 'DIFFERENT'}")
    print("2. other ways of rendering the same rays (same seed, same exposure):")
    compare(ref, names, first, run_child(a.set, names, None, os.path.join(tmp, "s.npz"),
                                          variant="scalar_rgb"), "Mitsuba scalar_rgb")
    compare(ref, names, first, run_child(a.set, names, "reference", os.path.join(tmp, "r.npz")),
            "float64 reference tracer")
    print("\n3. the sensor model's noise draws")
    noise_draws()
    if a.sets_dir:
        sets_table(a.sets_dir)


if __name__ == "__main__":
    main()
