"""What every controller returns, and the interface they share (FBL + HOCBF, FBL alone, LQR, NMPC)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from groundstation.records import CbfStatus, SolverReport
from groundstation.trajectory import Reference


class ControllerError(RuntimeError):
    """The controller cannot produce a command for this state (a singular B, a non-finite state, ...)."""


@dataclass
class CbfReport:
    """What the safety filter did on one tick."""

    status: CbfStatus                # solved, inactive (no QP needed), infeasible_relaxed, solver_failed
    active: tuple[str, ...] = ()     # rows active at the answer: "cbf_phi", "cbf_theta", "cbf_yaw", "room_<wall>", "sep_<id>", "actuators"
    barrier: dict[str, float] = field(default_factory=dict)   # h_i at this state (separation: |p_i - p_j|^2 - d^2, m^2)
    psi: dict[str, float] = field(default_factory=dict)       # Psi_i = L_f h_i + gamma_i h_i
    slack: float = 0.0               # attitude-row violation accepted by the relaxed QP (0 when the hard QP was feasible)
    iterations: int = 0
    solve_time_s: float = 0.0
    separation_slack: float = 0.0    # the same for the separation rows (m^2/s^2; far costlier, so normally 0)
    room_slack: float = 0.0          # the same for the room rows (m/s^2; as costly as separation)


@dataclass
class ControlOutput:
    """One controller step: the command, the nominal command before the safety filter, and diagnostics."""

    u: np.ndarray                    # (fx, fy, fz, tau_z) to send
    u_nominal: np.ndarray            # FBL (or LQR) command before the safety filter; NMPC: the plan's input before envelope scaling
    cbf: CbfReport | None = None
    error: np.ndarray | None = None  # (x, y, z, psi) tracking error
    solver: SolverReport | None = None  # NMPC: ladder rung and solver statistics


class Controller(ABC):
    """controller.step(t, x, reference) -> ControlOutput, with x the 12-state of the paper.

    The optional methods are no-ops here, so the flight calls them on every controller without asking which has
    them: `prepare` (warm the code the next step runs, before a frame is expected) and `set_neighbours` (the other
    blimps of a fleet: groundstation.control.separation's Neighbour objects or (id, position NED, velocity NED)
    tuples, estimated from the same mocap frame, set before `step` on each tick and held until the next call).
    Only fbl-cbf built for a fleet acts on neighbours (the separation barrier); for every other controller the
    supervisor's separation monitor is then the only protection.
    """

    name: ClassVar[str] = "controller"

    @abstractmethod
    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        """The command for state `x` at trajectory time `t` (raises ControllerError when there is none)."""

    def prepare(self, t: float, x: np.ndarray, reference: Reference) -> None:  # noqa: B027 -- optional, no-op by default
        """Work on a predicted state and discard the result (no state may change). Default: nothing to warm."""

    def set_neighbours(self, neighbours: Iterable[Any]) -> None:  # noqa: B027 -- optional, no-op by default
        """The fleet's other blimps for the next steps. Default: accepted and ignored (no separation barrier)."""
