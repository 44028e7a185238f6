"""Attitude conventions: ZYX Euler, (w, x, y, z) body-to-NED quaternions, matrices, unwrapping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation import rotations as rot


def random_euler(rng):
    return rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi)


def test_round_trips_are_the_identity():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        e = random_euler(rng)
        q = rot.euler_to_quat(*e)
        assert np.allclose(rot.quat_to_euler(q), e, atol=1e-9)
        r = rot.euler_to_matrix(*e)
        assert np.allclose(rot.quat_to_matrix(q), r, atol=1e-12)
        q2 = rot.matrix_to_quat(r)
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9


def test_matrix_is_rz_ry_rx():
    phi, theta, psi = 0.3, -0.2, 1.1
    rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
    ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
    rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
    assert np.allclose(rot.euler_to_matrix(phi, theta, psi), rz @ ry @ rx)


def test_quaternion_product_composes_rotations():
    rng = np.random.default_rng(4)
    a = rot.euler_to_quat(*random_euler(rng))
    b = rot.euler_to_quat(*random_euler(rng))
    assert np.allclose(rot.quat_to_matrix(rot.quat_multiply(a, b)), rot.quat_to_matrix(a) @ rot.quat_to_matrix(b))


def test_rotation_vector_maps_are_inverse():
    rng = np.random.default_rng(5)
    for _ in range(200):
        v = rng.uniform(-3, 3, 3)
        if np.linalg.norm(v) >= math.pi:
            continue
        assert np.allclose(rot.quat_to_rotation_vector(rot.quat_from_rotation_vector(v)), v, atol=1e-9)


def test_unwrap_is_continuous_across_pi():
    yaw = 3.0
    out = []
    for k in range(40):
        true = 3.0 + 0.1 * k
        yaw = rot.unwrap(yaw, rot.wrap_pi(true))
        out.append(yaw)
    assert np.allclose(out, [3.0 + 0.1 * k for k in range(40)])


def test_bad_quaternion_is_rejected():
    with pytest.raises(ValueError):
        rot.quat_to_euler([0, 0, 0, 0])


def test_float_versions_equal_the_numpy_versions():
    rng = np.random.default_rng(6)
    for _ in range(500):
        a = rot.euler_to_quat(*random_euler(rng))
        b = rot.euler_to_quat(*random_euler(rng))
        v = rng.uniform(-2, 2, 3)
        assert np.allclose(rot.qmul(a, b), rot.quat_multiply(a, b), atol=1e-14)
        assert np.allclose(rot.qexp(*v), rot.quat_from_rotation_vector(v), atol=1e-14)
        assert np.allclose(rot.qlog(a), rot.quat_to_rotation_vector(a), atol=1e-12)
        assert np.allclose(rot.qeuler(a), rot.quat_to_euler(a), atol=1e-12)
        assert np.allclose(rot.qrotate_inverse(a, v), rot.quat_to_matrix(a).T @ v, atol=1e-14)
        assert np.allclose(rot.qconj(a), rot.quat_conjugate(a))
    assert np.allclose(rot.qexp(1e-14, 0, 0), rot.quat_from_rotation_vector([1e-14, 0, 0]))
