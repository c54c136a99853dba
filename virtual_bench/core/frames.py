"""Frames and rigid transforms: the mount ("BCAM") frame from three ball centres.

Order of calls: `mount_frame(cone, slot, flat)` gives `T_global_mount`; then
`T_global_mount.apply(p_mount)` maps mount points to global and
`T_global_mount.inverse().apply(p_global)` maps them back.

Conventions (SPEC 2.1): lengths in mm; `T_a_b` maps b coordinates to a coordinates.
This module does not know about cameras or images.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Rotation of the mount axes about y, half the angle the balls make (SPEC 2.1), rad.
BALL_HALF_ANGLE_RAD = 0.5596 / 2


def unit(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis. v: (..., 3). Raises on a zero vector."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("cannot normalise a zero-length vector")
    return v / n


@dataclass(frozen=True)
class Transform:
    """A rigid transform p_a = R @ p_b + t, named T_a_b by its users.

    R: (3, 3) rotation, columns are the b axes expressed in a.
    t: (3,) origin of b expressed in a, mm.
    """

    R: np.ndarray
    t: np.ndarray

    def apply(self, p_b: np.ndarray) -> np.ndarray:
        """Map points p_b: (..., 3) to p_a: (..., 3)."""
        return np.asarray(p_b, dtype=float) @ self.R.T + self.t

    def apply_vector(self, v_b: np.ndarray) -> np.ndarray:
        """Rotate directions v_b: (..., 3) into a (no translation)."""
        return np.asarray(v_b, dtype=float) @ self.R.T

    def inverse(self) -> "Transform":
        """T_b_a from T_a_b."""
        return Transform(self.R.T.copy(), -self.R.T @ self.t)

    def compose(self, other: "Transform") -> "Transform":
        """self * other: if self is T_a_b and other T_b_c, returns T_a_c."""
        return Transform(self.R @ other.R, self.R @ other.t + self.t)


def mount_frame(cone: np.ndarray, slot: np.ndarray, flat: np.ndarray) -> Transform:
    """T_global_mount from the global centres of the cone, slot and flat balls.

    cone, slot, flat: (3,) mm. Implements SPEC 2.1 exactly: y normal to the ball plane,
    z from between the slot and flat balls towards the cone ball, origin at the cone ball.
    It does not check that the balls are a plausible BCAM mount, only that they are
    not collinear.
    """
    R, t = mount_frames_batch(cone, slot, flat)
    return Transform(R[0], t[0])


def mount_frames_batch(cone: np.ndarray, slot: np.ndarray, flat: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`mount_frame` of n ball sets at once, the same floats: cone, slot, flat (n, 3) or
    (3,) mm; returns R (n, 3, 3) and t (n, 3) of each T_global_mount. Raises ValueError
    where any set's balls coincide or are collinear."""
    cone, slot, flat = (np.asarray(b, dtype=float).reshape(-1, 3) for b in (cone, slot, flat))
    for name, b in (("slot", slot), ("flat", flat)):
        if np.any(np.linalg.norm(b - cone, axis=-1) < 1e-9):
            raise ValueError(f"the {name} ball coincides with the cone ball: no mount frame")
    cs = unit(slot - cone)
    cf = unit(flat - cone)
    normal = np.cross(cf, cs)
    if np.any(np.linalg.norm(normal, axis=-1) < 1e-9):
        raise ValueError("the three balls are collinear: no mount frame")
    y = unit(normal)
    cs_n = unit(np.cross(cs, y))
    a = BALL_HALF_ANGLE_RAD
    z = unit(-np.cos(a) * cs - np.sin(a) * cs_n)
    x = unit(np.cross(y, z))
    return np.stack([x, y, z], axis=-1), cone.copy()  # R's columns: the mount's axes


def balls_for_frame(T_global_mount: Transform, *, ball_distance_mm: float = 40.0
                    ) -> np.ndarray:
    """Ball centres (cone, slot, flat) whose `mount_frame` is exactly T_global_mount.

    Returns (3, 3) rows cone, slot, flat in global mm. The slot and flat balls lie in the
    mount's y = 0 plane, ball_distance_mm from the cone ball, at +-BALL_HALF_ANGLE_RAD
    about -z. Used to build benches; the inverse of `mount_frame`.
    """
    a = BALL_HALF_ANGLE_RAD
    p_mount = np.array([[0.0, 0.0, 0.0],
                        [-np.sin(a), 0.0, -np.cos(a)],
                        [np.sin(a), 0.0, -np.cos(a)]])  # (3, 3)
    p_mount[1:] *= ball_distance_mm
    return T_global_mount.apply(p_mount)


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) right-handed rotation by angle_rad about the direction axis: (3,)."""
    k = unit(np.asarray(axis, dtype=float))
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def small_rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    """(3, 3) rotation Rz(rz) @ Ry(ry) @ Rx(rx), angles in rad: each factor the same
    floats as `rotation_about` gives for its axis (written out: the fits call this in
    their inner loops)."""
    return _axis_rotation(2, rz) @ _axis_rotation(1, ry) @ _axis_rotation(0, rx)


_AXIS_PLANES = ((1, 2), (2, 0), (0, 1))  # axis -> (i, j): R[j, i] = sin, R[i, j] = -sin


def _axis_rotation(axis: int, angle_rad: float) -> np.ndarray:
    """(3, 3) `rotation_about` the unit axis (0 x, 1 y, 2 z), term by term as it sums
    I + sin K + (1 - cos) K K (so bit for bit the same)."""
    i, j = _AXIS_PLANES[axis]
    s, one_c = np.sin(angle_rad), 1 - np.cos(angle_rad)
    R = np.eye(3)
    R[i, i] = R[j, j] = 1 - one_c
    R[j, i], R[i, j] = s, -s
    return R
