"""What the lab emulator tells the process that started it, once everything listens (its "ready" message).

A typed record, pickled over the emulator's pipe (multiprocessing spawn: the child imports this module too):
where its NatNet server is, and for every blimp (one blimp is a fleet of one) its rigid body and its two ptys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class NatNetEndpoint:
    """The emulated Motive's NatNet server (on 127.0.0.1)."""

    command_port: int
    data_port: int
    multicast_group: str
    transport: Literal["multicast", "unicast"]


@dataclass(frozen=True)
class LabBlimp:
    """One emulated blimp: its id, its rigid body in the stream, and the ptys its bridge attaches to."""

    id: str
    index: int
    rigid_body: str
    rigid_body_id: int
    motor_port: str  # the motor board's pty
    imu_port: str  # the BNO055's pty
    start_ned: tuple[float, float, float]


@dataclass(frozen=True)
class LabThreads:
    """Kernel thread ids of the emulator's own threads, by role (benchmarks read their CPU time)."""

    physics: int
    gondolas: int | None


@dataclass(frozen=True)
class LabInfo:
    """The emulator's ready message: its NatNet server, its blimps, its pid and threads."""

    natnet: NatNetEndpoint
    blimps: tuple[LabBlimp, ...]
    pid: int
    threads: LabThreads

    def threads_by_role(self) -> dict[str, int]:
        """Role -> kernel thread id, for the threads that run."""
        return {role: tid for role, tid in (("physics", self.threads.physics), ("gondolas", self.threads.gondolas))
                if tid is not None}
