"""The nine constants of any bench's camera by first-order theory (the truth's route A).

Order of calls: `first_order_camera(optics, ranges_mm=...)` -> `FirstOrder` (the Camera,
the linear chief-ray map q = q0 + J t it came from, and the pupil's astigmatism).

The camera is traced as a paraxial system in the unfolded frame: positions x (2,) and
reduced slopes u = n dx/dl along the unfolded path l (l = -z from the lens centre), as
5-vectors (x, u, 1) through 5 x 5 affine matrices. The filter's faces and the lens are
thin phase screens at their vertices (a refracting face adds (n2 - n1) grad f; the
filter's wedge is its front face's linear sag). Each mirror is its built plane (tilt and
decentre exact) with the figure to first order in the reflection law (`_MirrorSurface`:
this holds the Coddington powers P_s = 2 kappa cos(theta), P_t = 2 kappa / cos(theta)
of a sphere of curvature kappa at incidence theta, the image's turn under a tilt about
an axis that leans along the beam, the lever arm of the 45-degree plane, the shift of a
raised surface). Every surface acts through the mean over the beam's footprint (rays of
one source through the stop's disk) about the chief ray of the field's centre, so a
figure that is not quadratic acts through its slope and curvature there; the map is
found at each of the bench's ranges (the footprint changes with range). The entrance
pupil is the stop's centre imaged back through the filter and the lens. The chief ray
then maps the direction t = u_xy / u_z of a source seen from the pupil to the image q
(mm from the sensor's centre) linearly, q = q0(R) + J(R) t at range R, which is exactly
the nine-constant model with a = unit(-J^-1 q0, 1), K = -J / a_z = F (I + |D| D D^T)
M(psi) (a polar decomposition) and the pivot moved from the pupil by what J(R) = J (1 +
dz / R) and q0(R) = q0 + d / R say.

What it leaves out (the model error of `scenes.truth` holds it): third-order
aberrations of the lens (coma moves a centroid in proportion to the field), the
curvature of the figures' slope over the field, the astigmatism of the entrance pupil
(a figured filter plate), the light's weighting over the pupil. Front-facing cameras
only. It traces no rays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import sqrtm

from virtual_bench.core.camera import Camera

from .optics import Mirror, Optics

#: Polar quadrature of the unit disk (uniform weight): radial Gauss-Legendre in r^2.
_R_NODES, _PHI_NODES = 6, 12


def disk_quadrature(n_r: int = _R_NODES, n_phi: int = _PHI_NODES
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Points (K, 2) and weights (K,) (sum 1) of the unit disk, uniform weight: exact for
    polynomials of degree < 2 n_r in r^2 and of angular order < n_phi."""
    g, gw = np.polynomial.legendre.leggauss(n_r)
    r = np.sqrt((g + 1) / 2)
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    R, PHI = np.meshgrid(r, phi, indexing="ij")
    pts = np.stack([(R * np.cos(PHI)).ravel(), (R * np.sin(PHI)).ravel()], axis=1)
    w = np.repeat(gw / 2, n_phi) / n_phi
    return pts, w


def _prop(length_mm: float, index: float = 1.0) -> np.ndarray:
    M = np.eye(5)
    M[0, 2] = M[1, 3] = length_mm / index
    return M


