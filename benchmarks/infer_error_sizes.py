"""How the error model's inferred sizes were inferred: first-order sensitivities of the
note's published figures to each term, and the sizes that make them match.

Method (issue 16). The default bench's clean data (`lab.budget`: noise-free spots of a
perfect set-up, the true camera). For each term, --draws paired draws of the note's
repeat: the first calibration (block calibration and granite bar measured) with one draw
of the term, the repeat with another draw and the first's block positions and rotation
bias kept (its CMM numbers are the same too: the CMM, kept, adds nothing to Table 7).
The variance of (repeat - first) of the analytic method is, per constant, c_X s_X^2 at
the term's size s_X; the spot noise (the note's sensor, measured on the default bench's
images: --spot-noise-um) adds its own. The sizes that match Table 7 are then solved for:
block_range from Pz (F follows; and the near and far placements' sizes apart, from Pz
and F together), block_rotation from psi, the cage's rotation and
translation from Px, Py, tx, ty (their RMS), each after the other terms' share. Freiburg:
each setup's sources from its own figures (the 4.4 m setup's from its sagitta, the 16 m
setup's from its stations' RMS about their mean), the 4 m absolute error from the mount's
after the calibration's own share and the sources'.

Prints every sensitivity and the sizes; it changes no file. The bench's sizes are the
printed ones, rounded (core/default_bench.toml). Run: python benchmarks/infer_error_sizes.py
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import minimize_scalar

from virtual_bench.core import constants as nine
from virtual_bench.core.bench import default_bench
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.lab import budget as bg
from virtual_bench.lab.accuracy import FreiburgErrors, evaluate, mechanical_moved
from virtual_bench.lab.calibration import apparatus_spec
from virtual_bench.lab.note_figures import FREIBURG_4M, FREIBURG_16M_BY_RANGE, TABLE7_STD
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.stage_scan import stage_centres_mm
from virtual_bench.lab.uncertainty import SpotNoise

TERMS = ("spot_noise", "camera_seating", "cage_placement", "block_range", "block_rotation",
         "block_transverse")


def repeat_variance(clean, model, term: str, noise: SpotNoise, draws: int, seed: int
                    ) -> np.ndarray:
    """(9,) the variance of (repeat - first) of the analytic fit under term alone."""
    options = bg._options(model, noise, apparatus_spec(model))
    diffs = []
    for k in range(draws):
        d1, d2 = (bg.draw_term(term, clean, model, noise.sigma_um,
                               np.random.default_rng([seed, 11, TERMS.index(term), k, j]))
                  for j in (0, 1))
        first = bg.analysis_of(clean, d1, ("analytic",), options)
        kept = {"block_xy_mm": first.block_xy_mm,
                "rotation_bias_mrad": first.rotation_bias_mrad}
        again = bg.analysis_of(clean, d2, ("analytic",), options, kept)
        diffs.append(again.fits["analytic"].constants() - first.fits["analytic"].constants())
    return np.mean(np.square(diffs), axis=0)


def range_split(clean, model, noise: SpotNoise, draws: int, seed: int, *, rest: np.ndarray
                ) -> tuple[float, float]:
    """(near, far) block range sizes (mm) that meet Table 7's Pz and F together: each
    placement's variances of (repeat - first) at the bench's size, drawn alone, then the
    two squared scales solved for from Pz and F after rest (9,), the other terms' share.
    NaN where the two figures need a negative variance (no split meets both)."""
    s = model.sizes["block_range"]
    v = []
    for field in ("sigma_far_mm", "sigma_mm"):  # the other placement's size set to 0
        sizes = {**model.sizes, "block_range": {**s, field: 0.0}}
        v.append(repeat_variance(clean, ErrorModel(sizes, model.on), "block_range", noise,
                                 draws, seed))
    A = np.array([[v[0][2], v[1][2]], [v[0][5], v[1][5]]])  # [Pz, F] x [near, far]
    need = TABLE7_STD[[2, 5]] ** 2 - rest[[2, 5]]
    x = np.linalg.solve(A, need)  # the squared scales of the near and far sizes
    return tuple(float(np.sqrt(xi) * si) if xi >= 0 else float("nan")
                 for xi, si in zip(x, (s["sigma_mm"], s["sigma_far_mm"])))


def freiburg_shares(clean, model, noise: SpotNoise, draws: int, seed: int) -> dict:
    """The 4 m sagitta and absolute RMS and each 16 m station's RMS about its mean (urad),
    squared, of the calibration's own errors (every non-Freiburg term at the bench's
    sizes, superposed) and of Freiburg's sources and mount at theirs."""
    options = bg._options(model, noise, apparatus_spec(model))
    errors = FreiburgErrors.from_model(model)
    cal_terms = [t for t in bg.RANDOM if not t.startswith("freiburg") and model.is_on(t)]
    out = {"calibration": [], "freiburg_sources": [], "freiburg_mount": []}
    for k in range(draws):
        rng = np.random.default_rng([seed, 12, k])
        d = bg.superposed([bg.draw_term(t, clean, model, noise.sigma_um, rng)
                           for t in cal_terms])
        fits = bg._fits(clean, d, ("joint",), options, None)
        cam = fits["joint"].camera
        for name in out:
            src = {s: (rng.normal(0, errors.sources_sigma_mm(s), o["points"].shape)
                       if name == "freiburg_sources" else 0.0)
                   for s, o in clean.freiburg.items()}
            mount = rng.normal(0, model.size("freiburg_mount", "sigma_mm"), (3, 3)) \
                if name == "freiburg_mount" else np.zeros((3, 3))
            c = cam if name == "calibration" else _truth_camera(clean, cam)
            e4 = evaluate(c, mechanical_moved(clean.freiburg["freiburg_4m"], clean.balls_mount,
                                              src["freiburg_4m"], mount))
            e16 = evaluate(c, mechanical_moved(clean.freiburg["freiburg_16m"],
                                               clean.balls_mount, src["freiburg_16m"], mount))
            out[name].append([e4.sagitta_rms_urad ** 2, e4.absolute_rms_urad ** 2,
                              *[r ** 2 for _, r in e16.station_rms_urad]])
    ranges = [r for r, _ in e16.station_rms_urad]
    return {"ranges_m": ranges, **{k: np.mean(v, axis=0) for k, v in out.items()}}


