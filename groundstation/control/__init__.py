"""Controllers behind one interface: `controller.step(t, x, reference) -> ControlOutput`.

`make_controller(kind, config, rate_hz)` builds the named one from the system configuration: "fbl-cbf" (the
paper's FBL + HOCBF), "fbl" (FBL alone), "lqr", "nmpc" (the paper's NMPC, IPOPT) or "nmpc-rti" (its real-time
iteration). CasADi is imported only when an NMPC is built. For a fleet, pass `fleet_size` and call
`controller.set_neighbours(...)` before each step (only fbl-cbf acts on them: the separation barrier).
"""

from __future__ import annotations

from groundstation.config import ControllerKind, SystemConfig
from groundstation.control.base import CbfReport, Controller, ControllerError, ControlOutput, SolverReport
from groundstation.control.fbl import FeedbackLinearization
from groundstation.control.fbl_cbf import FblCbfController
from groundstation.control.hocbf import Envelope, HocbfFilter
from groundstation.control.lqr import LqrController
from groundstation.control.room import RoomBarrier
from groundstation.control.separation import Neighbour, SeparationBarrier, neighbour_from_state
from groundstation.model import BlimpModel

__all__ = [
    "CbfReport",
    "ControlOutput",
    "Controller",
    "ControllerError",
    "Envelope",
    "FblCbfController",
    "FeedbackLinearization",
    "HocbfFilter",
    "LqrController",
    "Neighbour",
    "SeparationBarrier",
    "SolverReport",
    "actuator_envelope",
    "make_controller",
    "neighbour_from_state",
    "separation_capacity",
]


def actuator_envelope(config: SystemConfig) -> Envelope:
    """The fans' wrench envelope (A w <= b, exact) from the gondola's mixer and thrust tables."""
    import numpy as np

    from firmware_bridge.shared.mixer import Mixer

    env = Mixer(config.actuators).envelope
    return Envelope(np.array(env.rows, dtype=float), np.array(env.bounds, dtype=float))


def separation_capacity(config: SystemConfig, fleet_size: int) -> int:
    """Separation rows in each blimp's QP for a fleet of `fleet_size`: one per other blimp, at most
    `fleet.max_neighbours` (then the nearest get a row); 0 for a single blimp or with `fleet.separation` off."""
    if fleet_size < 1:
        raise ValueError(f"a fleet has at least one blimp, got {fleet_size}")
    if not config.fleet.separation:
        return 0
    return min(fleet_size - 1, config.fleet.max_neighbours)


def make_controller(kind: ControllerKind, config: SystemConfig, rate_hz: float | None = None,
                    model: BlimpModel | None = None, gamma: float | None = None, fleet_size: int = 1) -> Controller:
    """The configured controller of the given kind, on `model` (default: the configured vehicle).

    `fleet_size`: how many blimps fly together (this one included). With more than one and `fleet.separation` on,
    fbl-cbf gets the pairwise separation barrier (`separation_capacity` rows in its QP) and acts on the neighbours
    passed to `set_neighbours` before each step; the other kinds accept neighbours and ignore them. (An fbl-cbf
    built with `fleet_size` 1 still builds the barrier, with `fleet.max_neighbours` rows, if neighbours arrive.)
    """
    model = model or BlimpModel(config.vehicle)
    rate = rate_hz or config.loop.rate_hz
    if kind == "lqr":
        return LqrController(model, config.controller.lqr, rate)
    if kind == "nmpc":
        from groundstation.control.nmpc import IpoptNmpc  # CasADi is loaded only for these

        return IpoptNmpc(model, config.controller.nmpc, config, rate, actuator_envelope(config))
    if kind == "nmpc-rti":
        from groundstation.control.nmpc_rti import RtiNmpc

        return RtiNmpc(model, config.controller.nmpc, config, rate, actuator_envelope(config))
    fbl = FeedbackLinearization(model, config.controller.fbl)
    if kind == "fbl":
        return fbl
    if kind == "fbl-cbf":
        capacity = separation_capacity(config, fleet_size)
        envelope = actuator_envelope(config)
        fleet = config.fleet
        room = RoomBarrier(config.room) if config.room.barriers else None
        room_rows = room.ROWS if room is not None else 0

        def filter_for(separation_rows: int) -> HocbfFilter:
            return HocbfFilter(config.controller.cbf, envelope, separation_rows, fleet.separation_slack_weight,
                               room_rows, config.room.slack_weight)

        def with_separation(rows: int) -> tuple[HocbfFilter, SeparationBarrier]:
            return filter_for(rows), SeparationBarrier(fleet, rows)

        if capacity:
            safety, separation = with_separation(capacity)
        else:
            safety, separation = filter_for(0), None
        if gamma is not None:
            safety.set_gamma(gamma)
        late = (lambda: with_separation(fleet.max_neighbours)) if fleet.separation and not capacity else None
        return FblCbfController(fbl, safety, separation, late, room)
    raise ValueError(f"unknown controller {kind!r}: expected fbl-cbf, fbl, lqr, nmpc or nmpc-rti")
