"""Fakes of a flight's seams (groundstation.flight.interfaces) and a fake clock, for tests of the tick without processes.

`FakeLab` stands in for the world around one blimp: it produces the mocap samples, IMU packets and bridge statuses
a hovering blimp and a healthy bridge would, at the times a test chooses, and records every command the pilot sends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_bridge.shared import wire
from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.settings import LinkSettings
from groundstation.flight.interfaces import ImuSample, LinkInputs, OperatorCall
from groundstation.flight.link import LinkCounters
from groundstation.natnet.samples import MocapSample, NatNetStats
from groundstation.records import LogRecordBase, OperatorAction


class FakeClock:
    """A monotonic clock that moves only when told (`advance`, or `now = ...`)."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, dt: float) -> float:
        self.now += dt
        return self.now


@dataclass
class SentCommand:
    seq: int
    u: tuple[float, ...]
    armed: bool
    t: float
    stop: Any = 0  # the StopReason of a disarmed command


@dataclass
class FakeLink:
    """A StationLink: inputs are queued by the test, commands and telemetry are recorded."""

    bridge_alive: bool = True
    keys: Any = field(default_factory=lambda: blimp_keys(LinkSettings(), "01"))
    counters: Any = field(default_factory=LinkCounters)
    commands: list[SentCommand] = field(default_factory=list)
    estops_sent: int = 0
    telemetry: list[bytes] = field(default_factory=list)
    pending: LinkInputs = field(default_factory=LinkInputs)

    def poll(self, now: float) -> LinkInputs:
        out, self.pending = self.pending, LinkInputs()
        return out

    def send_command(self, u: Any, armed: bool, t_send: float, stop: Any = 0) -> int:
        self.commands.append(SentCommand(len(self.commands) + 1, tuple(float(v) for v in u), armed, t_send, stop))
        return len(self.commands)

    def send_estop(self, reason: int = 0) -> None:
        self.estops_sent += 1

    def publish_telemetry(self, payload: bytes) -> None:
        self.telemetry.append(payload)


@dataclass
class FakeLog:
    """A RecordSink that keeps (record, t) in order."""

    path: Path = Path("fake-flight.mcap")
    records: list[tuple[LogRecordBase, float]] = field(default_factory=list)

    def write_record(self, record: LogRecordBase, t: float) -> bool:
        self.records.append((record, t))
        return True

    def of(self, cls: type) -> list:
        return [r for r, _ in self.records if isinstance(r, cls)]


class FakeMocap:
    """A MocapSource: samples are handed to `on_sample` by the test (or at `poll`, when queued)."""

    def __init__(self) -> None:
        self.on_sample = None
        self.on_frame_end = None
        self.stats = NatNetStats()
        self.queued: list[MocapSample] = []
        self.started = self.stopped = False
        self.polls = 0

    async def start(self) -> None:
        self.started = True

    async def stop(self) -> None:
        self.stopped = True

    def warm(self) -> None:
        self.warmed = getattr(self, "warmed", 0) + 1

    def poll(self) -> None:
        self.polls += 1
        queued, self.queued = self.queued, []
        for sample in queued:
            self.on_sample(sample)


class FakeLab:
    """The world of one blimp hovering at `position`: mocap, IMU and bridge status on demand."""

    def __init__(self, clock: FakeClock, link: FakeLink, position=(0.0, 0.0, -1.0)) -> None:
        self.clock, self.link = clock, link
        self.position = tuple(position)
        self.quaternion = (1.0, 0.0, 0.0, 0.0)
        self.euler = (0.0, 0.0, 0.0)
        self.tracking_valid = True
        self.frame = 0
        self.imu_seq = 0
        self.status_seq = 0

    def mocap(self, latency_s: float = 0.005) -> MocapSample:
        now = self.clock()
        self.frame += 1
        return MocapSample(self.frame, 1, now - latency_s, now, now - 0.001, self.position, self.quaternion, self.euler,
                           self.tracking_valid, 0.0001, clock_synced=True)

    def imu(self) -> None:
        now = self.clock()
        self.imu_seq += 1
        packet = wire.ImuPacket(self.imu_seq, int((now - 0.002) * 1e9), int(now * 1e9), (0.0, 0.0, 0.0),
                                self.quaternion, (0.0, 0.0, 0.0))
        self.link.pending.imu.append(ImuSample(self.imu_seq, now - 0.002, now, packet))

    def status(self, state: wire.BridgeState = wire.BridgeState.ACTIVE) -> None:
        self.status_seq += 1
        self.link.pending.status = wire.BridgeStatus(seq=self.status_seq, t_pub_ns=int(self.clock() * 1e9), state=state)
        self.link.pending.status_arrival = self.clock()

    def operator(self, action: OperatorAction, asker: str = "operator-test") -> None:
        self.link.pending.operator.append(OperatorCall(action, asker))

    def estop(self, source: str = "dashboard") -> None:
        self.link.pending.estops.append(source)


def nan_free(values) -> bool:
    return all(math.isfinite(v) for v in values)
