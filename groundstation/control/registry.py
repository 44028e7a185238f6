"""Which class flies which `ControllerKind`: one builder per kind, looked up by `make_controller`.

A new controller is one builder here (and its `ControllerKind` in records.py); nothing else names the kinds.
CasADi is imported only when an NMPC is built.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from groundstation.config import ControllerKind, SystemConfig
from groundstation.control.base import Controller
from groundstation.control.fbl import FeedbackLinearization
from groundstation.control.fbl_cbf import FblCbfController
from groundstation.control.hocbf import Envelope, HocbfFilter
from groundstation.control.lqr import LqrController
from groundstation.control.room import RoomBarrier
from groundstation.control.separation import SeparationBarrier
from groundstation.model import BlimpModel


@dataclass(frozen=True)
class ControllerBuild:
    """What a builder is given: the configuration, the tick rate, the vehicle model, a CBF gamma override (fbl-cbf
    only) and how many blimps fly together (this one included)."""

    config: SystemConfig
    rate_hz: float
    model: BlimpModel
    gamma: float | None
    fleet_size: int


ControllerBuilder = Callable[[ControllerBuild], Controller]


def actuator_envelope(config: SystemConfig) -> Envelope:
    """The fans' wrench envelope (A w <= b, exact) from the gondola's mixer and thrust tables."""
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


def _fbl(b: ControllerBuild) -> Controller:
    return FeedbackLinearization(b.model, b.config.controller.fbl)


def _fbl_cbf(b: ControllerBuild) -> Controller:
    config, fleet = b.config, b.config.fleet
    capacity = separation_capacity(config, b.fleet_size)
    envelope = actuator_envelope(config)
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
    if b.gamma is not None:
        safety.set_gamma(b.gamma)
    late = (lambda: with_separation(fleet.max_neighbours)) if fleet.separation and not capacity else None
    return FblCbfController(FeedbackLinearization(b.model, config.controller.fbl), safety, separation, late, room)


def _lqr(b: ControllerBuild) -> Controller:
    return LqrController(b.model, b.config.controller.lqr, b.rate_hz)


def _nmpc(b: ControllerBuild) -> Controller:
    from groundstation.control.nmpc import IpoptNmpc  # CasADi is loaded only for these

    return IpoptNmpc(b.model, b.config.controller.nmpc, b.config, b.rate_hz, actuator_envelope(b.config))


def _nmpc_rti(b: ControllerBuild) -> Controller:
    from groundstation.control.nmpc_rti import RtiNmpc

    return RtiNmpc(b.model, b.config.controller.nmpc, b.config, b.rate_hz, actuator_envelope(b.config))


CONTROLLERS: dict[ControllerKind, ControllerBuilder] = {
    ControllerKind.FBL_CBF: _fbl_cbf,
    ControllerKind.FBL: _fbl,
    ControllerKind.LQR: _lqr,
    ControllerKind.NMPC: _nmpc,
    ControllerKind.NMPC_RTI: _nmpc_rti,
}
"""Every controller kind's builder (a test checks that every ControllerKind has one)."""

RATE_FREE: frozenset[ControllerKind] = frozenset({ControllerKind.FBL_CBF, ControllerKind.FBL})
"""The kinds whose builder ignores the tick rate (continuous-time laws): a flight does not rebuild them when it learns
the camera's rate. Rebuilding an fbl-cbf (its OSQP problems) took 21.5 ms, two releases swallowed before arming in
every flight at 120 Hz (docs/timing.md). A test checks that they step the same built for any rate."""


def make_controller(kind: ControllerKind, config: SystemConfig, rate_hz: float | None = None,
                    model: BlimpModel | None = None, gamma: float | None = None, fleet_size: int = 1) -> Controller:
    """The configured controller of the given kind, on `model` (default: the configured vehicle).

    `fleet_size`: how many blimps fly together (this one included). With more than one and `fleet.separation` on,
    fbl-cbf gets the pairwise separation barrier (`separation_capacity` rows in its QP) and acts on the neighbours
    passed to `set_neighbours` before each step; the other kinds accept neighbours and ignore them. (An fbl-cbf
    built with `fleet_size` 1 still builds the barrier, with `fleet.max_neighbours` rows, if neighbours arrive.)
    """
    builder = CONTROLLERS.get(kind)  # a plain string equal to a kind finds it too (StrEnum)
    if builder is None:
        raise ValueError(f"unknown controller {kind!r}: expected {', '.join(k.value for k in CONTROLLERS)}")
    return builder(ControllerBuild(config, rate_hz or config.loop.rate_hz, model or BlimpModel(config.vehicle), gamma,
                                   fleet_size))
