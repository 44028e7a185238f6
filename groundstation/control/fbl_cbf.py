"""The paper's controller: FBL nominal command, then the HOCBF QP that keeps roll and pitch within limits.

Built for a fleet (`make_controller(..., fleet_size=N)` with `fleet.separation` on) it also carries the pairwise
separation barrier (groundstation.control.separation): `set_neighbours` before each `step`. With `room.barriers` on
(the default) the room's walls, floor and ceiling are six more rows (groundstation.control.room).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from groundstation.control.base import Controller, ControlOutput
from groundstation.control.fbl import FeedbackLinearization
from groundstation.control.hocbf import BarrierRow, HocbfFilter
from groundstation.control.room import RoomBarrier
from groundstation.control.separation import CheckedNeighbours, NeighbourLike, SeparationBarrier
from groundstation.trajectory import Reference


class FblCbfController(Controller):
    """u* = argmin ||mu - u_fbl(x)||^2 s.t. the HOCBF rows, the room rows, the separation rows (fleet) and the fans'
    envelope."""

    name = "fbl-cbf"

    def __init__(self, fbl: FeedbackLinearization, safety_filter: HocbfFilter,
                 separation: SeparationBarrier | None = None,
                 late_separation: Callable[[], tuple[HocbfFilter, SeparationBarrier]] | None = None,
                 room: RoomBarrier | None = None) -> None:
        """`late_separation`: builds the filter and barrier to switch to if neighbours arrive at a controller built
        without the barrier (see `set_neighbours`); None: neighbours are then ignored. `room`: the room's rows (the
        filter must have been built with as many `room_rows`)."""
        if separation is not None and separation.capacity != safety_filter.separation_rows:
            raise ValueError(f"the separation barrier has {separation.capacity} rows, the QP {safety_filter.separation_rows}")
        if (room.ROWS if room is not None else 0) != safety_filter.room_rows:
            raise ValueError(f"the room has {room.ROWS if room is not None else 0} rows, the QP {safety_filter.room_rows}")
        self.room = room
        self.fbl = fbl
        self.filter = safety_filter
        self.separation = separation
        self._late_separation = late_separation

    def set_neighbours(self, neighbours: Iterable[NeighbourLike]) -> None:
        """The fleet's other blimps for the next steps (Neighbour, (id, 12-state) or (id, position NED, velocity
        NED)); held until the next call.

        A controller built for one blimp (`fleet_size` 1) with `fleet.separation` on builds its barrier at the
        first call with neighbours (`fleet.max_neighbours` rows; one OSQP setup, then fixed): a flight that sets
        neighbours before arming, as a fleet does every frame, pays it before the first command. Built with
        separation off, neighbours are ignored.
        """
        if type(neighbours) is not CheckedNeighbours:  # (those are a list already, and stay what they are)
            neighbours = list(neighbours)
        if self.separation is None and neighbours and self._late_separation is not None:
            safety, separation = self._late_separation()
            safety.gamma = dict(self.filter.gamma)  # a trajectory's gamma override carries over
            safety.counters = self.filter.counters
            self.filter, self.separation, self._late_separation = safety, separation, None
        if self.separation is not None:
            self.separation.set_neighbours(neighbours)

    def _fleet_nominal(self, x: np.ndarray, reference: Reference
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[BarrierRow]]:
        """(u_nom, e, a, b, eta_dot, separation rows) of a fleet member.

        With neighbours: the position error's pull is bounded by `fleet.error_limit_m` (held back by the barrier a
        blimp's error grows, and the FBL's lightly damped error dynamics, zeta = 0.24 with the paper's gains, would
        press it into the barrier and overshoot its goal once free), and the swerve (deadlock breaking) is added
        to the virtual input before the one solve for u."""
        sep = self.separation
        if sep is None or not sep.count:
            return (*self.fbl.nominal(x, reference), [])
        q, e, a, b, eta_dot = self.fbl.virtual_input(x, reference, sep.error_limit)
        sep_rows, swerve = sep.evaluate(x[6:9], eta_dot[:3], q[:3], a[:3], b[:3])
        if swerve is not None:
            q = q.copy()
            q[:3] += swerve
        return self.fbl.command(x, q, a, b), e, a, b, eta_dot, sep_rows

    def prepare(self, t: float, x: np.ndarray, reference: Reference) -> None:
        """The model terms, the barrier rows and the QP for a predicted state, discarded: warms the code and data the
        next step runs. The QP is solved on twins of the flight's OSQP problems (`HocbfFilter.warm`), so the flight's
        warm start and counters stay its own. In a replayed line x8 (tools/bench_tick.py, 4 rounds interleaved) the
        step after it took 207 us at the median against 235 us without the solve (docs/timing.md). A fleet member
        does not solve: the solve costs ~100 us of CPU a blimp, and eight blimps' preparations (2.1 ms with it, 1.0-1.4
        ms without) would outlast `loop.prepare_lead_s` (1.5 ms) and delay the tick of the frame they prepare for."""
        if self.separation is not None:  # a fleet member: no solve (see above)
            _u, _e, a, b, eta_dot, _rows = self._fleet_nominal(x, reference)
            self.filter.rows(x, a, b, eta_dot[3:6], reference)
            return
        u_nom, _e, a, b, eta_dot = self.fbl.nominal(x, reference)
        rows = self.filter.rows(x, a, b, eta_dot[3:6], reference)
        if self.room is not None:
            rows += self.room.rows(x[6:9], eta_dot[:3], a[:3], b[:3])
        self.filter.warm(u_nom, rows)

    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        if self.separation is None:  # one blimp: the paper's controller (and the room), nothing else on its path
            u_nom, e, a, b, eta_dot = self.fbl.nominal(x, reference)
            rows = self.filter.rows(x, a, b, eta_dot[3:6], reference)
            sep_rows: list[BarrierRow] = []
        else:
            u_nom, e, a, b, eta_dot, sep_rows = self._fleet_nominal(x, reference)
            rows = self.filter.rows(x, a, b, eta_dot[3:6], reference)
        if self.room is not None:
            rows += self.room.rows(x[6:9], eta_dot[:3], a[:3], b[:3])
        rows += sep_rows
        u, report = self.filter.filter(u_nom, rows)
        return ControlOutput(u=u, u_nominal=u_nom, cbf=report, error=e)