def _screen(H_phase: np.ndarray, g_phase: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """u' = u + g + H (x - x0): a phase screen linearised about x0 (H, g of the phase)."""
    M = np.eye(5)
    M[2:4, 0:2] = H_phase
    M[2:4, 4] = g_phase - H_phase @ x0
    return M


@dataclass
class _Surface:
    """A surface as the theory sees it: its vertex along l, the indices before and
    after it, and its phase's slope and curvature at beam point x (unfolded x, y)."""

    l_mm: float
    n1: float
    n2: float
    slope_hessian: object  # x (K, 2) -> (grad (K, 2), hessian (K, 2, 2)) of the phase

    def screen(self, x0: np.ndarray, beam, nodes, u0=None) -> np.ndarray:
        """The surface's affine matrix (5, 5), linearised about the chief ray at x0 (2,)
        (its slope u0 unused), its phase averaged over the beam's footprint: beam =
        (radius mm, du/dx of the converging beam, unused)."""
        pts, w = nodes
        g, H = self.slope_hessian(x0 + beam[0] * pts)
        return _screen(np.einsum("k,kij->ij", w, H), w @ g, x0)


def _face_phase(face, dn: float):
    """Phase (n2 - n1) f of a filter face of sag f along +z (beam x, y = its a, b)."""
    def slope_hessian(x):
        _, fa, fb = face.figure.sag(x[:, 0], x[:, 1])
        haa, hab, hbb = face.figure.hessian(x[:, 0], x[:, 1])
        # the wedge: the face's normal tilted by n_t = n[:2] / n_z is the sag -n_t . x
        nt = -face.n[:2] / face.n[2]
        g = dn * (np.stack([fa, fb], axis=1) + nt)
        H = dn * np.stack([np.stack([haa, hab], -1), np.stack([hab, hbb], -1)], -2)
        return g, H
    return slope_hessian


@dataclass
class _MirrorSurface:
    """A mirror as the theory sees it, at l_mm in the unfolded frame: the built mirror's
    plane (tilted and decentred: exact) with its figure as a sag delta over it, to first
    order in delta; the unfolded frame is the nominal mirrors' (the CCD is where the
    design puts it).

    A ray (x, u) of the unfolded frame, at the screen plane, meets the mirror's 45-degree
    plane further along (the lever arm), where the sag turns its direction by the first
    order of the reflection law, d' = R d - 2 [(d . dN) n + (d . n) dN] with dN = -grad
    delta (this holds the Coddington powers P_s = 2 kappa cos(theta), P_t = 2 kappa /
    cos(theta), and the image's turn about the beam that a tilt about v gives), and
    moves it by 2 delta n (a surface standing delta out towards the light); the ray is
    then unfolded and taken back to the screen plane. The screen is the mean of this over
    the beam's footprint (rays x_c + r q, u_c + k r q over the unit disk q: a converging
    beam of radius r), linearised about the chief ray (x_c, u_c) by central differences.
    fold_before maps unfolded points to the real space before the mirror, unfold the
    real space after it to the unfolded frame (3, 4 affine)."""

    l_mm: float
    m: Mirror
    fold_before: np.ndarray  # (3, 4)
    unfold_after: np.ndarray  # (3, 4)
    n1: float = 1.0
    n2: float = 1.0

    def act(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays at the screen plane, x, u (K, 2) -> after the mirror, (K, 2) each."""
        pl, K = self.m.plane, len(x)
        p_v = np.column_stack([x, np.full(K, -self.l_mm)])
        d_v = np.column_stack([u, -np.ones(K)])
        F, U = self.fold_before, self.unfold_after
        p, d = p_v @ F[:, :3].T + F[:, 3], d_v @ F[:, :3].T  # the real ray before it
        t = ((pl.centre - p) @ pl.n) / (d @ pl.n)
        h = p + t[:, None] * d  # where it meets the built mirror's plane
        delta, za, zb = pl.figure.sag(*pl.local(h))
        dN = -(za[:, None] * pl.u + zb[:, None] * pl.v)
        dn = (d @ pl.n)[:, None]
        d_out = d - 2 * dn * pl.n - 2 * ((d * dN).sum(1)[:, None] * pl.n + dn * dN)
        p_out = h + 2 * delta[:, None] * pl.n
        q, e = p_out @ U[:, :3].T + U[:, 3], d_out @ U[:, :3].T  # unfolded again
        s = (-self.l_mm - q[:, 2]) / e[:, 2]
        x_out = q[:, :2] + s[:, None] * e[:, :2]
        return x_out, e[:, :2] / -e[:, 2:3]

    def screen(self, x0: np.ndarray, beam, nodes, u0=None) -> np.ndarray:
        """The affine matrix (5, 5) of the footprint's mean action, about the chief ray
        at x0 (2,) with slope u0 (2,); beam = (radius mm, k = du / dx of the beam)."""
        pts, w = nodes
        r, k = beam
        u0 = np.zeros(2) if u0 is None else np.asarray(u0, float)

        def mean_out(state):
            xo, uo = self.act(state[:2] + r * pts, state[2:] + k * r * pts)
            return np.concatenate([w @ (xo - r * pts), w @ (uo - k * r * pts)])
        X0, h = np.concatenate([x0, u0]), 1e-3  # (mm, rad) central differences
        cols = [(mean_out(X0 + h * e) - mean_out(X0 - h * e)) / (2 * h) for e in np.eye(4)]
        M = np.eye(5)
        M[:4, :4] = np.column_stack(cols)
        M[:4, 4] = mean_out(X0) - M[:4, :4] @ X0
        return M


def _lens_surfaces(optics: Optics) -> list:
    lens = optics.lens
    if lens["kind"] == "thin":
        f = lens["focal_length_mm"]
        return [_Surface(0.0, 1.0, 1.0, lambda x: (-x / f, np.broadcast_to(
            -np.eye(2) / f, (len(x), 2, 2))))]
    h, n = lens["centre_thickness_mm"] / 2, lens["index"]
    R1, R2 = lens["radius_front_mm"], lens["radius_back_mm"]
    # front vertex at z = +h, sag f = -r^2 / 2 R1 along +z; back at z = -h, f = +r^2 / 2 R2
    return [_Surface(-h, 1.0, n, lambda x: ((n - 1) * -x / R1, np.broadcast_to(
                (n - 1) * -np.eye(2) / R1, (len(x), 2, 2)))),
            _Surface(h, n, 1.0, lambda x: ((1 - n) * x / R2, np.broadcast_to(
                (1 - n) * np.eye(2) / R2, (len(x), 2, 2))))]


def front_surfaces(optics: Optics) -> list:
    """The surfaces before the stop, in order along l (filter faces, lens)."""
    out = []
    f = optics.filter
    if f is not None:
        out += [_Surface(-f["z_front_mm"], 1.0, f["index"], _face_phase(f["front"], f["index"] - 1)),
                _Surface(-f["z_back_mm"], f["index"], 1.0, _face_phase(f["back"], 1 - f["index"]))]
    return out + _lens_surfaces(optics)


def _reflection(m: Mirror) -> np.ndarray:
    """(3, 4) affine reflection through m's nominal plane."""
    R = np.eye(3) - 2 * np.outer(m.n, m.n)
    return np.column_stack([R, 2 * (m.centre @ m.n) * m.n])


def _compose(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(3, 4) affine A after B."""
    return np.column_stack([A[:, :3] @ B[:, :3], A[:, :3] @ B[:, 3] + A[:, 3]])


def back_surfaces(optics: Optics) -> list:
    """The two mirrors in the unfolded frame, in order along l, with the affine maps
    between the unfolded frame and the real space before and after each."""
    out, unfold = [], np.column_stack([np.eye(3), np.zeros(3)])  # real -> unfolded
    for m in optics.mirrors:
        c = unfold[:, :3] @ m.centre + unfold[:, 3]
        fold = np.column_stack([unfold[:, :3].T, -unfold[:, :3].T @ unfold[:, 3]])
        unfold = _compose(unfold, _reflection(m))
        out.append(_MirrorSurface(-c[2], m, fold, unfold.copy()))
    return out


def _chain(surfaces, l_from, l_to, x0s, beams, nodes, n_from=1.0, u0s=None) -> np.ndarray:
    """The affine matrix (5, 5) from plane l_from to l_to through surfaces."""
    M, l, n = np.eye(5), l_from, n_from
    u0s = [None] * len(surfaces) if u0s is None else u0s
    for s, x0, beam, u0 in zip(surfaces, x0s, beams, u0s):
        M = s.screen(x0, beam, nodes, u0) @ _prop(s.l_mm - l, n) @ M
        l, n = s.l_mm, s.n2
    return _prop(l_to - l, n) @ M


@dataclass
class FirstOrder:
    """Route A's result: the camera, its linear map q = q0 + J t (mm), the entrance
    pupil's astigmatism (mm between its x and y foci) and the pupil's position (3,)."""

    camera: Camera
    q0_mm: np.ndarray     # (2,)
    J_mm: np.ndarray      # (2, 2)
    pupil_astigmatism_mm: float


def _footprints(optics: Optics, fronts, backs, ranges_mm) -> list:
    """[(front beams, back beams)] per range: the beam at each surface, (radius mm, du/dx)
    of the marginal ray of an on-axis source at that range through the stop's rim."""
    l_stop, l_first = -optics.stop_z_mm, fronts[0].l_mm - 1.0
    point = (np.zeros((1, 2)), np.ones(1))
    out = []
    for R in ranges_mm:
        Mf = _chain(fronts, l_first, l_stop, [np.zeros(2)] * len(fronts),
                    [(0.0, 0.0)] * len(fronts), point)
        s = optics.stop_radius_mm / (Mf[0, 0] * (R + l_first) + Mf[0, 2])
        X, radii = np.array([s * (R + l_first), 0.0, s, 0.0, 0.0]), []
        l, n = l_first, 1.0
        for surf in fronts + backs:
            if surf is backs[0]:
                X, l, n = _prop(l_stop - l, n) @ X, l_stop, 1.0
            X = _prop(surf.l_mm - l, n) @ X
            radii.append((abs(X[0]), X[2] / X[0]))
            X = surf.screen(np.zeros(2), (0.0, 0.0), point) @ X
            X[4] = 0.0
            l, n = surf.l_mm, surf.n2
        out.append((radii[:len(fronts)], radii[len(fronts):]))
    return out


def _map(optics, fronts, backs, radii, x0f, u0f, x0b, u0b, nodes) -> dict:
    """The chief ray's first-order map at one range (footprint radii for it): the
    entrance pupil, q0 (2,) and J (2, 2) of q = q0 + J t (mm), and the front group."""
    l_stop, l_ccd = -optics.stop_z_mm, -optics.ccd_virtual_mm[2]
    l_first = fronts[0].l_mm - 1.0
    b = np.asarray(optics.stop_centre_mm, float)
    E = np.array([optics.ccd_ex[:2], optics.ccd_ey[:2]])
    Mf = _chain(fronts, l_first, l_stop, x0f, radii[0], nodes, u0s=u0f)
    Mb = _chain(backs, l_stop, l_ccd, x0b, radii[1], nodes, u0s=u0b)
    A, B, c = Mf[0:2, 0:2], Mf[0:2, 2:4], Mf[0:2, 4]
    C, D, e = Mf[2:4, 0:2], Mf[2:4, 2:4], Mf[2:4, 4]
    Ai = np.linalg.inv(A)
    u0, du_ds = C @ Ai @ (b - c) + e, D - C @ Ai @ B  # stop slope = u0 + du_ds s_o
    xc0 = Mb[0:2, 0:2] @ b + Mb[0:2, 2:4] @ u0 + Mb[0:2, 4]
    AiB = Ai @ B
    return {"q0": E @ (xc0 - optics.ccd_virtual_mm[:2]),
            "J": -E @ Mb[0:2, 2:4] @ du_ds,  # dq / dt, s_o = -t
            "pupil": np.array([*(Ai @ (b - c)), -(l_first + np.trace(AiB) / 2)]),
            "astigmatism": float(np.ptp(np.linalg.eigvals(AiB).real)),
            "x_o": lambda s_o: Ai @ (b - c - B @ s_o), "u_stop": lambda s_o: u0 + du_ds @ s_o,
            "l_first": l_first, "l_stop": l_stop, "b": b}


def first_order_camera(optics: Optics, *, ranges_mm=(1200.0, 2600.0), iterations: int = 3
                       ) -> FirstOrder:
    """The first-order camera of optics (module docstring). ranges_mm: the distances of
    the sources from the pivot (the bench's). The map is found at each range (a figure
    that is not quadratic acts through the beam's footprint, which changes with range);
    J(R) = J_inf (1 + dz / R) and q0(R) = c + d / R over the ranges then give the pivot's
    shift (dz, and d) from the entrance pupil: the pinhole model's own range dependence."""
    nodes = disk_quadrature()
    fronts, backs = front_surfaces(optics), back_surfaces(optics)
    x0f, x0b = [np.zeros(2)] * len(fronts), [np.zeros(2)] * len(backs)
    u0f, u0b = list(x0f), list(x0b)
    radii = _footprints(optics, fronts, backs, ranges_mm)
    for _ in range(iterations):
        maps = [_map(optics, fronts, backs, r, x0f, u0f, x0b, u0b, nodes) for r in radii]
        J = np.mean([m["J"] for m in maps], axis=0)
        t_a = -np.linalg.solve(J, np.mean([m["q0"] for m in maps], axis=0))
        # the chief ray of the field's centre at every surface: the expansion points
        m, s_o = maps[0], -t_a
        x0f, u0f = _positions(fronts, m["l_first"], np.array([*m["x_o"](s_o), *s_o, 1.0]),
                              x0f, u0f, radii[0][0], nodes)
        x0b, u0b = _positions(backs, m["l_stop"], np.array([*m["b"], *m["u_stop"](s_o), 1.0]),
                              x0b, u0b, radii[0][1], nodes)
    pupil = np.mean([m["pupil"] for m in maps], axis=0)
    inv_r = 1.0 / np.asarray(ranges_mm, float)
    X = np.column_stack([np.ones_like(inv_r), inv_r])  # (n_ranges, 2)
    Jc = np.linalg.lstsq(X, np.stack([m["J"].ravel() for m in maps]), rcond=None)[0]
    qc = np.linalg.lstsq(X, np.stack([m["q0"] for m in maps]), rcond=None)[0]
    if len(set(ranges_mm)) < 2:
        Jc[1], qc[1] = 0.0, 0.0
    J_inf, G = Jc[0].reshape(2, 2), Jc[1].reshape(2, 2)
    dz = float(np.sum(J_inf * G) / np.sum(J_inf * J_inf))
    t_a = -np.linalg.solve(J_inf, qc[0])
    d_xy = -np.linalg.solve(J_inf, qc[1])
    P_optics = pupil + np.array([*d_xy, dz])
    a = np.array([*t_a, 1.0]) / np.linalg.norm([*t_a, 1.0])
    cam = camera_from_map(optics.lens_mount_mm + P_optics, a, -J_inf / a[2],
                          sensor_code=optics.sensor.code, id=optics.camera_id)
    return FirstOrder(cam, qc[0], J_inf, float(np.mean([m["astigmatism"] for m in maps])))


def _positions(surfaces, l_from, X, x0s, u0s, radii, nodes) -> tuple[list, list]:
    """The chief ray's x (2,) and slope u (2,) arriving at each surface (its surfaces
    linearised about x0s, u0s)."""
    xs, us, l, n = [], [], l_from, 1.0
    for s, x0, u0, beam in zip(surfaces, x0s, u0s, radii):
        X = _prop(s.l_mm - l, n) @ X
        xs.append(X[:2].copy())
        us.append(X[2:4].copy())
        X = s.screen(x0, beam, nodes, u0) @ X
        l, n = s.l_mm, s.n2
    return xs, us


def camera_from_map(pivot_mount_mm: np.ndarray, axis: np.ndarray, K: np.ndarray, *,
                    sensor_code: int, id: str) -> Camera:
    """The Camera of a pivot (3,), a unit axis (3,) and the map K (2, 2) mm (image mm =
    K w, w = a_xy - a_z u_xy / u_z): K = A M(psi) with A = F (I + |D| D D^T) symmetric
    (a polar decomposition), D along A's larger eigenvalue's vector, Dx >= 0."""
    if sensor_code < 0:
        raise ValueError("camera_from_map: front-facing cameras only (sensor code > 0)")
    A = np.real(sqrtm(K @ K.T))
    M = np.linalg.solve(A, K)
    psi = np.arctan2(M[0, 1], M[0, 0])
    lam, vec = np.linalg.eigh(A)
    F, n = lam[0], lam[1] / lam[0] - 1
    d = vec[:, 1] * (1 if vec[0, 1] >= 0 else -1)
    return Camera(pivot_mm=pivot_mount_mm, axis_mrad=axis[:2] * 1e3, ccd_to_pivot_mm=F,
                  ccd_rotation_mrad=psi * 1e3, distortion=n * d, sensor_code=sensor_code,
                  id=id)
