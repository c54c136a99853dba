"""The camera's optics as a Mitsuba 3 scene, and forward tracing of ray bundles through it.

Order of calls: `use_variant()` once per process (LLVM, with the reason when it cannot);
`OpticsScene(optics)` loads the scene once (meshes from `scenes.meshes`, Mitsuba
`dielectric` glass, `conductor` mirrors, an absorbing stop, the CCD); then
`scene.trace(rays)` for each bundle from `scenes.rays.source_rays` -> the same dict as
`scenes.reference.trace_reference`. Each source is a new bundle: the scene is never
rebuilt to move a source.

Mitsuba does every intersection and every BSDF sample. Glass is sampled with a
transmission-only context (weight = Fresnel transmittance, no random reflect/transmit
choice, so no ghosts), mirrors with a reflection-only one; Russian roulette is absent.
Each continuation ray starts at p + 1e-4 mm * d, along the new direction, not along the
normal (Mitsuba's own spawn offsets by ~1e-4 (1 + |p|) along the normal: micrometres
here). The ideal thin lens, which no physical BSDF is, deflects rays by its definition.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile

import drjit as dr
import mitsuba as mi
import numpy as np

from .render_backend import PREFERRED, RenderBackendError, choose_variant, find_libllvm

from .meshes import optics_meshes, write_ply
from .optics import Optics

SPAWN_EPS_MM = 1e-4
MAX_DEPTH = 12
_VARIANT: str | None = None


#: The variant this process's probe chose, for the processes it starts (a local Dask
#: cluster's workers: the same Python on the same machine), which then need not probe
PROBED_ENV = "BCAM_LAB_PROBED_VARIANT"


def use_variant(variant: str | None = None) -> str:
    """Set (once) the Mitsuba variant: `variant`, else $BCAM_LAB_VARIANT, else the one a
    parent process probed ($BCAM_LAB_PROBED_VARIANT), else the first that the probe of
    `scenes.render_backend` finds working: llvm_ad_mono, or, without libLLVM >= 19,
    scalar_rgb (slower, said once on stderr). A probed variant is passed on to the
    processes started after it (PROBED_ENV): a probe is a child Python, 0.4-0.5 s."""
    global _VARIANT
    want = variant or os.environ.get("BCAM_LAB_VARIANT")
    if want is None and _VARIANT is not None:
        return _VARIANT
    if want is None and os.environ.get(PROBED_ENV) in PREFERRED:
        want = os.environ[PROBED_ENV]
    elif want is None:
        want, msgs = choose_variant(PREFERRED)
        if want is None:
            raise RenderBackendError(
                "no Mitsuba variant runs here: " + "; ".join(msgs) + ". Install Debian's "
                "libllvm19 (scripts/setup.sh does as root) or use the reference tracer "
                "(--tracer reference)")
        if want.startswith("scalar"):
            print(f"bcam-lab: warning: Mitsuba renders with its {want} variant, one ray at "
                  "a time (no libLLVM >= 19 for llvm_ad_mono: apt-get install libllvm19); "
                  "renders take about 30 times longer", file=sys.stderr)
        os.environ[PROBED_ENV] = want
    lib = find_libllvm()
    if lib and want.startswith("llvm"):
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", lib)
    mi.set_variant(want)
    _VARIANT = want
    return want


def optics_scene_dict(optics: Optics, folder: str) -> dict:
    """The Mitsuba scene dict of optics' surfaces (PLY meshes written to folder), the
    thin lens (when ideal) and the CCD, without sensor or emitter."""
    op = optics
    glass_index = {"filter_front": op.filter and op.filter["index"],
                   "filter_back": op.filter and op.filter["index"],
                   "lens_front": op.lens["index"], "lens_back": op.lens["index"]}
    d = {"type": "scene"}
    for name, mesh in optics_meshes(op).items():
        path = os.path.join(folder, name + ".ply")
        write_ply(mesh, path)
        if name.startswith("mirror"):
            bsdf = {"type": "conductor", "material": "none"}
        elif name.startswith("stop"):
            bsdf = {"type": "diffuse", "reflectance": {"type": "spectrum", "value": 0.0}}
        else:
            bsdf = {"type": "dielectric", "int_ior": float(glass_index[name]), "ext_ior": 1.0}
        d[name] = {"type": "ply", "filename": path, "bsdf": bsdf, "id": name}
    T = mi.ScalarTransform4f
    if op.lens["kind"] == "thin":
        r = op.lens["clear_radius_mm"]
        d["thin_lens"] = {"type": "disk", "id": "thin_lens", "to_world": T().scale([r, r, 1.0])}
    w, h = (s / 1000.0 + 2.0 for s in op.sensor.size_um)
    ex = np.cross(op.ccd_normal, [1.0, 0.0, 0.0])
    d["ccd"] = {"type": "rectangle", "id": "ccd",
                "bsdf": {"type": "diffuse", "reflectance": {"type": "spectrum", "value": 0.0}},
                "to_world": T().look_at(origin=op.ccd_centre_mm.tolist(),
                                        target=(op.ccd_centre_mm + op.ccd_normal).tolist(),
                                        up=(ex if np.linalg.norm(ex) > 0.1
                                            else [0.0, 1.0, 0.0]).tolist())
                @ T().scale([w / 2 + 1, h / 2 + 1, 1.0])}
    return d


def shape_ids(scene) -> dict:
    """{shape id: the integer Mitsuba gives its pointer} for the scene's shapes."""
    return {s.id(): int(np.asarray(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s)))[0])
            for s in scene.shapes()}


