"""The attitude kernel (firmware_bridge.shared.attitude) against an independent implementation, scipy's Rotation,
on random rotations (property-based), plus its users: the numpy facade, NatNet's Motive frame and the bridge's IMU.

scipy's conventions: quaternions scalar last (x, y, z, w); Euler "ZYX" (intrinsic) with the angles (psi, theta,
phi) is R = Rz(psi) Ry(theta) Rx(phi), the paper's convention.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from firmware_bridge.imu import Q_NW, ImuFrames
from firmware_bridge.shared import attitude as att
from groundstation import rotations as rot

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch = st.floats(-1.55, 1.55, allow_nan=False)  # away from the gimbal lock at +-90 deg
eulers = st.tuples(angle, pitch, angle)
components = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(components, components, components, components).filter(lambda q: sum(c * c for c in q) > 1e-3)
vectors = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))


def scipy_of(q) -> Rotation:
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w])


def angles_close(a, b, tol: float = 1e-7) -> bool:
    """Equal as angles (pi and -pi are the same roll)."""
    return all(abs(math.remainder(x - y, 2 * math.pi)) < tol for x, y in zip(a, b))


def same_rotation(a, b, tol: float = 1e-9) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


@settings(max_examples=300, deadline=None)
@given(eulers)
def test_euler_angles_match_scipy(e):
    phi, theta, psi = e
    ref = Rotation.from_euler("ZYX", [psi, theta, phi])
    q = att.euler_to_quat(phi, theta, psi)
    assert same_rotation(scipy_of(q).as_quat(), ref.as_quat())
    assert np.allclose(att.euler_to_matrix(phi, theta, psi), ref.as_matrix(), atol=1e-12)
    back = att.quat_to_euler(q)
    assert angles_close(back, e) and angles_close(back[::-1], ref.as_euler("ZYX"))


@settings(max_examples=300, deadline=None)
@given(quats, quats)
def test_product_conjugate_and_matrices_match_scipy(a, b):
    a, b = att.qnormalize(a), att.qnormalize(b)
    assert same_rotation(scipy_of(att.qmul(a, b)).as_quat(), (scipy_of(a) * scipy_of(b)).as_quat())
    assert same_rotation(scipy_of(att.qconj(a)).as_quat(), scipy_of(a).inv().as_quat())
    m = att.quat_to_matrix(a)
    assert np.allclose(m, scipy_of(a).as_matrix(), atol=1e-12)
    q = att.matrix_to_quat(m)
    assert q[0] >= 0 and same_rotation(q, a, 1e-9)


@settings(max_examples=300, deadline=None)
@given(quats, vectors)
def test_rotating_vectors_matches_scipy(q, v):
    q = att.qnormalize(q)
    r = scipy_of(q)
    assert np.allclose(att.qrotate(q, v), r.apply(v), atol=1e-9)
    assert np.allclose(att.qrotate_inverse(q, v), r.inv().apply(v), atol=1e-9)
    m = att.quat_to_matrix(q)
    assert np.allclose(att.mat_vec(m, v), r.apply(v), atol=1e-9)
    assert np.allclose(att.mat_t_vec(m, v), r.inv().apply(v), atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(vectors)
def test_exp_and_log_maps_match_scipy(v):
    q = att.qexp(*v)
    assert same_rotation(scipy_of(q).as_quat(), Rotation.from_rotvec(v).as_quat())
    if np.linalg.norm(v) < math.pi - 1e-6:  # the log takes the shorter way round
        assert np.allclose(att.qlog(q), v, atol=1e-9)
    assert np.allclose(att.qlog(att.qexp(1e-14, 0.0, 0.0)), (1e-14, 0.0, 0.0))


def test_half_turns_and_degenerate_input():
    for axis in np.eye(3):  # trace -1: the branches of Shepperd's method
        m = Rotation.from_rotvec(math.pi * axis).as_matrix()
        assert np.allclose(att.quat_to_matrix(att.matrix_to_quat(m.tolist())), m, atol=1e-12)
    assert att.qcanonical((0.0, 0.0, 0.0, 0.0)) is None and att.qcanonical((math.nan, 0, 0, 0)) is None
    assert att.qcanonical((-2.0, 0.0, 0.0, 0.0)) == (1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        att.qnormalize((0.0, 0.0, 0.0, 0.0))


@settings(max_examples=300, deadline=None)
@given(st.floats(-50, 50), st.floats(-3.0, 3.0))
def test_wrap_and_unwrap(a, step):
    w = att.wrap_pi(a)
    assert -math.pi < w <= math.pi and math.isclose(math.remainder(w - a, 2 * math.pi), 0.0, abs_tol=1e-9)
    assert math.isclose(att.unwrap(a, att.wrap_pi(a + step)), a + step, abs_tol=1e-9)


def test_unwrap_is_continuous_across_pi():
    yaw, out = 3.0, []
    for k in range(40):
        yaw = att.unwrap(yaw, att.wrap_pi(3.0 + 0.1 * k))
        out.append(yaw)
    assert np.allclose(out, [3.0 + 0.1 * k for k in range(40)])


# ---------------------------------------------------------------------------------------------- its users
@settings(max_examples=100, deadline=None)
@given(eulers, vectors)
def test_the_numpy_facade_is_the_kernel(e, v):
    q = rot.euler_to_quat(*e)
    assert isinstance(q, np.ndarray) and np.allclose(q, att.euler_to_quat(*e))
    assert angles_close(rot.quat_to_euler(2.0 * q), e)  # the facade normalises first
    assert np.allclose(rot.euler_to_matrix(*e), att.euler_to_matrix(*e))
    assert np.allclose(rot.quat_from_rotation_vector(v), att.qexp(*v))
    assert same_rotation(rot.matrix_to_quat(rot.euler_to_matrix(*e)), q)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_the_bridge_imu_frames_match_scipy(q_ws):
    """q_nb = q_nw * q_ws * q_sb, with the gondola's default mounting (sensor z up, y left)."""
    mounting = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)
    frames = ImuFrames(mounting)
    q_ws = att.qnormalize(q_ws)
    r_bs = Rotation.from_matrix(np.array(mounting).reshape(3, 3))
    expected = scipy_of(Q_NW) * scipy_of(q_ws) * r_bs.inv()
    got = frames.quat_to_ned(q_ws)
    assert got[0] >= 0 and same_rotation(scipy_of(got).as_quat(), expected.as_quat())
    assert np.allclose(frames.vector_to_body((0.1, 0.2, 0.3)), r_bs.apply((0.1, 0.2, 0.3)))
