"""Segments of a few seconds cut from the logs, and the model simulated over all of them at once.

Each segment starts from its logged state and is driven by the wrench the fans produced (identify_actuators);
the model (groundstation.model, its ParameterBatchModel form: every segment under every parameter set in one
batched RK4 pass) predicts the logged states at every tick. Segments of one batch share their tick period and
length; logs of another period (the paper's 20 Hz beside our 100 Hz) make another batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from groundstation.analysis.identify_actuators import lagged_wrench, produced_wrench_open_blimp, produced_wrench_ours
from groundstation.analysis.identify_data import GAP_FACTOR, FlightData
from groundstation.config import IdentifySettings
from groundstation.model import STATE_SIZE, BlimpModel, ParameterBatchModel, euler_rate_matrix, rotation
from groundstation.rotations import GimbalLockError

# What a simulation that left the model's domain (gimbal lock, overflow) counts as, per sample and channel.
DIVERGED = 1e3


@dataclass(frozen=True)
class SegmentRef:
    """Where a segment comes from: the log's name, its first tick and that tick's time (s since the log's start)."""

    log: str
    start: int
    t0: float


@dataclass
class SegmentBatch:
    """S segments of `ticks` tick intervals each, `substeps` RK4 steps per tick."""

    dt: float
    substeps: int
    x0: np.ndarray  # (S, 12) logged start states
    inputs: np.ndarray  # (S, ticks * substeps, 4) mean wrench over each RK4 step
    observed: np.ndarray  # (S, ticks + 1, 12) logged states at the ticks (the first is x0)
    refs: list[SegmentRef]
    log_index: np.ndarray  # (S,) which log each segment is from (an index into the identification's logs)

    @property
    def size(self) -> int:
        return len(self.refs)

    @property
    def ticks(self) -> int:
        return self.observed.shape[1] - 1

    def subset(self, keep: Sequence[int]) -> SegmentBatch:
        idx = list(keep)
        return SegmentBatch(self.dt, self.substeps, self.x0[idx], self.inputs[idx], self.observed[idx],
                            [self.refs[i] for i in idx], self.log_index[idx])

    def tilted(self, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x0, observed) with each log's constant tilt, offsets (logs, 2) of roll and pitch in rad, taken out."""
        d = np.zeros((self.size, STATE_SIZE))
        d[:, 9:11] = offsets[self.log_index]
        return self.x0 - d, self.observed - d[:, None, :]


def produced_wrench(data: FlightData, config_actuators) -> np.ndarray:
    """The steady wrench of each logged command, through the actuator model of the log's source."""
    if data.source == "paper_csv":
        return produced_wrench_open_blimp(data.u, config_actuators)
    return produced_wrench_ours(data.u, config_actuators)


def smoothed_start(data: FlightData, i: int, half: int) -> np.ndarray:
    """The 12-state at tick i from a quadratic fit of the logged position and attitude over ticks i - half .. i + half:
    its value and slope there give p, Theta and (through R and T) v and w. Mocap's positions and angles are far more
    precise than a tick's velocity and rate estimates, whose errors (noise, gyro bias, filter lag) a simulation
    started from them carries through the whole segment."""
    lo, hi = max(0, i - half), min(len(data.t), i + half + 1)
    if hi - lo < 3:
        return data.x[i].copy()
    tau = data.t[lo:hi] - data.t[i]
    y = data.x[lo:hi, 6:12].copy()
    y[:, 3:] = np.unwrap(y[:, 3:], axis=0)
    coeffs = np.polynomial.polynomial.polyfit(tau, y, 2)  # (3, 6): constant, slope, curvature
    value, slope = coeffs[0], coeffs[1]
    value[3:] = (value[3:] + math.pi) % (2 * math.pi) - math.pi
    r = rotation(value[3:])
    x = np.empty(STATE_SIZE)
    x[0:3] = r.T @ slope[:3]
    x[3:6] = np.linalg.solve(euler_rate_matrix(value[3], value[4]), slope[3:])
    x[6:12] = value
    return x


def cut_segments(data: FlightData, settings: IdentifySettings, actuators, log_index: int = 0) -> SegmentBatch | None:
    """Consecutive segments of `settings.segment_s` from one log (None when the log is shorter than one)."""
    dt = data.dt
    ticks = max(1, round(settings.segment_s / dt))
    substeps = max(1, math.ceil(dt / settings.max_step_s - 1e-9))
    lag = lagged_wrench(data.t, produced_wrench(data, actuators), substeps, settings.fan_time_constant_s,
                        settings.command_latency_s)
    gaps = np.diff(data.t) > GAP_FACTOR * dt
    half = round(settings.start_smoothing_s / dt)
    x0, inputs, observed, refs = [], [], [], []
    for start in range(0, len(data.t) - ticks, ticks):
        if gaps[start:start + ticks].any():
            continue
        x0.append(smoothed_start(data, start, half) if half > 0 else data.x[start])
        inputs.append(lag[start * substeps:(start + ticks) * substeps])
        observed.append(data.x[start:start + ticks + 1])
        refs.append(SegmentRef(data.name, start, float(data.t[start])))
    if not refs:
        return None
    return SegmentBatch(dt, substeps, np.array(x0), np.array(inputs), np.array(observed), refs,
                        np.full(len(refs), log_index, dtype=np.intp))


def merge_batches(batches: Sequence[SegmentBatch]) -> list[SegmentBatch]:
    """Batches of the same tick period, length and substeps joined (one simulation pass each)."""
    groups: dict[tuple[float, int, int], list[SegmentBatch]] = {}
    for b in batches:
        groups.setdefault((round(b.dt, 6), b.ticks, b.substeps), []).append(b)
    out = []
    for (_, _, _), group in groups.items():
        first = group[0]
        out.append(SegmentBatch(first.dt, first.substeps, np.concatenate([b.x0 for b in group]),
                                np.concatenate([b.inputs for b in group]), np.concatenate([b.observed for b in group]),
                                [r for b in group for r in b.refs], np.concatenate([b.log_index for b in group])))
    return out


def simulate(models: Sequence[BlimpModel], batch: SegmentBatch, x0: np.ndarray | None = None) -> np.ndarray:
    """(G, S, ticks + 1, 12): every segment simulated under every model, from x0 (G, S, 12; default: the logged
    start states for every model); a diverged run is filled with NaN."""
    pb = ParameterBatchModel(models)
    g, s = len(models), batch.size
    x = np.broadcast_to(batch.x0 if x0 is None else x0, (g, s, STATE_SIZE)).copy()
    out = np.empty((g, s, batch.ticks + 1, STATE_SIZE))
    out[:, :, 0] = x
    h = batch.dt / batch.substeps
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(batch.ticks):
                for j in range(batch.substeps):
                    x = pb.rk4_step(x, batch.inputs[:, k * batch.substeps + j], h)
                out[:, :, k + 1] = x
    except GimbalLockError:
        out[:, :, k + 1:] = np.nan
    return out


def channel_weights(settings: IdentifySettings) -> np.ndarray:
    """1 / (the misfit that counts as one unit) for each of the 12 state channels."""
    return np.array([1.0 / settings.scale_velocity_mps] * 3 + [1.0 / math.radians(settings.scale_rate_dps)] * 3
                    + [1.0 / settings.scale_position_m] * 3 + [1.0 / math.radians(settings.scale_attitude_deg)] * 3)


def state_error(predicted: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """predicted - observed, the Euler angles' difference wrapped into (-pi, pi]."""
    e = predicted - observed
    e[..., 9:12] = (e[..., 9:12] + math.pi) % (2.0 * math.pi) - math.pi
    return e


def residuals(predicted: np.ndarray, observed: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(G, S, ticks, 12) weighted misfits to observed ((G,) S, ticks + 1, 12) after each segment's first tick; a
    diverged sample counts as DIVERGED."""
    r = state_error(predicted[:, :, 1:], observed[..., 1:, :]) * weights
    return np.where(np.isfinite(r), r, DIVERGED)
