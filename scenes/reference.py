"""The independent truth: a sequential float64 numpy ray tracer of the same prescription.

Order of calls: `trace_reference(optics, rays)` with rays from `scenes.rays.source_rays`
(or `scenes.aim`) -> {"p_ccd", "w", "image_um", "ok", "p_stop", "d_ccd", "opl"};
`centroid_um(result)` is the irradiance-weighted spot centroid; `trace_front` stops at
the stop's plane (for aiming rays at points of the stop). Surfaces in order: IR filter
(two figured faces, optional wedge), lens (two spherical caps, or the ideal thin lens),
stop, mirror 1, mirror 2 (as built: tilted, decentred, figured), CCD. Every figured
surface is intersected exactly (Newton) and refracts or reflects about its analytic
normal. Refraction by Snell's law with the unpolarised Fresnel transmittance; ghosts
(reflected light) are not followed. The optical path of each ray is summed (the
wavefront of `scenes.diffraction`).

It shares the prescription (`scenes.optics`) with the Mitsuba tracer and nothing else:
no Mitsuba, no meshes, no nine-constant model. Geometric optics only (no diffraction).
"""
from __future__ import annotations

import numpy as np

from .optics import Optics


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _refract(d, n, eta1, eta2):
    """Directions d (N,3) through a surface of normals n (N,3) from index eta1 to eta2.
    Returns (new d, Fresnel transmittance T, ok)."""
    cos_i = -_dot(d, n)
    flip = cos_i < 0
    n = np.where(flip[:, None], -n, n)
    cos_i = np.abs(cos_i)
    r = eta1 / eta2
    k = 1 - r * r * (1 - cos_i ** 2)
    ok = k > 0
    cos_t = np.sqrt(np.clip(k, 0, None))
    t = r * d + (r * cos_i - cos_t)[:, None] * n
    rs = ((eta1 * cos_i - eta2 * cos_t) / (eta1 * cos_i + eta2 * cos_t)) ** 2
    rp = ((eta1 * cos_t - eta2 * cos_i) / (eta1 * cos_t + eta2 * cos_i)) ** 2
    return t / np.linalg.norm(t, axis=1, keepdims=True), 1 - 0.5 * (rs + rp), ok


def _plane(o, d, point, normal):
    t = _dot(point - o, np.broadcast_to(normal, o.shape)) / (d @ normal)
    return o + t[:, None] * d, t


def _sphere(o, d, centre_z, radius, first):
    """Hit of rays with the sphere of centre (0, 0, centre_z): first or second root."""
    oc = o - np.array([0.0, 0.0, centre_z])
    b = _dot(oc, d)
    c = _dot(oc, oc) - radius * radius
    disc = b * b - c
    ok = disc > 0
    s = np.sqrt(np.clip(disc, 0, None))
    t = np.where(first, -b - s, -b + s)
    p = o + t[:, None] * d
    n = (p - np.array([0.0, 0.0, centre_z])) / radius
    return p, n, ok & (t > 0)


def _figured(o, d, plane):
    """Hit of rays (o, d (N, 3) unit) with a figured plane: exact (Newton on
    g(t) = (p(t) - c).n - sag(a(t), b(t)); four steps from the plane's crossing reach
    float64 rounding for sags of waves). Returns (p (N, 3), unit normal (N, 3) on n's
    side, t (N,) the distance along d from o)."""
    p, t = _plane(o, d, plane.centre, plane.n)
    if not plane.figure.is_flat:
        for _ in range(4):
            rel = p - plane.centre
            a, b = rel @ plane.u, rel @ plane.v
            z, du, dv = plane.sag(a, b)
            g = rel @ plane.n - z
            dg = d @ plane.n - du * (d @ plane.u) - dv * (d @ plane.v)
            t = t - g / dg
            p = o + t[:, None] * d
    a, b = plane.local(p)
    _, nrm = plane.surface(a, b)
    return p, nrm, t


def _mirror(o, d, m):
    """Hit of rays with mirror m's built, figured surface; returns (p, unit normal, ok,
    t)."""
    p, nrm, t = _figured(o, d, m.plane)
    a, b = m.plane.local(p)
    ok = (np.abs(a) <= m.half_mm) & (np.abs(b) <= m.half_mm) & (t > 0)
    return p, nrm, ok, t


