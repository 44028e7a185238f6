"""What the fans produced from the logged commands: the wrench the model is driven with during identification.

A logged command is what the controller asked for, not what the fans made. Between the two:
- ours (MCAP logs): the bridge's mixer (saturation scales the whole wrench), the motor packet (1/250 throttle
  steps) and the fan tables, exactly as flown: the same code (firmware_bridge.shared.mixer, .motor_packet and the
  emulated motor board's decoding), each command's steady wrench taken from the board;
- the paper's (CSV logs): the open-blimp host mixer clipped each axis before mixing (gt-mab.md section 2): |f_xy|
  to 80 % of the 45-degree fans' pair thrust (a circle, its defect), fz between what the vertical pair pushes up
  and 0 (its `positive_only`), |tau_z| to (d_c / 2) 80 % of a fan. So the CBF's 0.42 N spikes count as 0.067 N.
Then every fan follows its steady thrust with one first-order lag; the wrench being linear in the thrusts, it
follows the steady wrench with that lag. `lagged_wrench` gives the mean wrench over each integration substep,
exactly (piecewise exponentials), with the command taking effect `latency_s` after its tick.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from firmware_bridge.shared.settings import ActuatorSettings
from firmware_bridge.shared.thrust import ThrustTable

# The open-blimp mixer's own limit: 80 % of a fan's table maximum (gt-mab.md section 2).
OPEN_BLIMP_FRACTION = 0.8


def produced_wrench_ours(u: np.ndarray, actuators: ActuatorSettings) -> np.ndarray:
    """(N, 4) steady wrench the fans make for each command (N, 4): mixer -> motor packet -> fan tables."""
    from firmware_bridge.shared.mixer import Mixer
    from firmware_bridge.shared.motor_packet import PacketEncoder
    from groundstation.emulator.motor_board import MotorBoard

    mixer, encoder = Mixer(actuators), PacketEncoder(actuators)
    board = MotorBoard(actuators, 0.0)
    out = np.empty((len(u), 4))
    for i, command in enumerate(u.tolist()):
        board.feed(encoder.encode(mixer.mix(command).duties))
        out[i] = board.commanded_wrench()
    return out


def produced_wrench_open_blimp(u: np.ndarray, actuators: ActuatorSettings) -> np.ndarray:
    """(N, 4) wrench after the open-blimp host mixer's per-axis clipping (the paper's logs)."""
    horizontal = ThrustTable.from_settings(actuators.horizontal, actuators.newtons_per_gram)
    vertical = ThrustTable.from_settings(actuators.vertical, actuators.newtons_per_gram)
    fan = OPEN_BLIMP_FRACTION * horizontal.max_thrust
    out = np.array(u, dtype=float, copy=True)
    xy_limit = fan * math.sqrt(2.0)
    norm = np.hypot(out[:, 0], out[:, 1])
    scale = np.where(norm > xy_limit, xy_limit / np.maximum(norm, 1e-300), 1.0)
    out[:, 0] *= scale
    out[:, 1] *= scale
    out[:, 2] = np.clip(out[:, 2], -2.0 * vertical.max_thrust, 0.0)
    tz_limit = 0.5 * actuators.fan_spacing_m * fan
    out[:, 3] = np.clip(out[:, 3], -tz_limit, tz_limit)
    return out


def lagged_wrench(t: np.ndarray, steady: np.ndarray, substeps: int, tau_s: float, latency_s: float) -> np.ndarray:
    """Mean wrench over each substep ((N - 1) substeps, 4): tick k's steady wrench from t_k + latency_s, followed
    with a first-order lag of tau_s (0: none), the fans at rest before the first command."""
    edges = np.concatenate([np.linspace(a, b, substeps + 1)[:-1] for a, b in itertools.pairwise(t)] + [t[-1:]])
    events = t + latency_s
    y = np.zeros(4)
    target = np.zeros(4)
    j = 0
    out = np.empty((len(edges) - 1, 4))
    for i in range(len(edges) - 1):
        a, b = float(edges[i]), float(edges[i + 1])
        acc = np.zeros(4)
        s = a
        while j < len(events) and events[j] <= b:
            acc += _piece(y, target, events[j] - s, tau_s)
            y = _after(y, target, events[j] - s, tau_s)
            target = steady[j]
            s = float(events[j])
            j += 1
        acc += _piece(y, target, b - s, tau_s)
        y = _after(y, target, b - s, tau_s)
        out[i] = acc / (b - a) if b > a else target
    return out


def _piece(y0: np.ndarray, c: np.ndarray, h: float, tau: float) -> np.ndarray:
    """Integral over h of c + (y0 - c) exp(-t / tau)."""
    if h <= 0.0:
        return np.zeros(4)
    if tau == 0.0:
        return c * h
    return c * h + (y0 - c) * tau * (1.0 - math.exp(-h / tau))


def _after(y0: np.ndarray, c: np.ndarray, h: float, tau: float) -> np.ndarray:
    if tau == 0.0 or h <= 0.0:
        return c if tau == 0.0 and h > 0.0 else y0
    return c + (y0 - c) * math.exp(-h / tau)
