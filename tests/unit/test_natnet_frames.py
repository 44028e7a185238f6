"""Motive Y-up <-> NED (reference natnet.md section 13), Euler angles, unwrapped yaw, and the echo clock sync."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from firmware_bridge.shared.attitude import quat_to_euler as euler_zyx
from groundstation.config import MocapFrameSettings
from groundstation.natnet.axes import MotiveFrame
from groundstation.natnet.clock import ClockSync, EchoSample
from groundstation.rotations import euler_to_quat, matrix_to_quat, quat_to_euler

DEG = math.pi / 180


def motive_quat_of(nose_m, down_m) -> tuple[float, float, float, float]:
    """Wire quaternion (qx, qy, qz, qw) of a rigid body created level with the nose along Motive +Z, built by
    hand from where its nose and belly point now (Motive coordinates), independently of the code under test:
    at creation the nose was +Z_r, the belly -Y_r and the right side -X_r (East = -X with the arm North)."""
    nose, down = np.asarray(nose_m, float), np.asarray(down_m, float)
    right = np.cross(down, nose)  # FRD: right = down x forward
    # R_mr maps the body's creation-frame axes (+Z_r nose, -Y_r down, -X_r right) to where they point now.
    r_mr = np.column_stack([-right, -down, nose])
    w, x, y, z = matrix_to_quat(r_mr)
    return (x, y, z, w)


def test_common_case_matches_the_reference_formulas():
    f = MotiveFrame(MocapFrameSettings())
    assert f.position_to_ned((1.0, 2.0, 3.0)) == pytest.approx((3.0, -1.0, -2.0))
    qx, qy, qz, qw = 0.1, 0.2, 0.3, math.sqrt(1 - 0.14)
    assert f.quaternion_to_ned((qx, qy, qz, qw)) == pytest.approx((qw, qz, -qx, -qy))


def test_a_physically_known_pose_yawed_right_and_pitched_down():
    # Long arm North: Motive +Z = North, +X = West, +Y = Up. The blimp's nose points East and 15 deg down.
    # In NED the nose is (0, cos 15, sin 15) and the belly (0, -sin 15, cos 15); Motive = (-east, -down, north).
    nose = (-math.cos(15 * DEG), -math.sin(15 * DEG), 0.0)
    belly = (math.sin(15 * DEG), -math.cos(15 * DEG), 0.0)
    q = MotiveFrame(MocapFrameSettings()).quaternion_to_ned(motive_quat_of(nose, belly))
    phi, theta, psi = euler_zyx(q)
    assert (phi, theta, psi) == pytest.approx((0.0, -15 * DEG, 90 * DEG), abs=1e-9)
    assert quat_to_euler(q) == pytest.approx((phi, theta, psi))  # agrees with the project's conventions module


def test_heading_of_the_long_arm_and_origin_and_body_alignment():
    s = MocapFrameSettings(long_arm_heading_deg=90.0, origin_ned=(1.0, 2.0, 0.0), body_yaw_deg=0.0)
    f = MotiveFrame(s)
    assert f.position_to_ned((0.0, 0.0, 1.0)) == pytest.approx((1.0, 3.0, 0.0))  # +Z along the arm: East
    assert f.position_to_ned((1.0, 0.0, 0.0)) == pytest.approx((2.0, 2.0, 0.0))  # +X = North when the arm is East
    assert f.position_to_ned((0.0, 1.0, 0.0)) == pytest.approx((1.0, 2.0, -1.0))  # +Y up
    # A body created level (q = identity) faces along the arm, i.e. yaw = heading + body_yaw.
    assert euler_zyx(f.quaternion_to_ned((0, 0, 0, 1))) == pytest.approx((0, 0, 90 * DEG))
    f2 = MotiveFrame(MocapFrameSettings(long_arm_heading_deg=-30.0, body_yaw_deg=45.0))
    assert euler_zyx(f2.quaternion_to_ned((0, 0, 0, 1))) == pytest.approx((0, 0, 15 * DEG))


def test_rotating_the_body_about_motive_up_is_a_yaw_left():
    f = MotiveFrame(MocapFrameSettings())
    a = 30 * DEG  # +30 deg about +Y (up) turns the nose from North toward West: yaw -30 deg in NED
    q = f.quaternion_to_ned((0.0, math.sin(a / 2), 0.0, math.cos(a / 2)))
    assert euler_zyx(q) == pytest.approx((0.0, 0.0, -a))


def test_conversion_is_exactly_invertible_for_any_setup():
    rng = random.Random(3)
    for _ in range(200):
        s = MocapFrameSettings(long_arm_heading_deg=rng.uniform(-180, 180), body_yaw_deg=rng.uniform(-180, 180),
                               origin_ned=(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1)))
        f = MotiveFrame(s)
        p = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-5, 5))
        q = euler_to_quat(rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3))
        q = tuple(q if q[0] >= 0 else -q)
        assert f.position_to_ned(f.position_to_motive(p)) == pytest.approx(p, abs=1e-12)
        assert f.quaternion_to_ned(f.quaternion_to_motive(q)) == pytest.approx(q, abs=1e-12)


def test_sign_and_normalisation():
    f = MotiveFrame(MocapFrameSettings())
    q = f.quaternion_to_ned((0.0, 0.0, 0.0, -2.0))  # Motive does not normalise the sign (qw < 0 in the capture)
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert f.quaternion_to_ned((0.0, 0.0, 0.0, 0.0)) is None


# ------------------------------------------------------------------------------------------ clock sync
def test_clock_sync_keeps_the_minimum_rtt_exchanges():
    rng = random.Random(5)
    true_offset = 1234.5  # local = server + offset
    clock = ClockSync(1e7)
    t = 100.0
    for _ in range(200):
        up = 30e-6 + rng.expovariate(1 / 2e-3)  # queueing delays, asymmetric and heavy-tailed
        down = 30e-6 + rng.expovariate(1 / 2e-3)
        server = t + up - true_offset
        clock.add_sample(EchoSample(t, t + up + down, server))
        t += 0.02
    assert clock.converged
    assert clock.offset_at(t) == pytest.approx(true_offset, abs=100e-6)
    assert clock.rtt_min < 200e-6
    ticks = int((t - true_offset) * 1e7)
    assert clock.local_time(ticks) == pytest.approx(t, abs=100e-6)


def test_clock_sync_follows_drift():
    clock = ClockSync(1e7, window_s=30.0)
    skew = 40e-6
    t = 0.0
    for _ in range(240):  # 60 s of echoes every 0.25 s, fixed 100 us rtt
        server = t + 50e-6 - (7.0 + skew * (t + 50e-6))
        clock.add_sample(EchoSample(t, t + 100e-6, server))
        t += 0.25
    assert clock.skew == pytest.approx(skew, rel=0.05)
    later = t + 2.0  # extrapolated two seconds past the last echo
    assert clock.offset_at(later) == pytest.approx(7.0 + skew * later, abs=20e-6)


def test_clock_sync_rejects_foreign_and_stale_answers():
    clock = ClockSync(1e7)
    stamp = clock.request_stamp(1_000_000_000)
    assert not clock.on_response(stamp + 1, 10**12, 1.0001)  # a stamp we never sent
    assert not clock.on_response(stamp, 10**12, 2.0)  # 1 s round trip: useless
    stamp = clock.request_stamp(3_000_000_000)
    assert clock.on_response(stamp, 10**12, 3.0002)
    assert not clock.on_response(stamp, 10**12, 3.0002)  # the same answer twice
    assert clock.accepted == 1 and clock.rejected == 3
    clock.set_frequency(3312787)  # another server: start over
    assert clock.samples == 0 and not clock.converged
