"""Attitude conventions of the whole project, and conversions between them.

- Frames: NED world (n), FRD body (b). A rotation "body to world" R_b^n maps body coordinates to NED.
- Quaternions are scalar first, (w, x, y, z), and rotate body to world (q_nb); q and -q are the same rotation.
- Euler angles are the paper's (and Fossen's) ZYX angles (phi, theta, psi): R_b^n = Rz(psi) Ry(theta) Rx(phi).
- Yaw that is compared or differenced over time is unwrapped (continuous) with `unwrap`.

These functions take plain floats or sequences and return numpy arrays; they are not on the hot path of the
plant integration (see model.py for that).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

GIMBAL_LOCK_MARGIN = 1e-6  # |cos(theta)| below this: Euler rates are undefined


class GimbalLockError(ArithmeticError):
    """Pitch is within a hair of +-90 deg, where ZYX Euler rates (and the paper's T and B) are singular."""


def euler_to_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_b^n = Rz(psi) Ry(theta) Rx(phi) (Fossen eq. 2.31): body FRD to NED."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """ZYX Euler angles to the body-to-world quaternion (w, x, y, z)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def quat_to_euler(q: Sequence[float]) -> np.ndarray:
    """Body-to-world quaternion (w, x, y, z) to ZYX Euler angles (phi, theta, psi), psi in (-pi, pi]."""
    w, x, y, z = _normalized(q)
    sin_theta = 2.0 * (w * y - x * z)
    sin_theta = max(-1.0, min(1.0, sin_theta))
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(sin_theta)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = _normalized(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix to a (w, x, y, z) quaternion with w >= 0 (Shepperd's method, stable for every rotation)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return out if out[0] >= 0 else -out


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conjugate(q: Sequence[float]) -> np.ndarray:
    """The inverse rotation of a unit quaternion."""
    w, x, y, z = q
    return np.array([w, -x, -y, -z])


def quat_from_rotation_vector(v: Sequence[float]) -> np.ndarray:
    """exp map: a rotation vector (axis * angle, rad) to a unit quaternion."""
    vx, vy, vz = v
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-12:
        return np.array([1.0, 0.5 * vx, 0.5 * vy, 0.5 * vz]) / math.sqrt(1.0 + 0.25 * angle * angle)
    s = math.sin(angle / 2) / angle
    return np.array([math.cos(angle / 2), vx * s, vy * s, vz * s])


def quat_to_rotation_vector(q: Sequence[float]) -> np.ndarray:
    """log map: a unit quaternion to its rotation vector (the shorter way round)."""
    w, x, y, z = _normalized(q)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return np.array([2 * x, 2 * y, 2 * z])
    angle = 2.0 * math.atan2(n, w)
    return np.array([x, y, z]) * (angle / n)


def wrap_pi(angle: float) -> float:
    """An angle wrapped into (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def unwrap(previous_unwrapped: float, wrapped: float) -> float:
    """Continue `previous_unwrapped` with a new wrapped angle: the result differs from it by at most pi."""
    return previous_unwrapped + wrap_pi(wrapped - previous_unwrapped)


def _normalized(q: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"not a usable quaternion: {tuple(q)}")
    return w / n, x / n, y / n, z / n


# ------------------------------------------------------------------------------------------------ plain floats
# The same operations on tuples of floats, for the estimator's per-sample and per-tick paths (numpy's per-call
# overhead dominates on 3- and 4-vectors). Tests hold them equal to the numpy versions above.
def qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a * b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def qconj(q: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = q
    return (w, -x, -y, -z)


def qexp(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """Rotation vector -> unit quaternion."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-12:
        n = math.sqrt(1.0 + 0.25 * angle * angle)
        return (1.0 / n, 0.5 * vx / n, 0.5 * vy / n, 0.5 * vz / n)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), vx * s, vy * s, vz * s)


def qlog(q: Sequence[float]) -> tuple[float, float, float]:
    """Unit quaternion -> rotation vector (the shorter way round)."""
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(n, w) / n
    return (x * k, y * k, z * k)


def qeuler(q: Sequence[float]) -> tuple[float, float, float]:
    """Unit quaternion -> ZYX Euler (phi, theta, psi)."""
    w, x, y, z = q
    s = 2.0 * (w * y - x * z)
    s = -1.0 if s < -1.0 else (1.0 if s > 1.0 else s)
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(s),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def qrotate_inverse(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R(q)^T v: a world vector in the body frame."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def qnormalize(q: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"not a usable quaternion: {tuple(q)}")
    return (w / n, x / n, y / n, z / n)
