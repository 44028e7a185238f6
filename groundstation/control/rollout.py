"""The backup's rollout in closed form: where brake-and-hold takes the blimp from a state, over a horizon and at rest.

The backup's closed loop, linearised about hover (groundstation.control.backup.closed_loop_matrix, A_cl), is
linear and time-invariant, so its state at time t is Phi(t) delta0 with Phi(t) = expm(A_cl t). The outputs the
monitor checks (the displacement dx, dy, the altitude error dz, roll and pitch) at every sample time t_k are rows of
Phi(t_k): built once, they make one (5 (K + 2), 12) matrix, and a rollout is a single product with delta0. The rest
position (t -> inf) is closed form too: x and y are integrals of the decaying modes s (every state but x, y),
dx_inf = -A_xs A_ss^-1 s0. The model is yaw-invariant, so the linearisation at heading 0 serves every heading: the
displacement is rotated by the held heading. Tested against the nonlinear model (RK4, the saturated law) from the
envelope's worst states (tests/unit/test_rta.py); the error is what `rta.model_margin_m` allows for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from groundstation.config import BackupSettings
from groundstation.control.backup import closed_loop_matrix
from groundstation.model import BlimpModel

OUTPUT_ROWS = (6, 7, 8, 9, 10)  # x, y, z (offsets), roll, pitch
_MOVING = [i for i in range(12) if i not in (6, 7)]


@dataclass(frozen=True)
class Rollout:
    """Sampled outputs of one rollout (NED world frame), the last sample being the rest position."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray


class BackupRollout:
    """Closed-form rollouts of the backup from any state, at `times` (0 .. horizon) and at rest."""

    def __init__(self, model: BlimpModel, backup: BackupSettings, horizon_s: float, sample_s: float) -> None:
        a = closed_loop_matrix(model, backup)
        count = max(1, math.ceil(horizon_s / sample_s - 1e-9))
        self.times = tuple(min(k * sample_s, horizon_s) for k in range(count + 1))
        blocks = [scipy.linalg.expm(a * t)[list(OUTPUT_ROWS)] for t in self.times]
        a_ss = a[np.ix_(_MOVING, _MOVING)]
        rest = np.zeros((5, 12))  # at rest the altitude error, roll and pitch are zero (their modes decay)
        rest[:2, _MOVING] = -a[np.ix_([6, 7], _MOVING)] @ np.linalg.inv(a_ss)
        blocks.append(rest)
        n = len(blocks)
        stacked = np.stack(blocks)  # (n, 5, 12)
        self._matrix = stacked.transpose(1, 0, 2).reshape(5 * n, 12)  # rows: all x, all y, all z, all roll, all pitch
        self.samples = n
        # A neighbour's motion under its own backup, from its velocity alone (level, at rest in rate): the same
        # response on both horizontal axes (the model is symmetric), another on z.
        self.neighbour_h = np.array([b[0, 0] for b in blocks])
        self.neighbour_v = np.array([b[2, 2] for b in blocks])

    @property
    def matrix(self) -> np.ndarray:
        """(5 samples, 12): a rollout's outputs (all x, all y, all z, all roll, all pitch) from its `delta`."""
        return self._matrix

    def delta(self, x: Sequence[float] | np.ndarray, z_hold: float, psi_hold: float) -> np.ndarray:
        """The rollout's start in the held heading's frame: body rates and velocities, dz, roll, pitch, dpsi."""
        d = np.asarray(x, dtype=float).copy()
        d[6] = d[7] = 0.0
        d[8] -= z_hold
        d[11] = math.remainder(d[11] - psi_hold, math.tau)
        return d

    def run(self, x: Sequence[float] | np.ndarray, z_hold: float, psi_hold: float) -> Rollout:
        """The backup rolled out from x, holding z_hold and psi_hold (NED positions, roll and pitch in rad)."""
        n = self.samples
        out = self._matrix @ self.delta(x, z_hold, psi_hold)
        dx, dy, dz = out[:n], out[n:2 * n], out[2 * n:3 * n]
        c, s = math.cos(psi_hold), math.sin(psi_hold)
        return Rollout(float(x[6]) + c * dx - s * dy, float(x[7]) + s * dx + c * dy, z_hold + dz,
                       out[3 * n:4 * n], out[4 * n:])
