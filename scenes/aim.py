"""Rays from point sources aimed at chosen points of the stop, with their light's weights:
the exact quadrature of a point source's spot (the truth's route B) and the rays of its
wavefront (`scenes.diffraction`).

Order of calls: `aimed_rays(optics, p_sources_optics, stop_xy_mm, weights=...)` -> a ray
dict for `scenes.reference.trace_reference` (rays start at the sources), with "w" the
light each carries and "stop_xy" where each crosses the stop's plane; `disk_nodes` gives
stop points and weights of a polar Gauss quadrature of the stop.

A ray is found by quasi-Newton iteration on its point e in the lens plane (z = 0): the
source-to-e direction is traced through the filter and the lens (`trace_front`) and e
moved by the inverse of d(stop point)/de, estimated once per source at the stop's centre.
Its weight is the flux of a Lambertian point source through the stop's area element:
cos(source) cos(e) / r^2 |de / d(stop point)| (the last from the converged rays, by
finite differences) times the quadrature weight; the Fresnel transmittance is the
tracer's. It does not clip: a target outside the stop is aimed at all the same.
"""
from __future__ import annotations

import numpy as np

from .first_order import disk_quadrature
from .optics import Optics
from .reference import trace_front

#: Step (mm) of the finite differences on the lens plane.
STEP_MM = 1e-4
ITERATIONS = 4


def disk_nodes(optics: Optics, n_r: int = 12, n_phi: int = 24
               ) -> tuple[np.ndarray, np.ndarray]:
    """Points (K, 2) mm on the stop (optics x, y) and weights (K,) (sum: the stop's area)
    of a polar Gauss quadrature of the stop (exact for smooth integrands' low orders)."""
    pts, w = disk_quadrature(n_r, n_phi)
    r = optics.stop_radius_mm
    return optics.stop_centre_mm + r * pts, w * np.pi * r * r


def _stop_hits(optics, p_src, e):
    """Stop-plane points (S, K, 2) of rays from p_src (S, 3) through lens-plane e (S, K, 2)."""
    S, K = e.shape[:2]
    o = np.repeat(p_src, K, axis=0)
    tgt = np.concatenate([e.reshape(-1, 2), np.zeros((S * K, 1))], axis=1)
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = trace_front(optics, o, d, np.ones(S * K))
    return f["o"][:, :2].reshape(S, K, 2)


def _jacobian(optics, p_src, e):
    """d(stop point)/de (S, K, 2, 2) by forward differences."""
    s0 = _stop_hits(optics, p_src, e)
    cols = [(_stop_hits(optics, p_src, e + STEP_MM * np.array(u)) - s0) / STEP_MM
            for u in ((1.0, 0.0), (0.0, 1.0))]
    return np.stack(cols, axis=-1), s0


def centre_jacobian_inverse(optics: Optics, p_sources_optics: np.ndarray) -> np.ndarray:
    """(S, 2, 2) the inverse of d(stop point)/de for each source (S, 3) at the straight
    line to the stop's centre: the quasi-Newton matrix of `aimed_rays`, which a caller
    aiming the same sources several times may compute once and give it (jinv)."""
    p = np.atleast_2d(np.asarray(p_sources_optics, float))  # (S, 3)
    k = (p[:, 2] / (p[:, 2] - optics.stop_z_mm))[:, None, None]  # (S, 1, 1)
    c = np.asarray(optics.stop_centre_mm)[None, None]
    Jc, _ = _jacobian(optics, p, p[:, None, :2] + (c - p[:, None, :2]) * k)
    return np.linalg.inv(Jc[:, 0])


def aimed_rays(optics: Optics, p_sources_optics: np.ndarray, stop_xy_mm: np.ndarray, *,
               weights: np.ndarray | None = None, source_normal=(0.0, 0.0, 1.0),
               start_e: np.ndarray | None = None, iterations: int = ITERATIONS,
               flux: bool = True, jinv: np.ndarray | None = None) -> dict:
    """Rays from each source (S, 3), optics frame, through each stop point (K, 2).

    weights: (K,) quadrature weights of the stop points (default 1). start_e: (S, K, 2)
    lens-plane points to start the iteration from (default: the straight lines), e.g. the
    "e" of rays aimed at nearby targets, with fewer iterations. flux=False: "w" is 1 (the
    Jacobian the flux needs is not computed). jinv: `centre_jacobian_inverse` of these
    sources when known (the same rays). Returns {"o": (S*K, 3) the sources, "d":
    (S*K, 3) unit, "w": (S*K,) the flux each carries (module docstring, without Fresnel),
    "stop_xy": (S*K, 2) where each crosses the stop's plane, "e": (S, K, 2) the rays'
    lens-plane points, "miss_mm": the largest distance from its target}. Source-major
    order."""
    p = np.atleast_2d(np.asarray(p_sources_optics, float))  # (S, 3)
    tgt = np.asarray(stop_xy_mm, float)  # (K, 2)
    S, K = len(p), len(tgt)
    # first guess: the straight line from the source to the target, in the lens plane
    k = (p[:, 2] / (p[:, 2] - optics.stop_z_mm))[:, None, None]  # (S, 1, 1)
    e = p[:, None, :2] + (tgt[None] - p[:, None, :2]) * k if start_e is None \
        else np.array(start_e, float)  # (S, K, 2)
    Jinv = centre_jacobian_inverse(optics, p) if jinv is None else jinv  # (S, 2, 2)
    for _ in range(iterations):
        s = _stop_hits(optics, p, e)
        e = e + np.einsum("sij,skj->ski", Jinv, tgt[None] - s)
    if flux:
        J, s = _jacobian(optics, p, e)
    else:
        s = _stop_hits(optics, p, e)
    o = np.repeat(p, K, axis=0)
    pe = np.concatenate([e.reshape(-1, 2), np.zeros((S * K, 1))], axis=1)
    d = pe - o
    r2 = np.einsum("ij,ij->i", d, d)
    d /= np.sqrt(r2)[:, None]
    if flux:
        n = np.asarray(source_normal, float)
        w = np.abs(d @ n) * np.abs(d[:, 2]) / r2 / np.abs(np.linalg.det(J)).reshape(-1)
    else:
        w = np.ones(S * K)
    if weights is not None:
        w = w * np.tile(np.asarray(weights, float), S)
    return {"o": o, "d": d, "w": w, "stop_xy": s.reshape(-1, 2), "e": e,
            "miss_mm": float(np.abs(s - tgt[None]).max())}
