"""The CCD as a Mitsuba sensor: backward rendering of spot images, pixel by pixel.

Order of calls: `CCDRenderer(optics)` registers the `bcam_ccd` sensor and the
`bcam_chain` integrator (once per process), loads the optics with the sensor and one
source emitter, then `renderer.render(hole, radiance, roi=..., spp=..., seed=...)` moves
the emitter to the hole (no rebuild), crops the film to the region of interest and
renders irradiance per pixel.

The sensor (`sample_ray`) maps the film sample to a point on a CCD pixel of the physical,
folded CCD and the aperture sample to a uniform point on the *virtual* stop (the stop
reflected through both nominal mirror planes, as the CCD sees it), enlarged so that
figured mirrors cannot move the real stop's image outside it; the real stop clips. The
ray's weight A cos(theta_ccd) cos(theta_stop) / r^2 makes the film hold irradiance. The
integrator follows the specular chain (glass transmission-only with the Fresnel weight,
mirrors, the ideal thin lens) with along-ray spawning and no Russian roulette, and adds
the emitter's radiance where a ray reaches the source. The forward tracer of
`scenes.mitsuba_optics` is faster for the same noise; this one is the cross-check that
renders what a camera's pixels integrate, sample by sample.
"""
from __future__ import annotations

import shutil
import tempfile

import drjit as dr
import mitsuba as mi
import numpy as np

from .mitsuba_optics import MAX_DEPTH, SPAWN_EPS_MM, interact, optics_scene_dict, shape_ids, \
    use_variant
from .optics import Optics
from .rays import Hole, RadianceMap
from .render_backend import RenderBackendError

SAMPLERS = ("multijitter", "independent", "stratified", "ldsampler")
_GEOMETRY: dict[str, dict] = {}
_REGISTERED: set = set()
TEXELS = 128
STOP_MARGIN = 1.15


def _register(mi, dr) -> None:
    if mi.variant() in _REGISTERED:
        return

    class CCDSensor(mi.Sensor):
        def __init__(self, props):
            super().__init__(props)
            self.g = _GEOMETRY[props["bcam_key"]]

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            g = self.g
            px = (g["offset_px"] + sample2 * g["roi_px"]) * g["pitch_mm"]
            qx, qy = px.x - g["centre_mm"][0], px.y - g["centre_mm"][1]
            p = mi.Point3f(g["ccd"]) + qx * mi.Vector3f(g["ex"]) + qy * mi.Vector3f(g["ey"])
            disk = mi.warp.square_to_uniform_disk_concentric(sample3) * g["r_stop"]
            a = mi.Point3f(g["stop"]) + disk.x * mi.Vector3f(g["su"]) + disk.y * mi.Vector3f(g["sv"])
            d = a - p
            r2 = dr.squared_norm(d)
            d = d / dr.sqrt(r2)
            w = g["area"] * dr.abs(dr.dot(d, mi.Vector3f(g["n_ccd"]))) * \
                dr.abs(dr.dot(d, mi.Vector3f(g["n_stop"]))) / r2
            return mi.Ray3f(p + d * SPAWN_EPS_MM, d, time), mi.Spectrum(w)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
            return mi.RayDifferential3f(ray), w

        def bbox(self):
            return mi.ScalarBoundingBox3f()

    class ChainIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.g = _GEOMETRY[props["bcam_key"]]

        def sample(self, scene, sampler, ray, medium=None, active=True):
            g = self.g
            ray = mi.Ray3f(ray)
            L = mi.Float(0.0)
            beta = mi.Float(1.0)
            active = mi.Bool(active)
            for _ in range(MAX_DEPTH):
                si = scene.ray_intersect(ray, active)
                active &= si.is_valid()
                em = si.emitter(scene, active)
                hit = active & (em != None)  # noqa: E711 (a pointer array compare)
                L += dr.select(hit, beta * em.eval(si, hit)[0], 0.0)
                active &= ~hit
                wo, w = interact(si, ray.d, active, mode=mi.TransportMode.Radiance,
                                 thin_lens_id=g["lens_id"], focal_length_mm=g["f"])
                beta = dr.select(active, beta * w, beta)
                active &= beta > 0
                ray = mi.Ray3f(si.p + wo * SPAWN_EPS_MM, wo)
            return mi.Spectrum(L), mi.Bool(True), []

    mi.register_sensor("bcam_ccd", lambda props: CCDSensor(props))
    mi.register_integrator("bcam_chain", lambda props: ChainIntegrator(props))
    _REGISTERED.add(mi.variant())


