"""Injected controller and timing faults: tests of the runtime assurance (docs/safety.md).

The lock-step simulator takes them as `SimOptions.faults`; an emulated flight (`fly --emulator`) takes the controller
faults of `emulator.faults` (their times from the trajectory's start), its pilots wrapping their controllers.

- `controller_fail`: from `t_s` on (for `duration_s`, inf: for good) the controller raises ControllerError;
- `controller_garbage`: ... it returns a non-finite command;
- `mocap_freeze`: no mocap sample reaches the estimator (it coasts) for `duration_s`;
- `deadline_streak`: every release is missed (counted as the deadline monitor would) for `duration_s`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from groundstation.control.base import Controller, ControllerError, ControlOutput
from groundstation.trajectory import Reference

FaultKind = Literal["controller_fail", "controller_garbage", "mocap_freeze", "deadline_streak"]


@dataclass(frozen=True)
class SimFault:
    kind: FaultKind
    t_s: float
    duration_s: float = math.inf

    def active(self, t: float) -> bool:
        return self.t_s <= t < self.t_s + self.duration_s


def active(faults: tuple[SimFault, ...], kind: FaultKind, t: float) -> bool:
    """Whether a fault of this kind is active at t."""
    return any(f.kind == kind and f.active(t) for f in faults)


class FaultyController(Controller):
    """The controller, failing or returning garbage while a controller fault is active."""

    def __init__(self, inner: Controller, faults: tuple[SimFault, ...]) -> None:
        self.inner = inner
        self.name = inner.name  # type: ignore[misc]  # the wrapped controller's name, per instance
        self.faults = faults

    def set_neighbours(self, neighbours: Iterable[Any]) -> None:
        self.inner.set_neighbours(neighbours)

    def prepare(self, t: float, x: np.ndarray, reference: Reference) -> None:
        self.inner.prepare(t, x, reference)

    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        if active(self.faults, "controller_fail", t):
            raise ControllerError("injected controller failure")
        out = self.inner.step(t, x, reference)
        if active(self.faults, "controller_garbage", t):
            garbage = np.full(4, math.nan)
            return ControlOutput(u=garbage, u_nominal=garbage, cbf=out.cbf, error=out.error, solver=out.solver)
        return out
