"""Mocap pose + IMU gyro -> the paper's 12-state, latency-compensated to the control tick.

- Position and world velocity: a constant-velocity Kalman filter per NED axis, updated at each mocap sample's
  camera mid-exposure time (on the local clock, from NatNet clock sync) and predicted to the tick time. Velocity
  goes into the body frame with the estimated attitude (the paper's v is body-frame).
- Attitude: the newest valid mocap attitude, carried forward to the tick time by integrating the bias-corrected
  gyro over the few milliseconds of mocap latency (mocap is accurate to ~0.05 deg; the gyro only bridges the gap).
- Body rates: the BNO055 gyro minus a bias estimated slowly against mocap (integrated gyro vs mocap rotation over
  half-second windows). When the IMU is silent for `imu_timeout_s`, the rates come from differentiated mocap
  attitude, low-pass filtered, and `Estimate.rates_source` says "mocap".
- Ride-through: samples with tracking_valid = 0 are not used (the filter coasts on its prediction and the gyro);
  a sample farther than `outlier_gate_m` from the prediction is rejected as a single bad sample; after
  `max_consecutive_outliers` rejections in a row the filter re-initialises on mocap (the blimp really is there).
- Yaw is unwrapped (continuous).
The estimator is pure computation: no clocks, no I/O. Callers pass times (local monotonic seconds).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from firmware_bridge.shared.attitude import qconj, qexp, qlog, qmul, qnormalize, qrotate_inverse, unwrap
from firmware_bridge.shared.attitude import quat_to_euler as qeuler
from groundstation.config import EstimatorSettings

BIAS_WINDOW_S = 0.5
IMU_HISTORY_S = 1.0


@dataclass(frozen=True)
class MocapMeasurement:
    # position and quaternion are 3 and 4 numbers; typed as the log records that replay passes on unchanged.
    t: float                               # camera mid-exposure, local monotonic s
    position: tuple[float, ...]            # NED, m
    quaternion: tuple[float, ...]          # body -> NED, (w, x, y, z)
    tracking_valid: bool = True


@dataclass(frozen=True)
class ImuMeasurement:
    t: float                               # sensor read time on the local clock
    gyro: tuple[float, ...]                # body FRD, rad/s (3 numbers; typed as the log record, see above)


@dataclass(frozen=True)
class Estimate:
    x: np.ndarray            # (v_b, w_b, p, Theta) as in the paper, psi unwrapped
    valid: bool              # False until the first valid mocap sample
    rates_source: str        # "imu" or "mocap"
    mocap_age_s: float       # tick time - exposure time of the newest valid mocap sample
    imu_age_s: float         # tick time - time of the newest IMU sample (inf if none)
    coasting: bool           # no valid mocap in the newest frames (tracking lost or samples rejected)


class _AxisFilter:
    """Constant-velocity Kalman filter on one axis: state (p, v), white-acceleration process noise."""

    __slots__ = ("P", "p", "q", "r", "v")

    def __init__(self, q: float, r: float) -> None:
        self.q, self.r = q, r
        self.p = self.v = 0.0
        self.P = [1.0, 0.0, 0.0, 1.0]

    def reset(self, p: float) -> None:
        self.p, self.v = p, 0.0
        self.P = [self.r, 0.0, 0.0, 0.05**2]

    def predicted(self, dt: float) -> tuple[float, float, list[float]]:
        p00, p01, p10, p11 = self.P
        q = self.q
        n00 = p00 + dt * (p01 + p10) + dt * dt * p11 + q * dt**3 / 3.0
        n01 = p01 + dt * p11 + q * dt * dt / 2.0
        n11 = p11 + q * dt
        return self.p + dt * self.v, self.v, [n00, n01, n01, n11]

    def update(self, dt: float, z: float) -> float:
        """Predict by dt, then fuse measurement z; returns the innovation."""
        p, v, P = self.predicted(dt)
        innov = z - p
        s = P[0] + self.r
        k0, k1 = P[0] / s, P[2] / s
        self.p, self.v = p + k0 * innov, v + k1 * innov
        self.P = [(1 - k0) * P[0], (1 - k0) * P[1], P[2] - k1 * P[0], P[3] - k1 * P[1]]
        return innov


class StateEstimator:
    """Feed it `add_mocap` / `add_imu` as samples arrive; ask `estimate(t)` at every tick."""

    def __init__(self, settings: EstimatorSettings) -> None:
        self.s = settings
        r = settings.position_noise_m**2
        q = settings.acceleration_noise**2
        self.axes = [_AxisFilter(q, r) for _ in range(3)]
        self.t_pos: float | None = None          # time of the filter state
        self.q_mocap: tuple | None = None          # newest valid mocap attitude (w, x, y, z)
        self.t_mocap = -math.inf
        self.prev_mocap: tuple[float, tuple] | None = None
        self.imu: deque[ImuMeasurement] = deque()
        self.bias = (0.0, 0.0, 0.0)
        self.bias_window: tuple[float, tuple] | None = None
        self.mocap_rates = (0.0, 0.0, 0.0)
        self.yaw = 0.0
        self.outliers_in_row = 0
        self.last_sample_valid = False
        self.counts = {"mocap": 0, "untracked": 0, "rejected": 0, "reinitialised": 0, "out_of_order": 0, "imu": 0}

    # ---------------------------------------------------------------------------------------- inputs
    def add_mocap(self, m: MocapMeasurement) -> bool:
        """Fuse one mocap sample; False when it was not used (untracked, out of order, rejected)."""
        if not m.tracking_valid:
            self.counts["untracked"] += 1
            self.last_sample_valid = False
            return False
        if self.t_pos is not None and m.t <= self.t_mocap:
            self.counts["out_of_order"] += 1
            return False
        q = qnormalize(m.quaternion)
        if self.t_pos is None:
            self._reinitialise(m, q)
            return True
        dt = m.t - self.t_pos
        predicted = [ax.predicted(dt)[0] for ax in self.axes]
        jump = math.dist(predicted, m.position)
        if jump > self.s.outlier_gate_m:
            self.outliers_in_row += 1
            self.counts["rejected"] += 1
            if self.outliers_in_row < self.s.max_consecutive_outliers:
                self.last_sample_valid = False
                return False
            self.counts["reinitialised"] += 1
            self._reinitialise(m, q)
            return True
        self.outliers_in_row = 0
        for ax, z in zip(self.axes, m.position):
            ax.update(dt, z)
        self.t_pos = m.t
        self._update_attitude(m.t, q)
        self.counts["mocap"] += 1
        self.last_sample_valid = True
        return True

    def add_imu(self, m: ImuMeasurement) -> None:
        """Store one gyro sample (kept for about a second, for latency compensation and bias estimation)."""
        if self.imu and m.t <= self.imu[-1].t:
            return
        self.imu.append(m)
        self.counts["imu"] += 1
        while self.imu and self.imu[0].t < m.t - IMU_HISTORY_S:
            self.imu.popleft()

    # ---------------------------------------------------------------------------------------- output
    def estimate(self, t: float) -> Estimate:
        """The 12-state at time t (predicted forward from the newest samples)."""
        imu_age = t - self.imu[-1].t if self.imu else math.inf
        if self.t_pos is None or self.q_mocap is None:
            return Estimate(np.zeros(12), False, "imu" if imu_age < self.s.imu_timeout_s else "mocap", math.inf, imu_age, True)
        dt = t - self.t_pos
        pos, vel = [], []
        for ax in self.axes:
            p, v, _ = ax.predicted(dt)
            pos.append(p)
            vel.append(v)
        use_imu = imu_age < self.s.imu_timeout_s
        q = self.q_mocap
        if use_imu:
            q = qmul(q, self._gyro_rotation(self.t_mocap, t))
            g, b = self.imu[-1].gyro, self.bias
            rates = (g[0] - b[0], g[1] - b[1], g[2] - b[2])
        else:
            rates = self.mocap_rates
            h = max(t - self.t_mocap, 0.0)
            q = qmul(q, qexp(rates[0] * h, rates[1] * h, rates[2] * h))
        phi, theta, psi = qeuler(q)
        # One array from twelve floats: six slice assignments into np.zeros(12) cost ~4x as much (numpy dispatch).
        x = np.array([*qrotate_inverse(q, vel), *rates, *pos, phi, theta, unwrap(self.yaw, psi)])
        coasting = not self.last_sample_valid
        return Estimate(x, True, "imu" if use_imu else "mocap", t - self.t_mocap, imu_age, coasting)

    # ---------------------------------------------------------------------------------------- internals
    def _reinitialise(self, m: MocapMeasurement, q: tuple) -> None:
        for ax, z in zip(self.axes, m.position):
            ax.reset(z)
        self.t_pos = m.t
        self.outliers_in_row = 0
        self.prev_mocap = None
        self.bias_window = None
        self._update_attitude(m.t, q)
        self.yaw = qeuler(q)[2]
        self.counts["mocap"] += 1
        self.last_sample_valid = True

    def _update_attitude(self, t: float, q: tuple) -> None:
        if self.prev_mocap is not None:
            t0, q0 = self.prev_mocap
            dt = t - t0
            if 0 < dt < 0.1:
                # Fallback body rates: rotation between consecutive frames, low-pass filtered.
                rx, ry, rz = qlog(qmul(qconj(q0), q))
                alpha = 1.0 - math.exp(-2 * math.pi * self.s.rate_filter_hz * dt)
                mx, my, mz = self.mocap_rates
                self.mocap_rates = (mx + alpha * (rx / dt - mx), my + alpha * (ry / dt - my), mz + alpha * (rz / dt - mz))
            else:
                self.mocap_rates = (0.0, 0.0, 0.0)
        self._update_bias(t, q)
        self.prev_mocap = (t, q)
        self.q_mocap = q
        self.t_mocap = t
        self.yaw = unwrap(self.yaw, qeuler(q)[2])

    def _update_bias(self, t: float, q: tuple) -> None:
        """Compare the gyro's integrated rotation with mocap's over ~0.5 s windows; low-pass the difference."""
        if self.s.gyro_bias_gain <= 0 or not self.imu:
            self.bias_window = None
            return
        if self.bias_window is None:
            self.bias_window = (t, q)
            return
        t0, q0 = self.bias_window
        span = t - t0
        if span < BIAS_WINDOW_S:
            return
        self.bias_window = (t, q)
        if self.imu[0].t > t0 or self.imu[-1].t < t - 0.05:
            return  # the gyro does not cover the window
        mocap_rot = qlog(qmul(qconj(q0), q))
        gyro_rot = qlog(self._gyro_rotation(t0, t, corrected=False))
        k = min(1.0, self.s.gyro_bias_gain * span)
        bx, by, bz = (b + k * ((g - m) / span - b) for b, g, m in zip(self.bias, gyro_rot, mocap_rot))
        self.bias = (bx, by, bz)

    def _gyro_rotation(self, t0: float, t1: float, corrected: bool = True) -> tuple:
        """Rotation (body frame, as a quaternion) from integrating the gyro from t0 to t1 (zero-order hold)."""
        q = (1.0, 0.0, 0.0, 0.0)
        samples = self.imu
        if t1 <= t0 or not samples:
            return q
        bx, by, bz = self.bias if corrected else (0.0, 0.0, 0.0)
        # Index of the last sample at or before t0 (rates hold until the next sample).
        start = 0
        for i in range(len(samples) - 1, -1, -1):
            if samples[i].t <= t0:
                start = i
                break
        n = len(samples)
        for i in range(start, n):
            seg_start = max(samples[i].t, t0)
            seg_end = min(samples[i + 1].t, t1) if i + 1 < n else t1
            h = seg_end - seg_start
            if h <= 0:
                continue
            gx, gy, gz = samples[i].gyro
            q = qmul(q, qexp((gx - bx) * h, (gy - by) * h, (gz - bz) * h))
        return q
