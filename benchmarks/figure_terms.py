"""What each figure term does to the nine constants, per wave (or per mrad), on each
surface, from the lab's own truth (scenes.truth), and how far its two routes agree.

Run: .venv/bin/python benchmarks/figure_terms.py [--bench FILE] [--ideal]
Prints a table; asserts nothing. For each term (quadratic sphere and cylinder, Zernike
Z4-Z11 and a tilt on each mirror, Zernike terms and the wedge on the IR filter's front
face) the bench is changed by that term alone (one wave of surface sag, or 1 mrad),
from the default bench with flat mirrors (--ideal: from ideal optics, a thin lens and no
filter, where the first-order theory is exact), and the truth's constants minus the
unchanged bench's are printed: D (x 1e-3, its direction up to sign), F (mm), the pivot
(um) and the axis (urad), psi (urad), with the model error (what the nine constants
cannot hold over the calibration's field, um RMS) and the RMS of route A's images minus
route B's (um). The truth is fitted over the default bench's calibration field
(its 32 data sources' images, widened by 10 %) at its two ranges.
"""
import argparse
import time

import numpy as np

from scenes.optics import Optics
from scenes.render import BenchRenderer
from scenes.truth import truth_for_sources
from virtual_bench.core.bench import default_bench, load_bench

TERMS = [("sphere", "sag_spherical_waves", 1.0), ("cylinder (axis u)", "sag_cylindrical_waves", 1.0),
         *[(f"Z{j}", "zernike_waves", {f"Z{j}": 1.0}) for j in range(4, 12)],
         ("tilt about u (mrad)", "tilt_mrad", [1.0, 0.0]),
         ("tilt about v (mrad)", "tilt_mrad", [0.0, 1.0])]
FILTER = [*[(f"front Z{j}", "front_zernike_waves", {f"Z{j}": 1.0}) for j in (4, 5, 6, 7, 8, 11)],
          ("wedge (mrad)", "wedge_mrad", 1.0)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench")
    ap.add_argument("--ideal", action="store_true", help="start from ideal optics")
    a = ap.parse_args()
    base = (load_bench(a.bench) if a.bench else default_bench()).with_flat_mirrors()
    if a.ideal:
        base = base.with_ideal_optics()
    sources = BenchRenderer(base, tracer="reference", source="uniform",
                            diffraction=False).data_sources_mount()
    t0 = time.perf_counter()
    ref = truth_for_sources(Optics.from_bench(base), sources)
    print(f"base: {base['name']}{' (ideal optics)' if a.ideal else ''}, flat mirrors; "
          f"model error {ref.model_error_um:.4f} um, routes {ref.routes_rms_um:.4f} um; "
          f"truth {time.perf_counter() - t0:.2f} s")
    print(f"{'surface':<9} {'term':<20} {'|D| e-3':>8} {'D dir deg':>9} {'dF mm':>8} "
          f"{'dPx um':>7} {'dPy um':>7} {'dPz um':>7} {'dax urad':>9} {'day urad':>9} "
          f"{'dpsi urad':>9} {'model um':>8} {'A-B um':>7}")
    rows = [(f"mirror{k}", TERMS) for k in (1, 2)]
    if base["camera.filter"]["present"]:
        rows.append(("filter", FILTER))
    c0 = ref.camera
    for surface, terms in rows:
        table = f"camera.{surface}"
        for label, field, value in terms:
            t = truth_for_sources(Optics.from_bench(base.with_tables({table: {field: value}})),
                                  sources)
            c = t.camera
            D = c.distortion - c0.distortion
            ang = np.degrees(np.arctan2(D[1], D[0])) % 180
            dP = (c.pivot_mm - c0.pivot_mm) * 1e3
            dA = (c.axis_mrad - c0.axis_mrad) * 1e3
            print(f"{surface:<9} {label:<20} {np.linalg.norm(c.distortion) * 1e3:>8.3f} "
                  f"{ang:>9.1f} {c.ccd_to_pivot_mm - c0.ccd_to_pivot_mm:>8.4f} "
                  f"{dP[0]:>7.1f} {dP[1]:>7.1f} {dP[2]:>7.1f} {dA[0]:>9.1f} {dA[1]:>9.1f} "
                  f"{(c.ccd_rotation_mrad - c0.ccd_rotation_mrad) * 1e3:>9.1f} "
                  f"{t.model_error_um:>8.4f} {t.routes_rms_um:>7.4f}")


if __name__ == "__main__":
    main()