def interact(si, ray_d, active, *, mode, thin_lens_id: int, focal_length_mm: float,
             scalar: bool = False):
    """One specular interaction at si: (new direction, weight) for glass (transmission
    only, weight the Fresnel transmittance), mirrors (reflection) and the ideal thin lens
    (slope' = slope - h / f along the direction of travel). Weight 0 ends a ray.
    scalar: one ray of a scalar variant, never the thin lens (its caller bends it)."""
    ctx_t, ctx_r = mi.BSDFContext(mode), mi.BSDFContext(mode)
    ctx_t.type_mask = mi.BSDFFlags.DeltaTransmission
    ctx_r.type_mask = mi.BSDFFlags.DeltaReflection
    bsdf = si.bsdf()
    s2 = mi.Point2f(0.5, 0.5)
    bs_t, w_t = bsdf.sample(ctx_t, si, 0.5, s2, active)
    bs_r, w_r = bsdf.sample(ctx_r, si, 0.5, s2, active)
    glass = mi.has_flag(bsdf.flags(), mi.BSDFFlags.Transmission)
    wo = si.to_world(dr.select(glass, bs_t.wo, bs_r.wo))
    w = dr.select(glass, w_t[0], w_r[0])  # Spectrum -> its one (grey) channel
    if scalar:
        return wo, float(w)
    sid = dr.reinterpret_array(mi.UInt32, si.shape)
    is_lens = active & (sid == thin_lens_id)
    dz = dr.abs(ray_d.z)
    slope = mi.Vector2f(ray_d.x, ray_d.y) / dz - mi.Vector2f(si.p.x, si.p.y) / focal_length_mm
    wo = dr.select(is_lens, dr.normalize(mi.Vector3f(slope.x, slope.y, dr.sign(ray_d.z))), wo)
    w = dr.select(is_lens, 1.0, w)
    return wo, w


