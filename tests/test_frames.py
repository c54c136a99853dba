"""The mount frame of SPEC 2.1, checked against its definition."""
import numpy as np
from hypothesis import given, settings, strategies as st

from virtual_bench.core.frames import BALL_HALF_ANGLE_RAD, Transform, balls_for_frame, mount_frame, small_rotation

coord = st.floats(-200, 200, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(coord, min_size=9, max_size=9))
def test_mount_frame_orthonormal_right_handed(v):
    cone, slot, flat = np.array(v).reshape(3, 3)
    cs, cf = slot - cone, flat - cone
    if min(np.linalg.norm(cs), np.linalg.norm(cf)) < 1 or np.linalg.norm(
            np.cross(cs / np.linalg.norm(cs), cf / np.linalg.norm(cf))) < 1e-2:
        return  # nearly collinear balls: no frame to speak of
    T = mount_frame(cone, slot, flat)
    R = T.R
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    x, y, z = R.T
    # y is normal to the plane of the balls
    assert abs(y @ cs) < 1e-9 * np.linalg.norm(cs) and abs(y @ cf) < 1e-9 * np.linalg.norm(cf)
    # z makes the angle a with -cs, inside the ball plane, turned towards the flat ball side
    cs_u = cs / np.linalg.norm(cs)
    assert np.isclose(-z @ cs_u, np.cos(BALL_HALF_ANGLE_RAD))
    assert np.allclose(T.t, cone)
    # the cone ball is the origin; the slot and flat balls lie behind it (negative z)
    p = T.inverse().apply(np.array([slot, flat]))
    assert np.all(np.abs(p[:, 1]) < 1e-9)


def test_symmetric_balls_give_z_between_slot_and_flat():
    a = BALL_HALF_ANGLE_RAD
    cone = np.zeros(3)
    slot = 40 * np.array([-np.sin(a), 0, -np.cos(a)])
    flat = 40 * np.array([np.sin(a), 0, -np.cos(a)])
    T = mount_frame(cone, slot, flat)
    assert np.allclose(T.R, np.eye(3), atol=1e-12)


def test_balls_for_frame_inverts_mount_frame(rng):
    R = small_rotation(*rng.normal(0, 0.5, 3))
    T = Transform(R, rng.normal(0, 50, 3))
    T2 = mount_frame(*balls_for_frame(T))
    assert np.allclose(T2.R, T.R, atol=1e-12) and np.allclose(T2.t, T.t)
    p = rng.normal(0, 100, (5, 3))
    assert np.allclose(T.inverse().apply(T.apply(p)), p)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-3, 3, allow_nan=False), min_size=3, max_size=3),
       st.integers(-9, 0))
def test_small_rotation_is_the_product_of_rotations_about_the_axes(angles, exponent):
    """Written out for speed, it gives the floats of Rz @ Ry @ Rx by `rotation_about`."""
    from virtual_bench.core.frames import rotation_about
    a = np.array(angles) * 10.0 ** exponent
    want = (rotation_about([0, 0, 1], a[2]) @ rotation_about([0, 1, 0], a[1])
            @ rotation_about([1, 0, 0], a[0]))
    got = small_rotation(*a)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


def test_apparatus_shares_its_balls_frames_and_they_cannot_be_changed():
    """Apparatus of the same balls share their mount frames (core.apparatus.mount_frames,
    kept: a budget builds many), read-only; other balls get their own, as computed."""
    import pytest

    from virtual_bench.core.apparatus import Apparatus
    from virtual_bench.core.note_bench import note_apparatus
    app = note_apparatus()
    again = Apparatus(balls_global=app.balls_global.copy(), ranges_z_mm=app.ranges_z_mm,
                      sources_xy_mm=app.sources_xy_mm + 0.1)
    assert again.frames is app.frames
    with pytest.raises(ValueError):
        again.T_global_mount(0).t[0] = 1.0
    moved = app.balls_global.copy()
    moved[2, 1, 0] += 0.01
    other = Apparatus(balls_global=moved, ranges_z_mm=app.ranges_z_mm,
                      sources_xy_mm=app.sources_xy_mm)
    T = mount_frame(*moved[2])
    assert other.frames is not app.frames
    assert np.array_equal(other.T_global_mount(2).R, T.R)
    assert not np.array_equal(other.T_global_mount(2).R, app.T_global_mount(2).R)
