"""LQR baseline on the model's own linearisation about hover (the paper's Q and R), gain computed once.

The model is linearised numerically about a level hover at rest (central differences of `BlimpModel.derivative`,
so it carries the same mass-matrix coupling FBL uses) and, by default, discretised with a zero-order hold at the
loop rate; the gain comes from the discrete (or continuous) algebraic Riccati equation (scipy).

The blimp's dynamics do not depend on its heading or position, so the hover linearisation holds at any yaw if the
errors are expressed in the frame it was made in. Errors, in the state order (v, w, p, Theta):
- position error rotated from NED into the heading frame: Rz(psi)^T (p - p_ref);
- velocity error in the body frame: v - R_b^n^T v_ref (the reference velocity is world-frame);
- angular-rate error: w - T^-1 (0, 0, psi_ref_dot);
- attitude error: (phi, theta, wrap(psi - psi_ref)).
(The paper's LQR mixed body-frame velocities with world-frame references and recomputed the gain every tick.)
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from groundstation.config import LqrSettings
from groundstation.control.base import Controller, ControllerError, ControlOutput
from groundstation.model import INPUT_SIZE, STATE_SIZE, BlimpModel, euler_rate_matrix, rotation
from groundstation.rotations import GimbalLockError, wrap_pi
from groundstation.trajectory import Reference


def linearize(model: BlimpModel, x0: np.ndarray | None = None, u0: np.ndarray | None = None,
              h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) = (df/dx, df/du) at (x0, u0) by central differences of the model's derivative."""
    x0 = np.zeros(STATE_SIZE) if x0 is None else np.asarray(x0, float)
    u0 = np.zeros(INPUT_SIZE) if u0 is None else np.asarray(u0, float)
    a = np.zeros((STATE_SIZE, STATE_SIZE))
    b = np.zeros((STATE_SIZE, INPUT_SIZE))
    for i in range(STATE_SIZE):
        dx = np.zeros(STATE_SIZE)
        dx[i] = h
        a[:, i] = (np.asarray(model.derivative(x0 + dx, u0)) - np.asarray(model.derivative(x0 - dx, u0))) / (2 * h)
    for j in range(INPUT_SIZE):
        du = np.zeros(INPUT_SIZE)
        du[j] = h
        b[:, j] = (np.asarray(model.derivative(x0, u0 + du)) - np.asarray(model.derivative(x0, u0 - du))) / (2 * h)
    return a, b


def lqr_gain(model: BlimpModel, settings: LqrSettings, rate_hz: float) -> np.ndarray:
    """K (4 x 12) such that u = -K e minimises the paper's quadratic cost."""
    a, b = linearize(model)
    q = np.diag(settings.q_diag)
    # The paper's R spans 2.5e3 (fz) to 1e8 (tau_z): solved as is, the Riccati equation is ill-conditioned (scipy
    # fails to reorder the pencil at some rates). Inputs are scaled to u' = sqrt(R) u, so R' = I; the gain is mapped back.
    scale = np.diag(1.0 / np.sqrt(np.asarray(settings.r_diag, dtype=float)))
    b = b @ scale
    if settings.discrete:
        dt = 1.0 / rate_hz
        n, m = a.shape[0], b.shape[1]
        block = np.zeros((n + m, n + m))
        block[:n, :n] = a
        block[:n, n:] = b
        ed = scipy.linalg.expm(block * dt)
        ad, bd = ed[:n, :n], ed[:n, n:]
        p = scipy.linalg.solve_discrete_are(ad, bd, q, np.eye(m))
        return scale @ np.linalg.solve(np.eye(m) + bd.T @ p @ bd, bd.T @ p @ ad)
    p = scipy.linalg.solve_continuous_are(a, b, q, np.eye(b.shape[1]))
    return scale @ (b.T @ p)


class LqrController(Controller):
    """u = -K e with the gain computed once (for the loop rate it runs at)."""

    name = "lqr"

    def __init__(self, model: BlimpModel, settings: LqrSettings, rate_hz: float) -> None:
        self.model = model
        self.rate_hz = float(rate_hz)
        self.gain = lqr_gain(model, settings, rate_hz)

    def error_state(self, x: np.ndarray, reference: Reference) -> np.ndarray:
        """The 12-vector of errors in the frames of the hover linearisation (see the module docstring)."""
        phi, theta, psi = float(x[9]), float(x[10]), float(x[11])
        try:
            t = euler_rate_matrix(phi, theta)
        except GimbalLockError as exc:
            raise ControllerError(str(exc)) from exc
        r = rotation((phi, theta, psi))
        c, s = math.cos(psi), math.sin(psi)
        rz_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        e = np.empty(STATE_SIZE)
        e[0:3] = x[0:3] - r.T @ reference.y_dot[:3]
        e[3:6] = x[3:6] - np.linalg.solve(t, np.array([0.0, 0.0, reference.y_dot[3]]))
        e[6:9] = rz_t @ (x[6:9] - reference.y[:3])
        e[9] = phi
        e[10] = theta
        e[11] = wrap_pi(psi - reference.y[3])
        return e

    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        if not np.all(np.isfinite(x)):
            raise ControllerError(f"non-finite state: {x}")
        e = self.error_state(x, reference)
        u = -self.gain @ e
        track = np.array([x[6], x[7], x[8], x[11]]) - reference.y
        track[3] = wrap_pi(float(track[3]))
        return ControlOutput(u=u, u_nominal=u, cbf=None, error=track)
