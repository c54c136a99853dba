"""The nine-constant camera: projections, distortion, camera strings (SPEC 2.3)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from virtual_bench.core.camera import Camera, distort, undistort
from virtual_bench.core.sensors import ICX424, TC255P, sensor_for_code


def random_camera(rng, code=None):
    code = code if code is not None else int(rng.choice([1, 2, -1, -2]))
    return Camera(pivot_mm=rng.normal([10, 17, -16], [5, 5, 5]),
                  axis_mrad=rng.normal(0, 20, 2), ccd_to_pivot_mm=rng.uniform(50, 200),
                  ccd_rotation_mrad=rng.normal(0, 50), distortion=rng.normal(0, 5e-3, 2),
                  sensor_code=code)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_image_of_and_bearing_invert_each_other(seed):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng)
    s = 1.0 if cam.front_facing else -1.0
    p = cam.pivot_mm + np.column_stack([rng.normal(0, 100, 20), rng.normal(0, 100, 20),
                                        s * rng.uniform(500, 20000, 20)])  # (20, 3)
    img = cam.image_of(p)
    origin, d = cam.bearing(img)
    # the source lies on the line: distance from p to the line through origin along d
    v = p - origin
    dist = np.linalg.norm(v - np.sum(v * d, axis=1, keepdims=True) * d, axis=1)
    assert np.all(dist < 1e-9 * np.maximum(1, np.linalg.norm(v, axis=1) / 1000))
    assert np.all(np.sum(v * d, axis=1) > 0)  # and in front of the pivot along the bearing
    # and image_of of any point on the bearing returns the image
    q = origin + 777.0 * d
    assert np.allclose(cam.image_of(q), img, atol=1e-9)


def test_pinhole_by_hand():
    # P at the origin, axis along z, F = 100, no rotation: a source at (x, y, z) images at
    # C + (-F x / z, -F y / z) in mount, i.e. sensor centre + that, in um
    cam = Camera([0, 0, 0], [0, 0], 100.0, 0.0)
    img = cam.image_of(np.array([10.0, -5.0, 1000.0]))
    assert np.allclose(img, [1720 - 1000.0, 1220 + 500.0])
    rear = Camera([0, 0, 0], [0, 0], 100.0, 0.0, sensor_code=-1)
    img = rear.image_of(np.array([10.0, -5.0, -1000.0]))
    # C = (0, 0, 100); the line meets z = 100 at r = (-1, 0.5); rear: q = (-d.x, d.y)
    assert np.allclose(img, [1720 + 1000.0, 1220 + 500.0])


def test_ccd_rotation_sense():
    # psi > 0 turns the image points: q = (d.x cos + d.y sin, d.y cos - d.x sin)
    psi = 0.1
    cam = Camera([0, 0, 0], [0, 0], 100.0, psi * 1e3)
    q = (cam.image_of(np.array([-10.0, 0, 1000.0])) - TC255P.centre_um) / 1000
    assert np.allclose(q, [np.cos(psi), -np.sin(psi)])


def test_distortion_inverse_exact(rng):
    for _ in range(50):
        D = rng.normal(0, 0.05, 2)
        T = rng.normal(0, 3, (100, 2))
        V = distort(T, D)
        assert np.allclose(undistort(V, D), T, atol=1e-14, rtol=0)
        # V - T lies along D and equals (T . D) D_hat
        Dh = D / np.linalg.norm(D)
        assert np.allclose(V - T, (T @ D)[:, None] * Dh, atol=1e-15)
    assert np.allclose(distort(T, [0, 0]), T) and np.allclose(undistort(T, [0, 0]), T)


def test_distortion_expands_along_D():
    V = distort(np.array([[1.0, 0.0], [0.0, 1.0]]), [0.01, 0.0])
    assert np.allclose(V, [[1.01, 0.0], [0.0, 1.0]])


def test_camera_string_round_trip(rng):
    for _ in range(20):
        cam = random_camera(rng)
        back = Camera.from_string(cam.to_string(with_distortion=True))
        assert np.allclose(back.pivot_mm, cam.pivot_mm, atol=1e-6)
        assert np.allclose(back.axis_mrad, cam.axis_mrad, atol=1e-6)
        assert abs(back.ccd_to_pivot_mm - cam.ccd_to_pivot_mm) < 1e-6
        assert abs(back.ccd_rotation_mrad - cam.ccd_rotation_mrad) < 1e-6
        assert np.allclose(back.distortion, cam.distortion, rtol=1e-8)
        assert back.sensor_code == cam.sensor_code
    s = cam.to_string()
    assert len(s.split()) == 9 and "\n" not in s


def test_field_camera_string_parses():
    cam = Camera.from_string("P0001 -12.675 39.312 -7.187 -3.187 2.053 2 1.883 -12.675")
    assert cam.sensor.name == "ICX424" and cam.front_facing
    assert cam.ccd_to_pivot_mm == 1.883 and np.all(cam.distortion == 0)


@pytest.mark.parametrize("text,needle", [
    ("P1 1 2 3 4 5 1 100", "8 fields"),
    ("P1 1 2 3 4 5 x 100 1", "code"),
    ("P1 1 2 3 4 5 7 100 1", "sensor code"),
    ("P1 1 2 zz 4 5 1 100 1", "pivot.z"),
])
def test_bad_camera_strings(text, needle):
    with pytest.raises(ValueError, match=needle):
        Camera.from_string(text)


def test_sensors():
    assert TC255P.columns == 344 and TC255P.pitch_um == 10 and TC255P.centre_um == (1720, 1220)
    assert ICX424.columns == 700 and ICX424.rows == 520 and ICX424.centre_um == (2590, 1924)
    assert sensor_for_code(-2) is ICX424
    x, y = TC255P.pixel_centre_um(0, 0)
    assert (x, y) == (5.0, 5.0)
