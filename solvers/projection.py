"""The nine-constant projection in the solvers' smooth parameters, with its analytic Jacobian.

The fits do not use (F, Dx, Dy) directly: the distortion's direction is undefined at D = 0
and its isotropic part is degenerate with F. They use instead

    V_mm = (G I + [[g1, g2], [g2, -g1]]) M(psi) w,    w = a_xy - a_z u_xy / u_z,  u = s - P,

which is exactly F (I + |D| D_hat D_hat^T) M w (virtual_bench.core.camera) with
G = F (1 + |D|/2) and g = F |D|/2 (cos 2phi, sin 2phi), phi the angle of D. It is linear in
(G, g1, g2) and smooth everywhere. `to_internal` / `from_internal` convert, and
`constants_jacobian` carries a covariance from one to the other.

Internal parameter vector (INTERNAL): Px Py Pz (mm), ax ay (rad), G g1 g2 (mm), psi (rad).
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.camera import Camera, ccd_rotation_matrix

INTERNAL = ("Px", "Py", "Pz", "ax", "ay", "G", "g1", "g2", "psi")


def to_internal(camera: Camera) -> np.ndarray:
    """(9,) internal parameters of a camera."""
    F = camera.ccd_to_pivot_mm
    D = camera.distortion
    n = float(np.hypot(*D))
    phi = np.arctan2(D[1], D[0]) if n > 0 else 0.0
    h = n / 2
    return np.array([*camera.pivot_mm, *(camera.axis_mrad * 1e-3), F * (1 + h),
                     F * h * np.cos(2 * phi), F * h * np.sin(2 * phi),
                     camera.ccd_rotation_mrad * 1e-3])


def from_internal(theta: np.ndarray, *, sensor_code: int, id: str = "BCAM") -> Camera:
    """The Camera of internal parameters theta: (9,) (D with Dx >= 0 by convention)."""
    Px, Py, Pz, ax, ay, G, g1, g2, psi = theta[:9]
    rho = float(np.hypot(g1, g2))
    F = G - rho
    n = 2 * rho / F
    phi = 0.5 * np.arctan2(g2, g1)
    return Camera(pivot_mm=[Px, Py, Pz], axis_mrad=[ax * 1e3, ay * 1e3], ccd_to_pivot_mm=F,
                  ccd_rotation_mrad=psi * 1e3, distortion=[n * np.cos(phi), n * np.sin(phi)],
                  sensor_code=sensor_code, id=id)


def constants_jacobian(theta: np.ndarray) -> np.ndarray:
    """(9, 9) d(constants in `core.constants` order) / d(internal theta[:9]), analytic.

    At D = 0 the direction of D is undefined; there the Dx, Dy rows are set to the
    limit along g1 (a covariance of D there is only indicative).
    """
    G, g1, g2 = theta[5:8]
    rho = float(np.hypot(g1, g2))
    J = np.zeros((9, 9))
    J[0, 0] = J[1, 1] = J[2, 2] = 1.0
    J[3, 3] = J[4, 4] = 1e3
    J[6, 8] = 1e3
    if rho == 0:
        J[5, 5] = 1.0
        J[7, 6] = 2.0 / G
        return J
    F = G - rho
    n = 2 * rho / F
    phi = 0.5 * np.arctan2(g2, g1)
    drho = np.array([g1, g2]) / rho
    dphi = 0.5 * np.array([-g2, g1]) / rho**2
    dn_dG = -2 * rho / F**2
    dn_drho = 2 * G / F**2
    c, s = np.cos(phi), np.sin(phi)
    J[5, 5] = 1.0
    J[5, 6:8] = -drho
    J[7, 5] = dn_dG * c
    J[8, 5] = dn_dG * s
    J[7, 6:8] = dn_drho * drho * c - n * s * dphi
    J[8, 6:8] = dn_drho * drho * s + n * c * dphi
    return J


def project(theta: np.ndarray, s_mount: np.ndarray, *, front: bool, centre_um,
            want_jacobian: bool = True):
    """Image points of sources s_mount: (N, 3) mm under internal parameters theta[:9].

    Returns (pred (N, 2) um, J_theta (N, 2, 9) um per internal unit, J_s (N, 2, 3) um/mm)
    or (pred, None, None) without the Jacobian. Same model as Camera.image_of.
    """
    Px, Py, Pz, ax, ay, G, g1, g2, psi = theta[:9]
    sgn = 1.0 if front else -1.0
    az = sgn * np.sqrt(1.0 - ax * ax - ay * ay)
    P = np.array([Px, Py, Pz])
    u = s_mount - P  # (N, 3)
    uz = u[:, 2]
    w = np.array([ax, ay]) - az * u[:, :2] / uz[:, None]  # (N, 2)
    M = ccd_rotation_matrix(psi, front)
    A = np.array([[G + g1, g2], [g2, G - g1]])
    y = w @ M.T  # M w, (N, 2)
    pred = 1000.0 * (y @ A.T) + np.asarray(centre_um)
    if not want_jacobian:
        return pred, None, None
    AM = A @ M
    N = len(s_mount)
    dw = np.zeros((N, 2, 6))  # dw / d(Px, Py, Pz, ax, ay, s...) first 5 columns; s below
    dw[:, 0, 0] = az / uz
    dw[:, 1, 1] = az / uz
    dw[:, :, 2] = -az * u[:, :2] / uz[:, None] ** 2
    daz_dax, daz_day = -ax / az, -ay / az
    dw[:, :, 3] = -daz_dax * u[:, :2] / uz[:, None]
    dw[:, 0, 3] += 1.0
    dw[:, :, 4] = -daz_day * u[:, :2] / uz[:, None]
    dw[:, 1, 4] += 1.0
    J = np.empty((N, 2, 9))
    J[:, :, :5] = 1000.0 * np.einsum("ij,njk->nik", AM, dw[:, :, :5])
    J[:, :, 5] = 1000.0 * y
    J[:, :, 6] = 1000.0 * np.stack([y[:, 0], -y[:, 1]], axis=1)
    J[:, :, 7] = 1000.0 * np.stack([y[:, 1], y[:, 0]], axis=1)
    c, s = np.cos(psi), np.sin(psi)
    dM = np.array([[-s, c], [-c, -s]]) if front else np.array([[s, c], [c, -s]])
    J[:, :, 8] = 1000.0 * w @ (A @ dM).T
    J_s = -J[:, :, :3]  # w depends on s - P only
    return pred, J, J_s
