"""BNO055 readings (sensor frame) -> body frame FRD and a body -> NED quaternion. Pure Python.

Frames:
- S, the BNO055's own axes; `bridge.imu_mounting` is R_bs, row-major, mapping sensor coordinates to body
  coordinates (v_b = R_bs v_s). The default (1, -1, -1 on the diagonal) is the open-blimp gondola: sensor z up,
  y left, which is what the open-blimp host code undoes with (gx, -gy, -gz).
- W, the BNO055 fusion's world frame: z up, heading relative to where the fusion started (IMUPLUS has no
  magnetometer). Its quaternion q_ws rotates sensor coordinates into W.
- N, NED. W -> N is a half turn about x (x stays, y and z flip): q_nw = (0, 1, 0, 0).

So q_nb = q_nw * q_ws * q_sb with q_sb the inverse of the mounting quaternion; gyro and linear acceleration are
rotated by R_bs. The emulated BNO055 (groundstation/emulator/bno055.py) does the inverse with numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

Q_NW: Quat = (0.0, 1.0, 0.0, 0.0)


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a * b, (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Sequence[float]) -> Quat:
    w, x, y, z = q
    return (w, -x, -y, -z)


def quat_from_matrix(m: Sequence[float]) -> Quat:
    """Unit quaternion (w >= 0) of a row-major 3x3 rotation matrix (Shepperd's method)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    q = tuple(c / n for c in q)  # type: ignore[assignment]
    return q if q[0] >= 0 else tuple(-c for c in q)  # type: ignore[return-value]


class ImuFrames:
    """Rotates BNO055 readings by the configured mounting."""

    def __init__(self, mounting: Sequence[float]) -> None:
        if len(mounting) != 9:
            raise ValueError("mounting must be a row-major 3x3 matrix (9 numbers)")
        self.r = tuple(float(v) for v in mounting)
        self.q_bs = quat_from_matrix(self.r)
        self.q_sb = quat_conjugate(self.q_bs)

    def vector_to_body(self, v: Sequence[float]) -> Vec3:
        r = self.r
        x, y, z = v
        return (r[0] * x + r[1] * y + r[2] * z, r[3] * x + r[4] * y + r[5] * z, r[6] * x + r[7] * y + r[8] * z)

    def quat_to_ned(self, q_ws: Sequence[float]) -> Quat:
        """Body -> NED from the fusion's sensor -> world quaternion (normalised, w >= 0)."""
        q = quat_multiply(quat_multiply(Q_NW, q_ws), self.q_sb)
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if n == 0.0:
            return (1.0, 0.0, 0.0, 0.0)
        s = 1.0 / n if q[0] >= 0 else -1.0 / n
        return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)
