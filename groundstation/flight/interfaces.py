"""The seams of a flight: what it reads from and writes to, as interfaces the real pieces and the tests' fakes share.

| interface | the real one | what the flight uses |
|---|---|---|
| `MocapSource` | groundstation.natnet.client.NatNetClient | `on_sample`, `on_frame_end`, `start()`, `stop()`, `poll()`, `stats` |
| `StationLink` | groundstation.flight.link.GroundLink (Zenoh) | `poll(now)`, `send_command(...)`, `send_estop()`, `publish_telemetry(...)`, `bridge_alive`, `keys`, `counters` |
| `RecordSink` | groundstation.logs.flightlog.FlightLog | `write_record(record, t)`, `path` |
| `StatusOutput` | a line on stdout (`fly` without a terminal) | called with a Telemetry once a second |
| `Clock` | time.monotonic | every time the tick takes |
"""  # noqa: E501 -- a Markdown table row cannot be wrapped

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from firmware_bridge.shared import wire
from firmware_bridge.shared.keys import BlimpKeys
from groundstation.natnet.samples import MocapSample
from groundstation.records import LogRecordBase, OperatorAction, Telemetry, TruthRecord

Clock = Callable[[], float]
"""Monotonic seconds (time.monotonic in a flight; a fake clock in tests)."""

StatusOutput = Callable[[Telemetry], None]
"""Shows the newest telemetry somewhere (once a second); must never block."""


@dataclass
class ImuSample:
    seq: int
    t_read: float  # sensor read time on the local clock
    t_arrival: float
    packet: wire.ImuPacket


@dataclass(frozen=True)
class OperatorCall:
    """An operator request as the station took it: the action, and who asked: `operator-<name>`, from the request's
    key blimp/<id>/operator/<name>, which only that certificate may put (never the request's own `source`)."""

    action: OperatorAction
    asker: str


@dataclass
class LinkInputs:
    """What the link brought since the previous poll."""

    imu: list[ImuSample] = field(default_factory=list)
    status: wire.BridgeStatus | None = None
    status_arrival: float = math.nan
    bridge_events: list[bool] = field(default_factory=list)  # liveliness: True = appeared, False = gone
    estops: list[str] = field(default_factory=list)  # sources of e-stop messages
    operator: list[OperatorCall] = field(default_factory=list)
    truth: list[tuple[float, TruthRecord]] = field(default_factory=list)  # (time, true state) from the emulator
    timing: list[wire.CommandTiming] = field(default_factory=list)  # per applied command, bridge clock


class MocapSource(Protocol):
    """Mocap samples of the flown rigid body, delivered to `on_sample` as they arrive."""

    on_sample: Callable[[MocapSample], None] | None
    on_frame_end: Callable[[int, float, int], None] | None  # (frame number, arrival, superseded) after the samples
    stats: Any

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    def poll(self) -> Any:
        """Deliver whatever already waits (called first in every tick)."""
        ...

    def warm(self) -> None:
        """Exercise the receive path on the last frame without changing anything (before the next frame)."""
        ...


class StationLink(Protocol):
    """The ground station's side of one blimp's link."""

    bridge_alive: bool
    keys: BlimpKeys
    counters: Any

    def poll(self, now: float) -> LinkInputs: ...

    def send_command(self, u: Any, armed: bool, t_send: float, stop: wire.StopReason = wire.StopReason.NONE) -> int:
        """Publish one command; returns its sequence number. `stop`: why a disarmed command stops the fans."""
        ...

    def send_estop(self, reason: int = 0) -> None: ...

    def publish_telemetry(self, payload: bytes) -> None: ...


class RecordSink(Protocol):
    """Where a flight's records go (never blocks, never raises)."""

    path: Path

    def write_record(self, record: LogRecordBase, t: float) -> bool: ...


class RemoteNeighbours(Protocol):
    """The blimps of the fleet that other stations fly (groundstation.flight.fleet_share.FleetShare)."""

    remote: list[str]  # their ids
    on_change: Callable[[str], None] | None  # set by the Flight: a neighbour lost or back, in words

    def observe(self, sample: MocapSample) -> None: ...  # every accepted mocap sample (Motive's clock)

    def neighbours(self) -> list[Any]: ...  # in the tick: each one as a separation Neighbour (with its margin)

    def service(self, now: float, states: Sequence[Any]) -> None: ...  # after the tick: theirs in, ours out
