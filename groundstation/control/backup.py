"""The backup controller of the runtime assurance: brake and hold (docs/safety.md, "Runtime assurance").

A linear law on the body-frame velocities and rates, the altitude and the heading, chosen to be simple enough to
verify (its linearisation about hover is stable, `closed_loop_matrix`, eigenvalues in docs/safety.md):

    fx    = -k_v vx - k_q wy          brake; the rate term damps the 0.51 Hz pitch swing that braking excites
    fy    = -k_v vy + k_q wx          (torque_x = -r fy, hence the other sign)
    fz    = -k_z (z - z_hold) - k_vz vz
    tau_z = -k_psi (psi - psi_hold) - k_r wz

then scaled into the fans' envelope along its own direction (as the bridge's mixer would). It does not hold the
horizontal position: x and y are the integrals of decaying velocities, so the blimp comes to rest a finite distance
on (two eigenvalues at zero; every other mode decays). The gains are small on purpose: from 0.5 m/s the braking
force is 0.02 N, whose steady pitch (r_tg fx / (r_gb m g) = 4 rad/N) stays inside the 5 deg limit.

Plain floats (no numpy): the command is a handful of products, and numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from groundstation.config import BackupSettings
from groundstation.control.base import Controller, ControllerError, ControlOutput
from groundstation.control.fbl import tracking_error
from groundstation.control.hocbf import Envelope
from groundstation.model import BlimpModel, hover_state
from groundstation.rotations import wrap_pi
from groundstation.trajectory import Reference

Command = tuple[float, float, float, float]


class BrakeAndHold(Controller):
    """u = backup law at x for the held altitude and heading, within the envelope."""

    name = "backup"

    def __init__(self, settings: BackupSettings, envelope: Envelope | None = None) -> None:
        self.settings = settings
        self.k_v, self.k_q = float(settings.velocity_gain), float(settings.swing_damping)
        self.k_z, self.k_vz = float(settings.altitude_gain), float(settings.climb_damping)
        self.k_psi, self.k_r = float(settings.heading_gain), float(settings.yaw_damping)
        self._rows: tuple[tuple[float, float, float, float, float], ...] = ()
        if envelope is not None:
            self._rows = tuple((*(float(a) for a in row), float(b)) for row, b in zip(envelope.A, envelope.b))  # type: ignore[misc]
        self.z_hold = math.nan
        self.psi_hold = math.nan

    def hold(self, x: Sequence[float] | np.ndarray) -> None:
        """Hold the altitude and heading of state x from now on (the switch calls this when it engages)."""
        self.z_hold, self.psi_hold = float(x[8]), float(x[11])

    @property
    def holding(self) -> bool:
        return math.isfinite(self.z_hold)

    def law(self, x: Sequence[float] | np.ndarray, z_hold: float, psi_hold: float) -> Command:
        """The linear law, unsaturated."""
        vx, vy, vz, wx, wy, wz = (float(c) for c in x[:6])
        return (-self.k_v * vx - self.k_q * wy,
                -self.k_v * vy + self.k_q * wx,
                -self.k_z * (float(x[8]) - z_hold) - self.k_vz * vz,
                -self.k_psi * wrap_pi(float(x[11]) - psi_hold) - self.k_r * wz)

    def saturate(self, u: Command) -> Command:
        """u scaled into the envelope along its own direction (the largest alpha <= 1 with A alpha u <= b)."""
        alpha = 1.0
        for a0, a1, a2, a3, b in self._rows:
            au = a0 * u[0] + a1 * u[1] + a2 * u[2] + a3 * u[3]
            if au > b and au > 0.0:
                alpha = min(alpha, b / au)
        if alpha >= 1.0:
            return u
        return (u[0] * alpha, u[1] * alpha, u[2] * alpha, u[3] * alpha)

    def command(self, x: Sequence[float] | np.ndarray) -> Command:
        """The backup's command at x for the held targets (held at x first if nothing is held yet)."""
        if not self.holding:
            self.hold(x)
        return self.saturate(self.law(x, self.z_hold, self.psi_hold))

    # ------------------------------------------------------------------------ the Controller interface
    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        if not all(math.isfinite(float(c)) for c in x):
            raise ControllerError(f"non-finite state: {x}")
        u = np.array(self.command(x))
        return ControlOutput(u=u, u_nominal=u.copy(), cbf=None, error=tracking_error(x, reference))


def closed_loop_matrix(model: BlimpModel, settings: BackupSettings, eps: float = 1e-6) -> np.ndarray:
    """A_cl = d/dx f(x, law(x)) at hover (z_hold = z, psi_hold = psi = 0), by central differences (12 x 12).

    The unsaturated law: at hover the command is zero, well inside the envelope.
    """
    law = BrakeAndHold(settings)
    x0 = hover_state()
    a = np.zeros((12, 12))
    for i in range(12):
        d = np.zeros(12)
        d[i] = eps
        plus = np.array(model.derivative(x0 + d, law.law(x0 + d, 0.0, 0.0)))
        minus = np.array(model.derivative(x0 - d, law.law(x0 - d, 0.0, 0.0)))
        a[:, i] = (plus - minus) / (2.0 * eps)
    return a


def hover_eigenvalues(model: BlimpModel, settings: BackupSettings) -> np.ndarray:
    """The eigenvalues of `closed_loop_matrix`, sorted by real part (the two of x and y at zero come last)."""
    ev = np.linalg.eigvals(closed_loop_matrix(model, settings))
    return ev[np.argsort(-np.abs(ev.real), kind="stable")]
