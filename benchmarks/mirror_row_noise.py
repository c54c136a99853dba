"""How much of the error budget's mirror-figure row is render noise: the row from several
seeds of the default bench, its flat mirrors' reference traced with the calibration's
own rays (the job's way: `lab.budget.shots_rays`) and with rays of its own (N_RAYS a
spot, independent seeds: the way before). The mirror figure's bias is a property of the
bench, and the clean data are moved back to a perfect set-up, so what changes from seed
to seed is the row's noise.

Run: .venv/bin/python benchmarks/mirror_row_noise.py [--seeds 3] [--spp 16]
Each seed: the calibration's figured light centroids as its images have them (the camera
of `run_calibration`, its placements), moved back to a perfect set-up
(`clean_from_images`), against both flat references; prints each row (the note's units)
and, per constant, the spread of the rows over the seeds. Asserts nothing.
"""
import argparse
import time

import numpy as np

from hardware.simulated import SimulatedCamera
from virtual_bench.core import constants as nine
from virtual_bench.core.bench import default_bench
from virtual_bench.core.sensors import sensor_by_name
from virtual_bench.lab import budget as bg
from virtual_bench.lab.calibration import apparatus_spec, camera_options
from virtual_bench.lab.parallel import one_blas_thread
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.stage_scan import stage_centres_mm
from virtual_bench.lab.uncertainty import SpotNoise


def _row(clean, flat, options) -> np.ndarray:
    """(methods, 9) the mirror figure's row (`lab.budget.mirror_row`), printed units."""
    methods = ("analytic", "joint")
    row = bg.mirror_row(bg.outcome(clean, bg.Draw(), methods, options), clean,
                        bg.outcome(flat, bg.Draw(), methods, options), flat)
    return np.array([nine.printed(row[m]["constants"]) for m in methods])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--spp", type=int, default=16)
    a = p.parse_args()
    if a.seeds < 2:
        p.error(f"--seeds {a.seeds}: expected at least 2 (the rows' spread over seeds)")
    bench = default_bench()
    model = bench.error_model()
    plan = acquisition_plan(bench["source_block"]["source_ids"],
                            stage_centres_mm=stage_centres_mm(bench))
    code = sensor_by_name(bench["camera"]["sensor"]).code
    noise = SpotNoise(np.full((2, 2), 0.1), np.array([40.0, 40.0]), "benchmark")
    options = bg._options(model, noise, apparatus_spec(model))
    flat_model = model.switched(mirror_figure=False)
    rows = {"own rays": [], "the images' rays": []}
    t0 = time.perf_counter()
    for seed in range(1, a.seeds + 1):
        b, setup, opts = camera_options(bench, model, seed, spp=a.spp, tracer="mitsuba",
                                        source="model")
        cam = SimulatedCamera(b, **opts)
        rays = {s.name: cam.shot_rays(shot=s.name, orientation_deg=s.orientation_deg,
                                      range_name=s.range_name, source_ids=[s.source_id],
                                      stage_mm=s.stage_mm) for s in plan}
        r = cam.renderer
        holes = [r.hole(s.orientation_deg, s.range_name, s.source_id,
                        shift_global_mm=(*(np.array(s.stage_mm) * opts["stage_scale"]), 0.0))
                 for s in plan]
        sps = r.spots_of_holes(holes, n_rays=[rays[s.name][1] for s in plan],
                               seeds=[rays[s.name][0] for s in plan], pixels=False)
        light = {s.name: np.asarray(sp.centroid_um, float) for s, sp in zip(plan, sps)}
        clean = bg.clean_from_images(r, plan, sensor_code=code, light_um=light, freiburg={},
                                     placements=setup.placements,
                                     stage_scale_error=setup.stage_scale_error)
        for name, given in (("own rays", None), ("the images' rays", rays)):
            flat = bg.budget_clean(bench, flat_model, plan, seed=seed, spp=a.spp,
                                   jacobian=False, rays=given)
            flat.freiburg, clean.freiburg = {}, {}
            rows[name].append(_row(clean, flat, options))
            print(f"seed {seed}, flat reference with {name}:")
            for m, v in zip(("analytic", "joint"), rows[name][-1]):
                print(f"  {m:9s}" + "".join(f"{x:+9.4f}" for x in v))
    print(f"\n{a.seeds} seeds, {time.perf_counter() - t0:.0f} s; the rows' std over the seeds "
          f"(Px Py Pz mm, tx ty mrad, F mm, psi mrad, Dx Dy e-3):")
    for name, rs in rows.items():
        s = np.std(np.array(rs), axis=0, ddof=1)
        for m, v in zip(("analytic", "joint"), s):
            print(f"  {name:17s} {m:9s}" + "".join(f"{x:9.4f}" for x in v))


if __name__ == "__main__":
    with one_blas_thread():
        main()