class OpticsScene:
    """One camera's optics loaded into Mitsuba (see the module docstring)."""

    def __init__(self, optics: Optics, *, variant: str | None = None):
        self.variant = use_variant(variant)
        self.optics = optics
        folder = tempfile.mkdtemp(prefix="bcam-optics-")
        try:
            self.scene = mi.load_dict(optics_scene_dict(optics, folder))
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        # a scalar variant names the shape a ray hits; a vectorised one compares pointers
        self._ids = {} if self.variant.startswith("scalar") else shape_ids(self.scene)

    def trace(self, rays: dict) -> dict:
        """Trace rays (dict of `source_rays`); returns p_ccd, w, image_um, ok as the
        reference tracer does. Positions come back from float32."""
        if self.variant.startswith("scalar"):
            p, weight, landed = self._trace_scalar(rays)
        else:
            p, weight, landed = self._trace_vectorised(rays)
        ok = landed & (weight > 0)
        img = self.optics.image_um(p)
        ok &= self.optics.sensor.contains_um(img)
        w = np.where(ok, rays["w"] * weight, 0.0)
        return {"p_ccd": p, "w": w, "image_um": img, "ok": ok}

    def _trace_scalar(self, rays: dict):
        """The same chain one ray at a time, for a scalar variant (no libLLVM): (p_ccd
        (N, 3), weight (N,), landed (N,))."""
        n = len(rays["w"])
        p, weight, landed = np.zeros((n, 3)), np.ones(n), np.zeros(n, bool)
        f = float(self.optics.lens["focal_length_mm"])
        for i in range(n):
            ray = mi.Ray3f(mi.Point3f(*rays["o"][i]), mi.Vector3f(*rays["d"][i]))
            for _ in range(MAX_DEPTH):
                si = self.scene.ray_intersect(ray)
                if not si.is_valid():
                    break
                name = si.shape.id()
                if name == "ccd":
                    p[i], landed[i] = si.p, True
                    break
                if name == "thin_lens":
                    d = ray.d
                    slope = np.array([d.x, d.y]) / abs(d.z) - np.array([si.p.x, si.p.y]) / f
                    wo = mi.Vector3f(*(np.array([*slope, np.sign(d.z)])
                                       / np.linalg.norm([*slope, 1.0])))
                    w = 1.0
                else:
                    wo, w = interact(si, ray.d, True, mode=mi.TransportMode.Importance,
                                     thin_lens_id=-1, focal_length_mm=f, scalar=True)
                weight[i] *= w
                if weight[i] <= 0:
                    break
                ray = mi.Ray3f(si.p + wo * SPAWN_EPS_MM, wo)
        return p, weight, landed

    def _trace_vectorised(self, rays: dict):
        """The chain for every ray at once (an LLVM or CUDA variant)."""
        o, dd = rays["o"], rays["d"]
        ray = mi.Ray3f(mi.Point3f(*(o[:, i].astype(np.float32) for i in range(3))),
                       mi.Vector3f(*(dd[:, i].astype(np.float32) for i in range(3))))
        n = len(rays["w"])
        weight = dr.full(mi.Float, 1.0, n)
        active = dr.full(mi.Bool, True, n)
        landed = dr.full(mi.Bool, False, n)
        p_ccd = dr.zeros(mi.Point3f, n)
        ccd_id = self._ids["ccd"]
        lens_id = self._ids.get("thin_lens", 2**32 - 1)
        f = float(self.optics.lens["focal_length_mm"])
        for _ in range(MAX_DEPTH):
            si = self.scene.ray_intersect(ray, active)
            active &= si.is_valid()
            hit_ccd = active & (dr.reinterpret_array(mi.UInt32, si.shape) == ccd_id)
            p_ccd = dr.select(hit_ccd, si.p, p_ccd)
            landed |= hit_ccd
            active &= ~hit_ccd
            wo, w = interact(si, ray.d, active, mode=mi.TransportMode.Importance,
                             thin_lens_id=lens_id, focal_length_mm=f)
            weight = dr.select(active, weight * w, weight)
            active &= weight > 0
            ray = mi.Ray3f(si.p + wo * SPAWN_EPS_MM, wo)
            dr.eval(ray, weight, active, landed, p_ccd)
            if not bool(np.asarray(dr.any(active)).ravel()[0]):
                break
        p = np.stack([np.asarray(c, dtype=np.float64) for c in (p_ccd.x, p_ccd.y, p_ccd.z)], 1)
        return p, np.asarray(weight, dtype=np.float64), np.asarray(landed, dtype=bool)
