"""A fleet: which blimps fly together, where each one's place in the formation is, and how close they came.

`fleet_members(config, count)` is the one place that decides the fleet of a flight or a simulation:
- `count` given (`fly --emulator --blimps N`, `sim --blimps N`): N blimps with ids 01..N and rigid bodies
  blimp-01..N, placed by `fleet.formation`; `count` 1 is today's single blimp (config.blimp, natnet.rigid_body);
- otherwise `fleet.blimps` from the configuration (`fly --fleet FILE`), or, when empty, the single blimp.
Each member has a slot: its NED offset from the fleet's centre (z = 0: the formation is horizontal).
`member_config` gives the configuration one blimp's pilot, link and bridge see (its id and rigid body), and
`member_trajectory` the reference it flies.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from groundstation.config import SystemConfig
from groundstation.records import TrajectoryKind
from groundstation.trajectory import Swap, Trajectory, make_trajectory

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class FleetMember:
    """One blimp of a fleet."""

    index: int
    id: str
    rigid_body: str  # Motive name, or numeric id as a string
    slot: Vec3  # NED offset from the fleet's centre
    connect: tuple[str, ...] = ()  # its bridge's endpoints (a real lab)


def formation_slots(formation: str, n: int, spacing: float) -> list[Vec3]:
    """n slots centred on the origin, `spacing` apart: a line along east (y), a square grid, or a circle."""
    if n < 1:
        raise ValueError(f"a fleet has at least one blimp, got {n}")
    if n == 1:
        return [(0.0, 0.0, 0.0)]
    if formation == "line":
        return [(0.0, (i - (n - 1) / 2) * spacing, 0.0) for i in range(n)]
    if formation == "grid":
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        return [((r - (rows - 1) / 2) * spacing, (c - (cols - 1) / 2) * spacing, 0.0)
                for r in range(rows) for c in range(cols)][:n]
    if formation == "circle":
        radius = spacing / (2 * math.sin(math.pi / n))  # neighbours `spacing` apart on the circle
        return [(radius * math.cos(2 * math.pi * i / n), radius * math.sin(2 * math.pi * i / n), 0.0) for i in range(n)]
    raise ValueError(f"unknown formation {formation!r}: expected line, grid or circle")


def fleet_members(config: SystemConfig, count: int | None = None, formation: str | None = None) -> list[FleetMember]:
    """The blimps of a flight or a simulation (see the module docstring)."""
    fleet = config.fleet
    shape = formation or fleet.formation
    if count is not None:
        if count < 1:
            raise ValueError(f"--blimps must be at least 1, got {count}")
        if count == 1:
            return [FleetMember(0, config.blimp.id, config.natnet.rigid_body, (0.0, 0.0, 0.0))]
        slots = formation_slots(shape, count, fleet.spacing_m)
        return [FleetMember(i, f"{i + 1:02d}", f"blimp-{i + 1:02d}", slots[i]) for i in range(count)]
    if not fleet.blimps:
        return [FleetMember(0, config.blimp.id, config.natnet.rigid_body, (0.0, 0.0, 0.0))]
    slots = formation_slots(shape, len(fleet.blimps), fleet.spacing_m)
    return [FleetMember(i, b.id, b.rigid_body or f"blimp-{b.id}",
                        (float(b.slot[0]), float(b.slot[1]), float(b.slot[2])) if b.slot is not None else slots[i],
                        tuple(b.connect))
            for i, b in enumerate(fleet.blimps)]


def shard_members(config: SystemConfig, members: Sequence[FleetMember]) -> tuple[list[FleetMember], list[FleetMember]]:
    """(the blimps this station flies, the blimps other stations fly) out of the fleet's `members`: with
    `fleet.shard` set, those of fleet.blimps whose `shard` is it, and the rest; else every member, and none.
    Members keep their index and slot in the whole fleet (a swap's goal is the whole formation's)."""
    shard = config.fleet.shard
    if not shard or not config.fleet.blimps:
        return list(members), []
    shards = {b.id: b.shard for b in config.fleet.blimps}
    own = [m for m in members if shards.get(m.id) == shard]
    return own, [m for m in members if shards.get(m.id) != shard]


def member_config(config: SystemConfig, member: FleetMember) -> SystemConfig:
    """The configuration one blimp's pilot, link and bridge see: its id and its rigid body."""
    return dataclasses.replace(config, blimp=dataclasses.replace(config.blimp, id=member.id),
                               natnet=dataclasses.replace(config.natnet, rigid_body=member.rigid_body))


