"""Rendered images as files: `.daq` and 16-bit PNG, a sidecar JSON each, and `truth.json`.

Order of calls: `render_to_folder(bench, orientation_deg=..., range_name=..., source_ids=...,
spp=..., seed=..., out_dir=...)` -> the truth dict it wrote. One lit source per image.
Each file is written atomically as soon as its image exists, so an interrupted run keeps
every image it finished. The truth of each source holds its true position, its bearing
from the lens centre, the light's centroid on the CCD from the independent float64 tracer
(`scenes.reference`), its bearing from the entrance pupil (the true pivot, from the
geometry), its image under the camera's true constants, and for an ideal camera the
exact constants and their image point. The true constants (`true_camera`) are those of
`scenes.truth` over the calibration's field and ranges (both routes, the model error:
`constants_truth`), for every bench.
"""
from __future__ import annotations

import json
import os

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_text_atomic
from virtual_bench.core.bench import Bench
from virtual_bench.core.camera import Camera

from hardware.simulated import SimulatedCamera
from scenes.pupil import entrance_pupil_mount, radiance_centroid_mm
from scenes.rays import source_rays
from scenes.reference import centroid_um, trace_reference

from .calibration import camera_truth_json
from .outdir import claim
from .session import write_image_files

TRUTH_RAYS = 2 ** 18


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def image_stem(orientation_deg: int, range_name: str, source_id: int) -> str:
    """File name stem of one spot image, e.g. o090_near_s5."""
    return f"o{int(orientation_deg):03d}_{range_name}_s{int(source_id)}"


def render_to_folder(bench: Bench, *, orientation_deg: int, range_name: str,
                     source_ids, spp: int, seed: int, out_dir: str, tracer: str = "mitsuba",
                     source: str = "model", progress=None) -> dict:
    """Render one image per source into out_dir (a new or empty folder, `lab.outdir`);
    returns (and writes) the truth. Each image's shot is its file stem."""
    camera = SimulatedCamera(bench, seed=seed, spp=spp, tracer=tracer, source=source)
    claim(out_dir, "render")
    renderer = camera.renderer
    pupil = entrance_pupil_mount(renderer.optics)
    light = radiance_centroid_mm(renderer.radiance, renderer.hole_radius_mm)
    try:
        ideal = renderer.optics.ideal_camera()
    except ValueError as e:
        ideal, why = None, str(e)
    constants = camera_truth_json(renderer)
    true_camera = Camera.from_constants(nine.from_json(constants["camera"]),
                                        sensor_code=renderer.optics.sensor.code)
    truth = {"bench": bench.to_dict(), "orientation_deg": orientation_deg,
             "range": range_name, "seed": seed, "spp": spp, "tracer": tracer,
             "camera": camera.describe(),
             "true_camera": constants["camera"],
             "true_camera_string": true_camera.to_string(with_distortion=True),
             "constants_truth": constants["constants_truth"],
             "ideal_camera": ideal.constants_json() if ideal else None,
             # 11 fields with Dx Dy: this lab's form (bcam-lab image/bearing read it), not a
             # camera string for the field's software, which would drop D
             "ideal_camera_lab_string": ideal.to_string(with_distortion=True) if ideal else None,
             "ideal_camera_note": None if ideal else why,
             "entrance_pupil_mount_mm": pupil.tolist(),
             "light_centroid_offset_block_mm": light.tolist(), "sources": {}}
    for sid in source_ids:
        stem = image_stem(orientation_deg, range_name, sid)
        img = camera.take_image(shot=stem, orientation_deg=orientation_deg,
                                range_name=range_name, source_ids=[sid])
        write_image_files(img, out_dir, stem, overwrite=False)
        spot = img.metadata["spots"][0]
        hole = renderer.hole(orientation_deg, range_name, sid)
        ref = trace_reference(renderer.optics, source_rays(
            renderer.optics, hole, renderer.radiance, n_rays=TRUTH_RAYS, seed=seed))
        entry = {"image": stem, "p_source_global_mm": spot["p_source_global_mm"],
                 "p_source_mount_mm": spot["p_source_mount_mm"],
                 "bearing_from_lens_centre_mount": spot["bearing_from_lens_centre_mount"],
                 "bearing_from_entrance_pupil_mount": _unit(
                     np.array(spot["p_source_mount_mm"]) - pupil).tolist(),
                 "centroid_reference_um": centroid_um(ref).tolist(),
                 "centroid_rendered_um": spot["centroid_um"],
                 "reference_rays": TRUTH_RAYS}
        entry["image_of_true_camera_um"] = true_camera.image_of(
            np.array(spot["p_source_mount_mm"])).tolist()
        if ideal is not None:
            entry["image_of_ideal_um"] = ideal.image_of(
                np.array(spot["p_source_mount_mm"])).tolist()
        truth["sources"][str(sid)] = entry
        write_text_atomic(os.path.join(out_dir, "truth.json"), json.dumps(truth, indent=1) + "\n")
        if progress:
            progress(stem)
    return truth
