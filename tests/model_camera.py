"""A camera for tests of the procedure that needs no renderer: each image is a Gaussian
spot at the nine-constant model's image of the lit source, on the sensor's pixel grid,
with the driver's analysis bounds, noise seeded by the shot's name and 8-bit counts."""
import hashlib

import numpy as np

from hardware.adapter import CameraAdapter
from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from virtual_bench.core.images import Image


class ModelCamera(CameraAdapter):
    """camera: the true nine constants; apparatus: where it truly sits. cut: poses
    (orientation, range, source) whose image's bounds are narrowed so that its spot
    touches them (as a spot running off the driver's bounds would)."""

    def __init__(self, camera, apparatus, *, seed=0, sigma_px=2.0, peak=180.0, cut=()):
        self.camera, self.apparatus, self.seed = camera, apparatus, seed
        self.sigma_px, self.peak, self.cut = sigma_px, peak, set(cut)

    def describe(self):
        s = self.camera.sensor
        return {"kind": "model", "id": "M1", "sensor": s.name, "pitch_um": s.pitch_um}

    def take_image(self, *, shot, orientation_deg, range_name, source_ids, stage_mm=(0.0, 0.0)):
        s = self.camera.sensor
        k, r = ORIENTATIONS_DEG.index(orientation_deg), RANGE_NAMES.index(range_name)
        name = np.frombuffer(hashlib.sha256(shot.encode()).digest()[:8], np.uint32)
        rng = np.random.default_rng([self.seed, *name])
        jj, ii = np.mgrid[0:s.rows, 0:s.columns]
        v = 20.0 + rng.normal(0, 0.8, (s.rows, s.columns))
        bounds = s.driver_bounds
        for sid in source_ids:
            g = self.apparatus.sources_global()[r, list(self.apparatus.source_ids).index(sid)]
            g = g + np.array([stage_mm[0], stage_mm[1], 0.0])
            x, y = self.camera.image_of(self.apparatus.T_global_mount(k).inverse().apply(g))
            xc, yc = x / s.pitch_um - 0.5, y / s.pitch_um - 0.5  # pixel indices
            v += self.peak * np.exp(-((ii - xc) ** 2 + (jj - yc) ** 2) / (2 * self.sigma_px ** 2))
            if (orientation_deg, range_name, sid) in self.cut:
                bounds = (bounds[0], int(round(xc)), bounds[2], bounds[3])
        pix = np.clip(np.round(v), 0, 255).astype(np.uint8)
        return Image(pix, pitch_um=s.pitch_um, bounds=bounds, sensor=s.name,
                     metadata={"orientation_deg": orientation_deg, "range": range_name})
