"""What each camera string is worth to the field's software, which has no distortion.

Run: .venv/bin/python benchmarks/field_camera_string.py [--seed 4] [--spot-sigma-um 0.3]
Prints figures; asserts nothing. For each camera of the note's Table 5 (its D included),
64 numbers are drawn from the nine-constant model in the note's apparatus (seeded Gaussian
spot noise, a random block offset), and fitted: the joint fit (nine constants) and the
`field` fit (seven, D = 0). The field's software reads the first nine fields of a camera
string, so it sees: the nine-constant fit with D dropped, or the seven-constant fit. Each
is scored on sources over the camera's field of view at 1.5 to 16 m: the RMS image error
(um) against the true camera, and the RMS bearing error (urad) of the line each camera
draws back from the true image point.
"""
import argparse

import numpy as np

from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.synthetic import synthetic_measurements
from virtual_bench.lab.fit import run_method


def test_sources(truth, n=400, rng=None) -> np.ndarray:
    """(n, 3) mount points whose images fall on the sensor, at 1.5-16 m."""
    pts = []
    while len(pts) < n:
        z = rng.uniform(1500, 16000)
        p = np.array([*rng.uniform(-0.012, 0.012, 2) * z + truth.pivot_mm[:2], z])
        if truth.sensor.contains_um(truth.image_of(p)):
            pts.append(p)
    return np.array(pts)


def scores(camera, truth, pts) -> tuple[float, float]:
    """(RMS image error um, RMS bearing error urad) of camera against truth at pts."""
    img_err = camera.image_of(pts) - truth.image_of(pts)
    _, d = camera.bearing(truth.image_of(pts))
    true = (pts - truth.pivot_mm) / np.linalg.norm(pts - truth.pivot_mm, axis=1)[:, None]
    ang = np.arccos(np.clip(np.sum(d * true, axis=1), -1, 1))
    return float(np.sqrt(np.mean(np.sum(img_err ** 2, axis=1)))), \
        float(np.sqrt(np.mean(ang ** 2)) * 1e6)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--spot-sigma-um", type=float, default=0.3)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    app = note_apparatus()
    print(f"seed {a.seed}, spot noise {a.spot_sigma_um} um; RMS image error um / bearing "
          "error urad over 400 sources at 1.5-16 m")
    print(f"{'camera':8s} {'|D| e-3':>8s} {'nine, D dropped':>18s} {'seven (field)':>18s} "
          f"{'nine, with D':>18s}")
    for k, truth in enumerate(note_cameras()):
        meas, _ = synthetic_measurements(truth, app, seed=a.seed + k,
                                         spot_sigma_um=a.spot_sigma_um, block_offset_sigma_mm=0.5)
        nine = run_method("joint", app, meas).camera
        seven = run_method("field", app, meas).camera
        dropped = nine.with_(distortion=np.zeros(2))  # what the field reads of its string
        pts = test_sources(truth, rng=rng)
        cells = [scores(c, truth, pts) for c in (dropped, seven, nine)]
        print(f"{truth.id:8s} {np.hypot(*truth.distortion) * 1e3:8.2f} "
              + " ".join(f"{i:8.2f} / {b:7.1f}" for i, b in cells))


if __name__ == "__main__":
    main()
