"""Feedback linearization (Theorem 1): u = B(x)^-1 (q - A(x)), q = -k1 e - k2 e_dot + yd_ddot.

A and B come from the model's output dynamics (sigma = x, y, z, psi); nothing is hand-expanded here.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.config import FblSettings
from groundstation.control.base import Controller, ControllerError, ControlOutput
from groundstation.model import OUTPUT_ROWS, BlimpModel
from groundstation.rotations import GimbalLockError, wrap_pi
from groundstation.trajectory import Reference

# Theorem 1: B(x) is invertible iff beta_1, beta_2 != 0 (checked once) and cos(phi), cos(theta) != 0 (per tick).
MIN_COS = 1e-6
_ROWS = list(OUTPUT_ROWS)


def tracking_error(x: np.ndarray, reference: Reference) -> np.ndarray:
    """e = sigma - y_d with the yaw error wrapped into (-pi, pi]."""
    e = np.array([x[6], x[7], x[8], x[11]]) - reference.y
    e[3] = wrap_pi(float(e[3]))
    return e


class FeedbackLinearization(Controller):
    """The nominal controller of the paper: exact input-output linearization of (x, y, z, psi)."""

    name = "fbl"

    def __init__(self, model: BlimpModel, gains: FblSettings) -> None:
        beta_1, beta_2 = model.beta()
        scale = max(model.M[3, 3], model.M[4, 4])
        if abs(beta_1) < 1e-9 * scale or abs(beta_2) < 1e-9 * scale:
            raise ControllerError(f"beta_1 = {beta_1:.3g}, beta_2 = {beta_2:.3g}: I = m r_gb r_tg, the blimp is not feedback linearizable")
        self.model = model
        self.k1 = np.asarray(gains.k1, dtype=float)
        self.k2 = np.asarray(gains.k2, dtype=float)

    def virtual_input(self, x: np.ndarray, reference: Reference,
                      error_limit: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, e, a, b, eta_dot): the virtual input q = -k1 e - k2 e_dot + yd_ddot, the tracking error, the output
        dynamics eta_ddot = a + b u and eta_dot = J nu.

        `error_limit` (m): the position error's norm is saturated at it in q (the returned e is the true error).
        """
        if not np.all(np.isfinite(x)):
            raise ControllerError(f"non-finite state: {x}")
        try:
            a, b, eta_dot = self.model.output_dynamics(x)
        except GimbalLockError as exc:
            raise ControllerError(str(exc)) from exc
        e = tracking_error(x, reference)
        e_dot = eta_dot[_ROWS] - reference.y_dot  # sigma_dot = W J nu
        if error_limit is None:
            q = -self.k1 * e - self.k2 * e_dot + reference.y_ddot
        else:  # a fleet member held back by its separation barrier: a bounded pull (docs/controller.md)
            e_pull = e.copy()
            norm = math.sqrt(float(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]))
            if norm > error_limit:
                e_pull[:3] *= error_limit / norm
            q = -self.k1 * e_pull - self.k2 * e_dot + reference.y_ddot
        return q, e, a, b, eta_dot

    def command(self, x: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """u = B(x)^-1 (q - A(x)), A and B the rows (x, y, z, psi) of the output dynamics a, b."""
        if abs(math.cos(x[9])) < MIN_COS:
            raise ControllerError(f"B(x) is singular at phi = {math.degrees(x[9]):.4f} deg (Theorem 1 excludes +-90 deg)")
        try:
            return np.linalg.solve(b[_ROWS], q - a[_ROWS])
        except np.linalg.LinAlgError as exc:
            raise ControllerError(f"B(x) is singular: {exc}") from exc

    def nominal(self, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(u_fbl, e, a, b, eta_dot): the FBL input, the tracking error, eta_ddot = a + b u and eta_dot = J nu."""
        q, e, a, b, eta_dot = self.virtual_input(x, reference)
        return self.command(x, q, a, b), e, a, b, eta_dot

    def prepare(self, t: float, x: np.ndarray, reference: Reference) -> None:
        """The nominal command for a predicted state, discarded (warms the code the next step runs; no state)."""
        self.nominal(x, reference)

    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        u, e, _, _, _ = self.nominal(x, reference)
        return ControlOutput(u=u, u_nominal=u, cbf=None, error=e)
