"""rotations: each conversion against an independent reference (scipy, or first principles), each
inverse as a round trip."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from videomocap import rotations as rot

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def elementary(axis: str, angle: float) -> np.ndarray:
    """Rx, Ry, Rz written out from the right-hand rule."""
    c, s = np.cos(angle), np.sin(angle)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


@pytest.fixture
def rng():
    return np.random.default_rng(7)


@pytest.mark.parametrize("order", ORDERS + ["XZ", "ZX", "YX", "X", "Y", "Z", "XYX"])
def test_euler_to_matrix_is_the_product_first_axis_first(order, rng):
    angles = rng.uniform(-np.pi, np.pi, (50, len(order)))
    got = rot.euler_to_matrix(angles, order)
    for a, m in zip(angles, got, strict=True):
        expected = np.eye(3)
        for axis, angle in zip(order, a, strict=True):
            expected = elementary(axis, angle) @ expected
        np.testing.assert_allclose(m, expected, atol=1e-14)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_matches_scipy_extrinsic(order, rng):
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    np.testing.assert_allclose(
        rot.euler_to_matrix(angles, order), Rotation.from_euler(order.lower(), angles).as_matrix(), atol=1e-14
    )


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_to_euler_round_trip_including_gimbal_lock(order, rng):
    angles = rng.uniform(-np.pi, np.pi, (300, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2, np.pi / 2, 300)
    matrices = rot.euler_to_matrix(angles, order)
    back = rot.matrix_to_euler(matrices, order)
    np.testing.assert_allclose(back, angles, atol=1e-9)
    locked = angles.copy()
    locked[:, 1] = np.pi / 2 * np.sign(rng.uniform(-1, 1, 300))
    matrices = rot.euler_to_matrix(locked, order)
    np.testing.assert_allclose(rot.euler_to_matrix(rot.matrix_to_euler(matrices, order), order), matrices, atol=1e-12)


@pytest.mark.parametrize("order", ["X", "Y", "Z", "XZ", "ZX", "XY", "YZ"])
def test_project_to_axes_exact_in_family_and_closest_for_one_axis(order, rng):
    angles = rng.uniform(-1.5, 1.5, (100, len(order)))
    matrices = rot.euler_to_matrix(angles, order)
    np.testing.assert_allclose(rot.project_to_axes(matrices, order), angles, atol=1e-10)
    if len(order) == 1:
        # Off the family: the returned angle minimises the Frobenius distance (checked by a scan).
        target = Rotation.random(20, random_state=3).as_matrix()
        best = rot.project_to_axes(target, order)[:, 0]
        scan = np.linspace(-np.pi, np.pi, 20001)
        candidates = rot.euler_to_matrix(scan[:, None], order)
        for m, b in zip(target, best, strict=True):
            distances = np.linalg.norm(candidates - m, axis=(1, 2))
            assert np.linalg.norm(rot.euler_to_matrix([b], order) - m) <= distances.min() + 1e-6


def test_quaternion_round_trip_and_against_scipy(rng):
    matrices = Rotation.random(500, random_state=1).as_matrix()
    quat = rot.matrix_to_quaternion(matrices)
    assert np.all(quat[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.quaternion_to_matrix(quat), matrices, atol=1e-12)
    xyzw = Rotation.from_matrix(matrices).as_quat()
    reference = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    reference *= np.sign(reference[:, :1])
    np.testing.assert_allclose(quat, reference, atol=1e-12)
    assert rot.matrix_to_quaternion(matrices.reshape(5, 100, 3, 3)).shape == (5, 100, 4)


def test_axis_angle_rodrigues(rng):
    rotvec = rng.normal(size=(300, 3))
    rotvec *= (rng.uniform(0, np.pi, 300) / np.linalg.norm(rotvec, axis=1))[:, None]
    rotvec[:3] = [[0, 0, 0], [1e-10, 0, 0], [0, 0, 1e-9]]
    matrices = rot.axis_angle_to_matrix(rotvec)
    # Rodrigues from first principles: R = I + sin t K + (1 - cos t) K^2.
    for v, m in zip(rotvec, matrices, strict=True):
        t = np.linalg.norm(v)
        k = v / t if t > 0 else np.zeros(3)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        np.testing.assert_allclose(m, np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K, atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_axis_angle(matrices[3:]), rotvec[3:], atol=1e-9)


def test_6d_round_trip_and_gram_schmidt(rng):
    matrices = Rotation.random(200, random_state=2).as_matrix()
    sixd = rot.matrix_to_6d(matrices)
    assert sixd.shape == (200, 6)
    np.testing.assert_allclose(rot.sixd_to_matrix(sixd), matrices, atol=1e-12)
    noisy = rot.sixd_to_matrix(sixd + rng.normal(scale=0.2, size=sixd.shape))
    np.testing.assert_allclose(noisy @ np.swapaxes(noisy, 1, 2), np.broadcast_to(np.eye(3), noisy.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(noisy), 1.0, atol=1e-12)


def test_geodesic_angle():
    a = rot.axis_rotation("Z", np.array([0.0, 0.3, 2.0]))
    np.testing.assert_allclose(rot.geodesic_angle(np.eye(3), a), [0.0, 0.3, 2.0], atol=1e-7)


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError, match="shape"):
        rot.euler_to_matrix(np.zeros((4, 2)), "XYZ")
    with pytest.raises(ValueError, match="order"):
        rot.euler_to_matrix(np.zeros(3), "XYW")
    with pytest.raises(ValueError, match="shape"):
        rot.matrix_to_quaternion(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="shape"):
        rot.sixd_to_matrix(np.zeros(5))


def test_cross_is_numpys_cross_product_with_broadcasting():
    cross = rot.cross
    rng = np.random.default_rng(4)
    for shape_a, shape_b in (((3,), (3,)), ((5, 3), (3,)), ((4, 1, 3), (1, 6, 3)), ((2, 7, 3), (2, 7, 3))):
        a, b = rng.normal(size=shape_a), rng.normal(size=shape_b)
        np.testing.assert_allclose(cross(a, b), np.cross(a, b), rtol=0, atol=1e-15)
    x, y = np.eye(3)[0], np.eye(3)[1]
    np.testing.assert_array_equal(cross(x, y), np.eye(3)[2])  # right-handed
