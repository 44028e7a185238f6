"""Motive's world (streamed Y-up or Z-up) to NED, and back (reference natnet.md section 13).

Frames: Motive world m (right-handed, Y up, +Z along the calibration square's long arm, +X = Y x Z),
rigid-body frame r (aligned with m when the body was created), NED world n, FRD body b.

Up axis (`natnet.frame.up_axis`): Motive streams either its native Y-up frame or, with the streaming setting
"Up Axis = Z Up", the same world turned +90 deg about X: (x, y, z)_Z = (x_Y, -z_Y, y_Y), the quaternion's vector
part turned the same way (reference section 13). A Z-up stream is handled by the same formulas with the Z-up axes'
columns: X_z = X_m, Y_z = -Z_m, Z_z = Y_m (up), i.e. R_nz = R_nm A^T with A the +90 deg turn about X; the rigid
body still sat level at creation with identity attitude in either stream, so q_rb = q_Rz^-1 * q_yaw(...) as below.

* `R_nm` has the Motive axes expressed in NED as columns. With the long arm at compass heading h:
  X_m = (sin h, -cos h, 0), Y_m = (0, 0, -1), Z_m = (cos h, sin h, 0). For h = 0 (long arm North) this is
  the reference's common case p_ned = (z, -x, -y).
* Position: p_n = R_nm p_m + origin_ned.
* Attitude: R_nb = R_nm R_mr R_rb with the constant alignment R_rb = R_nm^T R_nb(creation); the blimp sat
  level at creation with its nose at heading h + body_yaw_deg (body_yaw_deg = yaw of the nose from the
  rigid body's +Z). In quaternions q_nb = q_R * q_m * q_rb with q_rb = q_R^-1 * q_yaw(h + body_yaw).
  For h = 0 and body_yaw = 0: q_ned = (qw, qz, -qx, -qy).

`to_motive_*` are the exact inverses, used by the emulator so that its stream decodes back to its truth.
Quaternions here are (w, x, y, z) scalar first, except the wire-order (qx, qy, qz, qw) arguments and
results named `wire`. The quaternion algebra is the system's attitude kernel (firmware_bridge.shared.attitude), on
plain floats: it runs once per received frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from firmware_bridge.shared.attitude import Quat, Vec3, mat_t_vec, mat_vec, matrix_to_quat, qcanonical, qconj, qmul, yaw_quat

UP_AXES = ("y", "z")
"""The up axes Motive can stream (its streaming setting "Up Axis")."""

UP_INDEX = {"y": 1, "z": 2}
"""Index of the up coordinate in a streamed (wire) position, by up axis."""


def motive_rows(long_arm_heading_deg: float, up_axis: str = "y") -> tuple[Vec3, Vec3, Vec3]:
    """Rows of R_nm: the streamed frame's axes (columns) expressed in NED, for one long-arm heading and up axis."""
    if up_axis not in UP_AXES:
        raise ValueError(f"up axis: expected one of {', '.join(UP_AXES)}, got {up_axis!r}")
    h = math.radians(long_arm_heading_deg)
    sh, ch = math.sin(h), math.cos(h)
    if up_axis == "y":  # columns X_m = (sh, -ch, 0), Y_m = (0, 0, -1), Z_m = (ch, sh, 0)
        return ((sh, 0.0, ch), (-ch, 0.0, sh), (0.0, -1.0, 0.0))
    # Z-up stream: columns X_z = X_m, Y_z = -Z_m, Z_z = Y_m (up)
    return ((sh, -ch, 0.0), (-ch, -sh, 0.0), (0.0, 0.0, -1.0))


class MotiveFrame:
    """The conversion for one lab setup (a `MocapFrameSettings`: long_arm_heading_deg, origin_ned, body_yaw_deg,
    up_axis). `up_axis` overrides the settings' (the emulator streams Z-up to a client configured either way)."""

    __slots__ = ("_origin", "_q_r", "_q_r_conj", "_q_rb", "_q_rb_conj", "_r", "up_axis")

    def __init__(self, settings, up_axis: str | None = None) -> None:
        h = math.radians(settings.long_arm_heading_deg)
        self.up_axis = up_axis if up_axis is not None else getattr(settings, "up_axis", "y")
        # Rows of R_nm (columns: the streamed axes in NED, see the module docstring).
        self._r = motive_rows(settings.long_arm_heading_deg, self.up_axis)
        self._origin = tuple(float(v) for v in settings.origin_ned)
        self._q_r = matrix_to_quat(self._r)
        self._q_r_conj = qconj(self._q_r)
        yaw_at_creation = h + math.radians(settings.body_yaw_deg)
        self._q_rb = qmul(self._q_r_conj, yaw_quat(yaw_at_creation))
        self._q_rb_conj = qconj(self._q_rb)

    def position_to_ned(self, p: Sequence[float]) -> Vec3:
        """Motive position (x, y, z) to NED (north, east, down)."""
        n, e, d = mat_vec(self._r, p)
        o = self._origin
        return (n + o[0], e + o[1], d + o[2])

    def quaternion_to_ned(self, wire: Sequence[float]) -> Quat | None:
        """Wire-order Motive quaternion (qx, qy, qz, qw) to the unit body-FRD-to-NED quaternion (w, x, y, z),
        w >= 0; None if the quaternion is degenerate (e.g. all zeros on a lost body)."""
        qx, qy, qz, qw = wire
        return qcanonical(qmul(qmul(self._q_r, (qw, qx, qy, qz)), self._q_rb))

    def body_offset_to_rigid_body(self, offset_frd: Sequence[float]) -> Vec3:
        """A point fixed on the blimp (FRD body coordinates) in rigid-body coordinates: R_rb v."""
        _w, x, y, z = qmul(qmul(self._q_rb, (0.0, *offset_frd)), self._q_rb_conj)
        return (x, y, z)

    def position_to_motive(self, p_ned: Sequence[float]) -> Vec3:
        """NED position to Motive (x, y, z): the inverse of position_to_ned."""
        o = self._origin
        return mat_t_vec(self._r, (p_ned[0] - o[0], p_ned[1] - o[1], p_ned[2] - o[2]))

    def quaternion_to_motive(self, q_ned: Sequence[float]) -> Quat:
        """Body-to-NED quaternion (w, x, y, z) to the wire-order Motive quaternion (qx, qy, qz, qw)."""
        w, x, y, z = qmul(qmul(self._q_r_conj, q_ned), self._q_rb_conj)
        return (x, y, z, w)