def _truth_camera(clean, like):
    """The true camera (the clean data's truth), to isolate Freiburg's own errors."""
    from virtual_bench.core.camera import Camera
    return Camera.from_constants(clean.truth, sensor_code=like.sensor_code)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # 120 paired draws know each variance to +-13 %; 24 (the first default) to +-29 %,
    # which had put block_range's Pz at 0.89 mm where 120 draws give 0.71
    ap.add_argument("--draws", type=int, default=120)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spot-noise-um", type=float, default=0.11,
                    help="the spot noise per axis (the default bench's images: 0.06-0.12)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    bench = default_bench()
    model = bench.error_model()
    plan = acquisition_plan(bench["source_block"]["source_ids"],
                            stage_centres_mm=stage_centres_mm(bench))
    clean = bg.budget_clean(bench, model, plan, seed=a.seed)
    noise = SpotNoise(np.full((2, 2), a.spot_noise_um), np.full(2, 40.0), "stated")
    print(f"clean data: {time.perf_counter() - t0:.0f} s; draws {a.draws}, seed {a.seed}")
    print("Table 7 (analytic, repeat - first): std per term at the bench's sizes, "
          "note units")
    print(f"{'term':18s} " + " ".join(f"{n:>9s}" for n in nine.LABELS))
    var = {}
    for t in TERMS:
        var[t] = repeat_variance(clean, model, t, noise, a.draws, a.seed)
        print(f"{t:18s} " + " ".join(f"{v:9.4f}" for v in nine.printed(np.sqrt(var[t]))))
    note = TABLE7_STD
    print(f"{'note Table 7':18s} " + " ".join(f"{v:9.4f}" for v in nine.printed(note)))
    fixed = var["spot_noise"] + var["camera_seating"] + var["block_transverse"]

    def size_for(term, field, k, others=()):
        rest = fixed[k] + sum(var[o][k] for o in others)
        s = model.sizes[term][field]
        need = max(note[k] ** 2 - rest, 0.0)
        return s * np.sqrt(need / var[term][k]) if var[term][k] > 0 else float("nan")

    rng_ = size_for("block_range", "sigma_mm", 2, ("cage_placement",))
    rot = size_for("block_rotation", "sigma_mrad", 6, ("cage_placement",))
    scale = np.sqrt(np.sum(note[[0, 1, 3, 4]] ** 2 - fixed[[0, 1, 3, 4]] - var["block_range"][
        [0, 1, 3, 4]]) / np.sum(var["cage_placement"][[0, 1, 3, 4]]))
    print(f"\ninferred: block_range {rng_:.3f} mm (from Pz; F then "
          f"{np.sqrt(fixed[5] + var['block_range'][5] * (rng_ / model.sizes['block_range']['sigma_mm']) ** 2):.3f}"
          f" mm against the note's {note[5]:.3f}); block_rotation {rot:.3f} mrad (psi); "
          f"cage_placement x{scale:.2f} of its sizes (Px, Py, tx, ty): rotation "
          f"{model.sizes['cage_placement']['rotation_mrad'] * scale:.4f} mrad, translation "
          f"{model.sizes['cage_placement']['translation_mm'] * scale:.5f} mm")
    near, far = range_split(clean, model, noise, a.draws, a.seed,
                            rest=fixed + var["cage_placement"] + var["block_rotation"])
    print(f"inferred, the near and far placements apart (Pz and F together): block_range "
          f"sigma_mm {near:.3f} mm, sigma_far_mm {far:.3f} mm")
    fr = freiburg_shares(clean, model, noise, a.draws, a.seed)
    labels = ["4 m sagitta", "4 m absolute"] + [f"16 m station {r:.1f} m"
                                                for r in fr["ranges_m"]]
    print("\nFreiburg (joint), RMS urad at the bench's sizes: calibration's own, sources, mount")
    for i, lab in enumerate(labels):
        print(f"  {lab:22s} {np.sqrt(fr['calibration'][i]):7.2f} "
              f"{np.sqrt(fr['freiburg_sources'][i]):7.2f} {np.sqrt(fr['freiburg_mount'][i]):7.2f}")
    errors = FreiburgErrors.from_model(model)
    s4, s16 = errors.sources_sigma_mm("freiburg_4m"), errors.sources_sigma_mm("freiburg_16m")
    m0 = model.sizes["freiburg_mount"]["sigma_mm"]
    # the 4.4 m setup's sources from its sagitta alone (the mount does not move a sagitta)
    need4 = FREIBURG_4M["sagitta_rms_urad"] ** 2 - fr["calibration"][0] - fr["freiburg_mount"][0]
    src4 = s4 * np.sqrt(max(need4, 0) / fr["freiburg_sources"][0])
    # the 16 m setup's from its stations, the relative least squares over them
    targets = [(2 + j, v) for j, r in enumerate(fr["ranges_m"]) for rr, v in
               FREIBURG_16M_BY_RANGE.items() if abs(r - rr) < 0.3]

    def misfit(x):  # relative, each station against the note's
        return sum((np.sqrt(fr["calibration"][i] + fr["freiburg_mount"][i]
                            + fr["freiburg_sources"][i] * x ** 2) / v - 1) ** 2
                   for i, v in targets)
    src16 = s16 * minimize_scalar(misfit, bounds=(0.0, 10.0), method="bounded").x
    print(f"inferred: freiburg_sources sigma_mm {src4 * 1000:.1f} um (the 4.4 m setup: its "
          f"sagitta), sigma_16m_mm {src16 * 1000:.1f} um (the 16 m setup: the relative "
          "least squares of its stations at "
          + ", ".join(f"{fr['ranges_m'][i - 2]:.1f} m" for i, _ in targets) + ")")
    need = FREIBURG_4M["absolute_rms_urad"] ** 2 - fr["calibration"][1] \
        - fr["freiburg_sources"][1] * (src4 / s4) ** 2
    print(f"inferred: freiburg_mount {m0 * np.sqrt(max(need, 0) / fr['freiburg_mount'][1]) * 1000:.2f}"
          f" um per ball and axis (the 4 m absolute after the calibration's "
          f"{np.sqrt(fr['calibration'][1]):.1f} urad and the sources')")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
