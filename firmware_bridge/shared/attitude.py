"""The attitude kernel of the whole system, on plain floats: quaternions, rotation matrices, ZYX Euler angles.

Conventions (the same everywhere: the ground station, the NatNet conversion, the bridge's IMU, the emulator):
- frames: NED world (n), FRD body (b); a rotation "body to world" maps body coordinates into the world;
- quaternions are scalar first, (w, x, y, z), Hamilton product; q and -q are the same rotation;
- Euler angles are the paper's (and Fossen's) ZYX angles (phi, theta, psi): R = Rz(psi) Ry(theta) Rx(phi);
- matrices are tuples of three rows.

No numpy: this module runs on the Pi, and on the estimator's per-sample path, where numpy's per-call overhead
dominates on 3- and 4-vectors. groundstation.rotations wraps it for numpy callers. tests/unit/test_attitude.py holds
every function against scipy's Rotation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
Matrix = tuple[Vec3, Vec3, Vec3]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------------------------- quaternions
def qmul(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def qconj(q: Sequence[float]) -> Quat:
    """The conjugate: the inverse rotation of a unit quaternion."""
    w, x, y, z = q
    return (w, -x, -y, -z)


def qnormalize(q: Sequence[float]) -> Quat:
    """q / |q|; ValueError for a zero or non-finite quaternion."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"not a usable quaternion: {tuple(q)}")
    return (w / n, x / n, y / n, z / n)


def qcanonical(q: Sequence[float]) -> Quat | None:
    """q / |q| with w >= 0 (the one of q, -q with a non-negative scalar part), None if |q| ~ 0 or not finite."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-9 or not math.isfinite(n):
        return None
    if w < 0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def qexp(vx: float, vy: float, vz: float) -> Quat:
    """The exp map: a rotation vector (axis times angle, rad) to a unit quaternion."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-12:
        n = math.sqrt(1.0 + 0.25 * angle * angle)
        return (1.0 / n, 0.5 * vx / n, 0.5 * vy / n, 0.5 * vz / n)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), vx * s, vy * s, vz * s)


def qlog(q: Sequence[float]) -> Vec3:
    """The log map: a unit quaternion to its rotation vector (the shorter way round)."""
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(n, w) / n
    return (x * k, y * k, z * k)


def qrotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """R(q) v: a body vector in the world frame."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def qrotate_inverse(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """R(q)^T v: a world vector in the body frame."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


# ---------------------------------------------------------------------------------------------- Euler angles
def euler_to_quat(phi: float, theta: float, psi: float) -> Quat:
    """ZYX Euler angles to the body-to-world quaternion (w, x, y, z)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return (cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp, cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp)


def yaw_quat(psi: float) -> Quat:
    """A rotation by psi about the world's down (z) axis."""
    return (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))


def quat_to_euler(q: Sequence[float]) -> Vec3:
    """A unit body-to-world quaternion to ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    w, x, y, z = q
    s = 2.0 * (w * y - x * z)
    s = -1.0 if s < -1.0 else (1.0 if s > 1.0 else s)
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(s),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def euler_to_matrix(phi: float, theta: float, psi: float) -> Matrix:
    """R = Rz(psi) Ry(theta) Rx(phi) (Fossen eq. 2.31): body FRD to NED."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return ((cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st),
            (sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf),
            (-st, ct * sf, ct * cf))


# ---------------------------------------------------------------------------------------------- matrices
def quat_to_matrix(q: Sequence[float]) -> Matrix:
    """The rotation matrix of a quaternion (normalised first)."""
    w, x, y, z = qnormalize(q)
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def matrix_to_quat(m: Sequence[Sequence[float]]) -> Quat:
    """A proper rotation matrix (three rows) to its unit quaternion with w >= 0 (Shepperd's method: stable for every
    rotation, including half turns)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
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
    out = qcanonical(q)
    if out is None:
        raise ValueError("not a rotation matrix")
    return out


def rows_of(row_major: Sequence[float]) -> Matrix:
    """A row-major 3x3 (nine numbers, as configuration files hold it) as three rows."""
    m = tuple(float(v) for v in row_major)
    if len(m) != 9:
        raise ValueError(f"a 3x3 matrix needs 9 numbers, got {len(m)}")
    return ((m[0], m[1], m[2]), (m[3], m[4], m[5]), (m[6], m[7], m[8]))


def mat_vec(m: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    """M v."""
    (a, b, c), (d, e, f), (g, h, i) = m
    x, y, z = v
    return (a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z)


def mat_t_vec(m: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    """M^T v."""
    (a, b, c), (d, e, f), (g, h, i) = m
    x, y, z = v
    return (a * x + d * y + g * z, b * x + e * y + h * z, c * x + f * y + i * z)


# ---------------------------------------------------------------------------------------------- angles
def wrap_pi(angle: float) -> float:
    """An angle wrapped into (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def unwrap(previous_unwrapped: float, wrapped: float) -> float:
    """Continue `previous_unwrapped` with a new wrapped angle: the result differs from it by at most pi."""
    return previous_unwrapped + wrap_pi(wrapped - previous_unwrapped)