def trace_front(optics: Optics, o: np.ndarray, d: np.ndarray, w: np.ndarray) -> dict:
    """Rays (o, d (N, 3), w (N,)) through the filter plate and the lens to the stop's
    plane, not clipped by the stop. Returns {"o": (N, 3) on the stop's plane, "d",
    "w" (Fresnel included), "ok" (N,), "opl" (N,) the optical path from o, mm}."""
    o, d, w = o.copy(), d.copy(), w.copy()
    ok = np.ones(len(w), bool)
    opl = np.zeros(len(w))
    f = optics.filter
    if f is not None:
        for face, e1, e2 in ((f["front"], 1.0, f["index"]), (f["back"], f["index"], 1.0)):
            o, nrm, t = _figured(o, d, face)
            opl += e1 * t
            ok &= np.hypot(o[:, 0], o[:, 1]) <= f["radius_mm"]
            d, T, good = _refract(d, nrm, e1, e2)
            w, ok = w * T, ok & good
    lens = optics.lens
    if lens["kind"] == "thin":
        o, t = _plane(o, d, np.zeros(3), np.array([0.0, 0.0, 1.0]))
        # the ideal lens's path: the paraxial phase -h^2 / 2f that makes its images
        # perfect (its fourth-order remainder at the rim, ~2e-4 waves here, is left out)
        opl += t - (o[:, 0] ** 2 + o[:, 1] ** 2) / (2 * lens["focal_length_mm"])
        ok &= np.hypot(o[:, 0], o[:, 1]) <= lens["clear_radius_mm"]
        slope = d[:, :2] / np.abs(d[:, 2:3]) - o[:, :2] / lens["focal_length_mm"]
        d = np.concatenate([slope, np.sign(d[:, 2:3])], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    else:
        h, n = lens["centre_thickness_mm"] / 2, lens["index"]
        for cz, R, first, e1, e2 in ((h - lens["radius_front_mm"], lens["radius_front_mm"],
                                      True, 1.0, n),
                                     (-h + lens["radius_back_mm"], lens["radius_back_mm"],
                                      False, n, 1.0)):
            o0 = o
            o, nrm, good = _sphere(o, d, cz, R, first)
            opl += e1 * np.linalg.norm(o - o0, axis=1)
            ok &= good & (np.hypot(o[:, 0], o[:, 1]) <= lens["clear_radius_mm"])
            d, T, good = _refract(d, nrm, e1, e2)
            w, ok = w * T, ok & good
    o0 = o
    o, t = _plane(o, d, np.array([0.0, 0.0, optics.stop_z_mm]), np.array([0.0, 0.0, 1.0]))
    opl += t
    return {"o": o, "d": d, "w": w, "ok": ok, "opl": opl}


def trace_reference(optics: Optics, rays: dict, *, clip_stop: bool = True,
                    clip_sensor: bool = True) -> dict:
    """Trace rays (see module docstring). Returns p_ccd (N, 3) optics mm, w (N,) flux that
    arrives, image_um (N, 2), ok (N,) bool (rays that miss have ok False and w 0),
    p_stop (N, 3), where each ray crosses the stop's plane (clipped or not), d_ccd (N, 3)
    the direction each arrives in, and opl (N,) its optical path from its start, mm.
    clip_stop=False lets rays outside the stop through (a wavefront beyond its rim);
    clip_sensor=False keeps rays that land beyond the sensor's edges (the camera's map
    does not end there)."""
    front = trace_front(optics, rays["o"], rays["d"], rays["w"])
    o, d, w, ok, opl = front["o"], front["d"], front["w"], front["ok"], front["opl"]
    p_stop = o.copy()
    if clip_stop:
        ok &= np.hypot(o[:, 0] - optics.stop_centre_mm[0],
                       o[:, 1] - optics.stop_centre_mm[1]) <= optics.stop_radius_mm
    for m in optics.mirrors:
        o, nrm, good, t = _mirror(o, d, m)
        opl += t
        ok &= good
        d = d - 2 * _dot(d, nrm)[:, None] * nrm
    o, t = _plane(o, d, optics.ccd_centre_mm, optics.ccd_normal)
    opl += t
    img = optics.image_um(o)
    if clip_sensor:
        ok &= optics.sensor.contains_um(img)
    return {"p_ccd": o, "w": np.where(ok, w, 0.0), "image_um": img, "ok": ok,
            "p_stop": p_stop, "d_ccd": d, "opl": opl}


def centroid_um(result: dict) -> np.ndarray:
    """The flux-weighted centroid (2,) um of the rays that reached the CCD."""
    w = result["w"]
    s = w.sum()
    if s <= 0:
        raise ValueError("no ray reached the CCD: the source is outside the field of view")
    return (result["image_um"] * w[:, None]).sum(axis=0) / s