def _geometry(optics: Optics) -> dict:
    fold_v, fold_p = optics.fold_vector, optics.fold
    stop = np.array([*optics.stop_centre_mm, optics.stop_z_mm])
    r = optics.stop_radius_mm * STOP_MARGIN + 0.05
    return {"ccd": optics.ccd_centre_mm.tolist(), "ex": fold_v(optics.ccd_ex).tolist(),
            "ey": fold_v(optics.ccd_ey).tolist(), "n_ccd": optics.ccd_normal.tolist(),
            "pitch_mm": optics.sensor.pitch_um / 1000.0,
            "centre_mm": [c / 1000.0 for c in optics.sensor.centre_um],
            "stop": fold_p(stop).tolist(), "su": fold_v(np.array([1.0, 0, 0])).tolist(),
            "sv": fold_v(np.array([0, 1.0, 0])).tolist(),
            "n_stop": fold_v(np.array([0, 0, 1.0])).tolist(), "r_stop": r,
            "area": float(np.pi * r * r), "f": float(optics.lens["focal_length_mm"])}


class CCDRenderer:
    """Backward renders of one camera's spots (see the module docstring)."""

    def __init__(self, optics: Optics, *, roi_px: int = 64, sampler: str = "multijitter",
                 variant: str | None = None):
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler {sampler!r}: expected one of {', '.join(SAMPLERS)}")
        self.variant = use_variant(variant)
        if self.variant.startswith("scalar"):
            raise RenderBackendError(
                f"the backward tracer (--tracer mitsuba-ccd) needs a vectorised variant "
                f"(llvm_ad_mono), not {self.variant}: its Python sensor would run once per "
                "sample; use the forward tracer (--tracer mitsuba) here")
        _register(mi, dr)
        self.optics, self.sampler = optics, sampler
        key = f"bcam-{id(self)}"
        _GEOMETRY[key] = self.g = _geometry(optics)
        self.roi_px = int(roi_px)
        self.g["roi_px"] = float(self.roi_px)
        self.g["offset_px"] = dr.opaque(mi.Point2f, 0.0)  # moved per render, no recompile
        folder = tempfile.mkdtemp(prefix="bcam-ccd-")
        try:
            d = optics_scene_dict(optics, folder)
            d["source"] = {"type": "rectangle", "emitter": {"type": "area", "radiance": {
                "type": "bitmap", "data": mi.TensorXf(np.ones((TEXELS, TEXELS, 1), np.float32)),
                "raw": True, "filter_type": "bilinear"}}}
            d["sensor"] = {"type": "bcam_ccd", "bcam_key": key,
                           "film": {"type": "hdrfilm", "width": self.roi_px,
                                    "height": self.roi_px, "rfilter": {"type": "box"},
                                    "pixel_format": "luminance", "sample_border": False},
                           "sampler": {"type": sampler, "sample_count": 4}}
            # the integrator reads the thin lens's shape id, known only after loading
            self.g["lens_id"] = 2**32 - 1
            d["integrator"] = {"type": "bcam_chain", "bcam_key": key}
            self.scene = mi.load_dict(d)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        self.g["lens_id"] = shape_ids(self.scene).get("thin_lens", 2**32 - 1)
        self.params = mi.traverse(self.scene)

    def roi_at(self, centre_um) -> tuple[int, int, int, int]:
        """The roi_px square region (top, left, bottom, right) centred on centre_um (2,),
        clamped inside the sensor (row 0, the header row, excluded)."""
        s, n = self.optics.sensor, self.roi_px
        c = np.asarray(centre_um) / s.pitch_um
        left = int(np.clip(round(c[0] - n / 2), 0, s.columns - n))
        top = int(np.clip(round(c[1] - n / 2), 1, s.rows - n))
        return top, left, top + n - 1, left + n - 1

    def render(self, hole: Hole, radiance: RadianceMap, *, roi: tuple[int, int, int, int],
               spp: int, seed: int) -> np.ndarray:
        """Irradiance (roi_px, roi_px) over roi, a region of `roi_at`."""
        if roi[2] - roi[0] + 1 != self.roi_px or roi[3] - roi[1] + 1 != self.roi_px:
            raise ValueError(f"roi {roi}: expected a {self.roi_px} px square (see roi_at)")
        r = hole.radius_mm
        M = np.eye(4)
        M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = hole.ex * r, hole.ey * r, hole.n, hole.centre
        c = (np.arange(TEXELS) + 0.5) / TEXELS * 2 - 1  # texel centres, units of r
        xx, yy = np.meshgrid(c * r, c * r)  # rows: block y ascending (the bitmap's v)
        tex = np.where(np.hypot(xx, yy) <= r, radiance(xx, yy), 0.0)
        self.params["source.to_world"] = mi.ScalarTransform4f(M)
        self.params["source.emitter.radiance.data"] = mi.TensorXf(
            tex[..., None].astype(np.float32))
        self.params.update()
        self.g["offset_px"] = dr.opaque(mi.Point2f(float(roi[1]), float(roi[0])))
        img = mi.render(self.scene, spp=spp, seed=seed)
        return np.asarray(img, dtype=np.float64)[:, :, 0]
