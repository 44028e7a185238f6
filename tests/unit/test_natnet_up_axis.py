"""Motive's "Up Axis" streaming setting (natnet.frame.up_axis): a Z-up stream of the same NED truth decodes to the
same NED pose as the Y-up stream (the Y-up cases in test_natnet_frames.py are unchanged). A real Z-up stream from
the emulator through the real client: tests/e2e/test_natnet_z_up_stream.py."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.shared.attitude import quat_to_euler as euler_zyx
from groundstation.config import MocapFrameSettings
from groundstation.natnet.axes import UP_INDEX, MotiveFrame, motive_rows
from groundstation.rotations import euler_to_quat

DEG = math.pi / 180


def z_up_of(position_y, wire_y):
    """The reference's Z-up encoding of a Y-up stream (natnet.md section 13): (x, y, z)_Z = (x_Y, -z_Y, y_Y), the
    quaternion's vector part turned the same way. Built from the reference's formula, not from the code under test."""
    x, y, z = position_y
    qx, qy, qz, qw = wire_y
    return (x, -z, y), (qx, -qz, qy, qw)


setups = st.builds(
    MocapFrameSettings,
    long_arm_heading_deg=st.floats(-180, 180),
    origin_ned=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-1, 1)),
    body_yaw_deg=st.floats(-180, 180),
)
angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
points = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))


@settings(max_examples=300, deadline=None)
@given(setups, points, angles)
def test_a_z_up_stream_of_the_same_truth_decodes_to_the_same_ned(setup, p_ned, euler):
    q_ned = tuple(euler_to_quat(*euler))
    if q_ned[0] < 0:
        q_ned = tuple(-c for c in q_ned)
    y_up = MotiveFrame(setup)  # the default: Y-up, as the existing tests fly it
    z_up = MotiveFrame(dataclasses.replace(setup, up_axis="z"))
    p_y, q_y = y_up.position_to_motive(p_ned), y_up.quaternion_to_motive(q_ned)
    p_z, q_z = z_up_of(p_y, q_y)
    # What a Z-up Motive sends for this truth, decoded with up_axis z, is the truth ...
    assert z_up.position_to_ned(p_z) == pytest.approx(p_ned, abs=1e-9)
    assert z_up.quaternion_to_ned(q_z) == pytest.approx(q_ned, abs=1e-9)
    # ... and the emulator's inverse (what it streams Z-up) is that reference encoding.
    assert z_up.position_to_motive(p_ned) == pytest.approx(p_z, abs=1e-9)
    assert z_up.quaternion_to_motive(q_ned) == pytest.approx(q_z, abs=1e-9)


def test_z_up_axes_in_ned_and_the_height_on_the_z_coordinate():
    rows = motive_rows(0.0, "z")  # long arm North: X = West, Y = -Z_m = South, Z = Up
    columns = [tuple(r[j] for r in rows) for j in range(3)]
    assert columns[0] == pytest.approx((0, -1, 0)) and columns[1] == pytest.approx((-1, 0, 0))
    assert columns[2] == pytest.approx((0, 0, -1))
    f = MotiveFrame(MocapFrameSettings(up_axis="z"))
    assert f.position_to_ned((0.0, 0.0, 1.2)) == pytest.approx((0.0, 0.0, -1.2))  # 1.2 m above the floor
    assert f.position_to_motive((0.0, 0.0, -1.2))[UP_INDEX["z"]] == pytest.approx(1.2)
    # A body created level reads level with yaw = heading + body_yaw in either stream.
    f2 = MotiveFrame(MocapFrameSettings(long_arm_heading_deg=-30.0, body_yaw_deg=45.0, up_axis="z"))
    assert euler_zyx(f2.quaternion_to_ned((0, 0, 0, 1))) == pytest.approx((0, 0, 15 * DEG))


def test_a_physically_known_pose_in_a_z_up_stream():
    # Long arm North, Z up: +X West, +Y South. The nose points East and 15 deg down, the blimp 1 m up:
    # the Y-up wire pose of this body, re-encoded Z-up by the reference's formula, reads (0, -15, 90) deg.
    y_up = MotiveFrame(MocapFrameSettings())
    q_ned = tuple(euler_to_quat(0.0, -15 * DEG, 90 * DEG))
    p_z, q_z = z_up_of(y_up.position_to_motive((0.5, 0.2, -1.0)), y_up.quaternion_to_motive(q_ned))
    assert p_z == pytest.approx((-0.2, -0.5, 1.0))
    z_up = MotiveFrame(MocapFrameSettings(up_axis="z"))
    assert euler_zyx(z_up.quaternion_to_ned(q_z)) == pytest.approx((0.0, -15 * DEG, 90 * DEG), abs=1e-9)


def test_up_axis_is_validated_by_the_config_with_the_key_in_the_error():
    from firmware_bridge.shared.typed_config import ConfigError
    from groundstation.config import load_config

    with pytest.raises(ConfigError, match=r"natnet\.frame\.up_axis"):
        load_config(overrides={"natnet": {"frame": {"up_axis": "x"}}})
    assert load_config(overrides={"emulator": {"motive": {"up_axis": "z"}}}).emulator.motive.up_axis == "z"
    with pytest.raises(ValueError, match="up axis"):
        motive_rows(0.0, "x")
