"""The independent truth: a sequential float64 numpy ray tracer of the same prescription.

Order of calls: `trace_reference(optics, rays)` with rays from `scenes.rays.source_rays`
-> {"p_ccd", "w", "image_um", "ok"}; `centroid_um(result)` is the irradiance-weighted
spot centroid. Surfaces in order: IR filter (two planes, optional wedge), lens (two
spherical caps, or the ideal thin lens), stop, mirror 1, mirror 2 (exact figured
surfaces, Newton intersection, analytic normals), CCD. Refraction by Snell's law with
the unpolarised Fresnel transmittance; ghosts (reflected light) are not followed.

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


def _mirror(o, d, m):
    """Hit of rays with mirror m's figured surface; returns (p, unit normal, ok)."""
    p, t = _plane(o, d, m.centre, m.n)
    for _ in range(4):  # Newton on g(t) = (p(t) - c).n - sag(u(t), v(t))
        rel = p - m.centre
        a, b = rel @ m.u, rel @ m.v
        z, du, dv = m.sag(a, b)
        g = rel @ m.n - z
        dg = d @ m.n - du * (d @ m.u) - dv * (d @ m.v)
        t = t - g / dg
        p = o + t[:, None] * d
    rel = p - m.centre
    a, b = rel @ m.u, rel @ m.v
    ok = (np.abs(a) <= m.half_mm) & (np.abs(b) <= m.half_mm) & (t > 0)
    _, nrm = m.surface(a, b)
    return p, nrm, ok


def trace_reference(optics: Optics, rays: dict) -> dict:
    """Trace rays (see module docstring). Returns p_ccd (N, 3) optics mm, w (N,) flux that
    arrives, image_um (N, 2), ok (N,) bool (rays that miss have ok False and w 0), and
    p_stop (N, 3), where each ray crosses the stop's plane (clipped or not)."""
    o, d, w = rays["o"].copy(), rays["d"].copy(), rays["w"].copy()
    ok = np.ones(len(w), bool)
    f = optics.filter
    if f is not None:
        for z, nrm, e1, e2 in ((f["z_front_mm"], np.array(f["n_front"]), 1.0, f["index"]),
                               (f["z_back_mm"], np.array([0.0, 0.0, 1.0]), f["index"], 1.0)):
            o, _ = _plane(o, d, np.array([0.0, 0.0, z]), nrm)
            ok &= np.hypot(o[:, 0], o[:, 1]) <= f["radius_mm"]
            d, T, good = _refract(d, np.broadcast_to(nrm, d.shape), e1, e2)
            w, ok = w * T, ok & good
    lens = optics.lens
    if lens["kind"] == "thin":
        o, _ = _plane(o, d, np.zeros(3), np.array([0.0, 0.0, 1.0]))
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
            o, nrm, good = _sphere(o, d, cz, R, first)
            ok &= good & (np.hypot(o[:, 0], o[:, 1]) <= lens["clear_radius_mm"])
            d, T, good = _refract(d, nrm, e1, e2)
            w, ok = w * T, ok & good
    o, _ = _plane(o, d, np.array([0.0, 0.0, optics.stop_z_mm]), np.array([0.0, 0.0, 1.0]))
    p_stop = o.copy()
    ok &= np.hypot(o[:, 0] - optics.stop_centre_mm[0],
                   o[:, 1] - optics.stop_centre_mm[1]) <= optics.stop_radius_mm
    for m in optics.mirrors:
        o, nrm, good = _mirror(o, d, m)
        ok &= good
        d = d - 2 * _dot(d, nrm)[:, None] * nrm
    o, _ = _plane(o, d, optics.ccd_centre_mm, optics.ccd_normal)
    img = optics.image_um(o)
    ok &= optics.sensor.contains_um(img)
    return {"p_ccd": o, "w": np.where(ok, w, 0.0), "image_um": img, "ok": ok, "p_stop": p_stop}


def centroid_um(result: dict) -> np.ndarray:
    """The flux-weighted centroid (2,) um of the rays that reached the CCD."""
    w = result["w"]
    s = w.sum()
    if s <= 0:
        raise ValueError("no ray reached the CCD: the source is outside the field of view")
    return (result["image_um"] * w[:, None]).sum(axis=0) / s