def formation_centre(members: Sequence[FleetMember]) -> np.ndarray:
    """The mean of the members' slots (0 for generated formations; configured slots need not be centred)."""
    return np.mean(np.array([m.slot for m in members], dtype=float), axis=0)


def member_trajectory(config: SystemConfig, kind: TrajectoryKind | str, member: FleetMember,
                      members: Sequence[FleetMember], centre: Sequence[float] | np.ndarray, start_yaw: float = 0.0,
                      speed: float = 1.0, start: Sequence[float] | np.ndarray | None = None) -> Trajectory:
    """The reference one blimp of a fleet flies: call it once per member, when the flight (or simulation) starts.

    - `centre` (NED, m) is where the formation is flown around: the member's slot is `centre + member.slot`. The
      simulator passes `sim.start_ned`; a flight passes its formation's centre (e.g. the mean of the members'
      start positions minus the mean of their slots, when they were placed in formation).
    - `start` (NED, m): where the member is when its trajectory begins (a flight: the pose captured at arming,
      the pilot's trajectory factory gets it); default its slot. The trajectory begins there.
    - `swap` with two or more members: hover (`trajectories.swap.hold_s`), then a minimum-jerk crossing to the slot
      point-reflected through the formation's centre (`formation_centre(members)`), then hover: two blimps fly
      straight through each other, a 2 x 2 grid crosses diagonally, a line reverses its order (an odd line's
      middle blimp stays where it is). The goal does not depend on `start`. Nothing here plans around the other
      blimps: the separation barrier (`fleet.separation`, fbl-cbf) keeps them apart.
    - every other trajectory (and `swap` alone: out and back along +x): the single-blimp trajectory of that kind
      from `start`; with the default start the formation flies it rigidly, offset by the slots.
    `start_yaw` is the heading held (rad) and `speed` the speed factor K, as for `make_trajectory`.

    A flight's pilot takes it as its trajectory factory:
    `lambda start, yaw: member_trajectory(config, kind, member, members, centre, yaw, speed, start=start)`.
    """
    kind = TrajectoryKind(kind)
    slot = np.asarray(centre, dtype=float) + np.asarray(member.slot, dtype=float)
    begin = slot if start is None else np.asarray(start, dtype=float)
    if kind == TrajectoryKind.SWAP and len(members) > 1:
        goal = np.asarray(centre, dtype=float) + 2.0 * formation_centre(members) - np.asarray(member.slot, dtype=float)
        return Swap(begin, start_yaw, config.trajectories.swap, speed, goal=goal)
    return make_trajectory(kind, config.trajectories, begin, start_yaw, speed)


@dataclass(frozen=True)
class ClosestApproach:
    """The smallest distance between two blimps over a flight, when, and between whom."""

    distance_m: float
    t: float
    ids: tuple[str, str]


def closest_approach(t: Sequence[float] | np.ndarray, positions: np.ndarray, ids: Sequence[str]) -> ClosestApproach | None:
    """Over samples t (T,) of positions (T, N, 3) (NaN where unknown): the closest pair; None for fewer than 2."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 3 or p.shape[1] < 2 or p.shape[0] == 0:
        return None
    best = (math.inf, math.nan, ("", ""))
    n = p.shape[1]
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(p[:, i] - p[:, j], axis=1)
            if not np.isfinite(d).any():
                continue
            k = int(np.nanargmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), float(t[k]), (ids[i], ids[j]))
    if not math.isfinite(best[0]):
        return None
    return ClosestApproach(*best)
