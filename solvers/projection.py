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

import math

import numpy as np

from virtual_bench.core.camera import Camera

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
    or (pred, None, None) without the Jacobian. Same model as Camera.image_of. Written
    out in scalars and (N,) columns: the fits call it for a few dozen points at a time,
    where numpy's per-call cost, not the arithmetic, is the time.
    """
    Px, Py, Pz, ax, ay, G, g1, g2, psi = (float(v) for v in theta[:9])
    sgn = 1.0 if front else -1.0
    az = sgn * math.sqrt(1.0 - ax * ax - ay * ay)
    s_mount = np.asarray(s_mount, float)
    ux, uy, uz = s_mount[:, 0] - Px, s_mount[:, 1] - Py, s_mount[:, 2] - Pz  # (N,)
    r = az / uz
    wx, wy = ax - r * ux, ay - r * uy  # w = a_xy - a_z u_xy / u_z
    c, s = math.cos(psi), math.sin(psi)
    m00, m01, m10, m11 = (c, s, -s, c) if front else (-c, s, s, c)  # ccd_rotation_matrix
    yx, yy = m00 * wx + m01 * wy, m10 * wx + m11 * wy  # y = M w
    a00, a01, a11 = G + g1, g2, G - g1  # A, symmetric
    cx, cy = (float(v) for v in np.asarray(centre_um, float))
    pred = np.empty((len(s_mount), 2))
    pred[:, 0] = 1000.0 * (a00 * yx + a01 * yy) + cx
    pred[:, 1] = 1000.0 * (a01 * yx + a11 * yy) + cy
    if not want_jacobian:
        return pred, None, None
    k00, k01 = 1000.0 * (a00 * m00 + a01 * m10), 1000.0 * (a00 * m01 + a01 * m11)  # 1000 A M
    k10, k11 = 1000.0 * (a01 * m00 + a11 * m10), 1000.0 * (a01 * m01 + a11 * m11)
    J = np.empty((len(s_mount), 2, 9))
    J[:, 0, 0], J[:, 0, 1] = k00 * r, k01 * r  # d w / d(Px, Py) = a_z / u_z I
    J[:, 1, 0], J[:, 1, 1] = k10 * r, k11 * r
    qx, qy = ux / uz, uy / uz
    dx, dy = -r * qx, -r * qy  # d w / d Pz
    J[:, 0, 2], J[:, 1, 2] = k00 * dx + k01 * dy, k10 * dx + k11 * dy
    bx, by = ax / az, ay / az  # -d a_z / d(ax, ay)
    dx, dy = bx * qx + 1.0, bx * qy  # d w / d ax
    J[:, 0, 3], J[:, 1, 3] = k00 * dx + k01 * dy, k10 * dx + k11 * dy
    dx, dy = by * qx, by * qy + 1.0  # d w / d ay
    J[:, 0, 4], J[:, 1, 4] = k00 * dx + k01 * dy, k10 * dx + k11 * dy
    J[:, 0, 5], J[:, 1, 5] = 1000.0 * yx, 1000.0 * yy  # d / d G
    J[:, 0, 6], J[:, 1, 6] = 1000.0 * yx, -1000.0 * yy  # d / d g1
    J[:, 0, 7], J[:, 1, 7] = 1000.0 * yy, 1000.0 * yx  # d / d g2
    d00, d01, d10, d11 = (-s, c, -c, -s) if front else (s, c, c, -s)  # dM / dpsi
    e00, e01 = 1000.0 * (a00 * d00 + a01 * d10), 1000.0 * (a00 * d01 + a01 * d11)
    e10, e11 = 1000.0 * (a01 * d00 + a11 * d10), 1000.0 * (a01 * d01 + a11 * d11)
    J[:, 0, 8], J[:, 1, 8] = e00 * wx + e01 * wy, e10 * wx + e11 * wy
    return pred, J, -J[:, :, :3]
