"""Whether each blimp's part of a flight fits the room, before it flies.

The room's barriers keep a blimp's centre `room.blimp_radius_m` inside every wall, and the runtime assurance hands
over to its backup (brake and hold) as soon as a rollout `rta.model_margin_m` further on would cross one. A blimp
whose reference leaves that box is therefore held at the wall by design: it flies safely, but its mean position
error then measures the wall, not the tracking (docs/fleet.md: the back row of an 8-blimp grid started on the
x_min barrier and held its place for the whole line, 1.2 m of "error"). `room_excursions` says so before arming:
a reference beyond the box, or, inside it, one the runtime assurance's own rollout (a blimp tracking the reference
exactly, braked from its speed there) already sees reach a wall.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.config import SystemConfig
from groundstation.control.room import WALL_NAMES
from groundstation.control.rta import RuntimeAssurance
from groundstation.fleet import FleetMember, member_trajectory

SAMPLES = 200  # points of each reference checked (a line or a swap is smooth: its extremes are at the ends)
BRAKING_EVERY = 4  # every 4th of them rolled out as the runtime assurance would (~60 us each)
AXES = "xyz"
LOW_WALL = ("x_min", "y_min", "ceiling")  # NED: z min is the ceiling, z max the floor
HIGH_WALL = ("x_max", "y_max", "floor")


@dataclass(frozen=True)
class Excursion:
    """A blimp's reference beyond the box the barriers and the runtime assurance allow, at its worst."""

    blimp: str
    wall: str  # x_min, x_max, y_min, y_max, ceiling, floor
    reach_m: float  # the reference's coordinate there (NED)
    limit_m: float  # the box's edge on that axis (nan for `braking`)
    at_start: bool  # already beyond it where the blimp starts
    braking: bool = False  # inside the box, but too fast there to brake before the wall (the runtime assurance's rollout)
    speed_mps: float = math.nan  # `braking`: the reference's speed there

    @property
    def beyond_m(self) -> float:
        return abs(self.reach_m - self.limit_m)

    def line(self) -> str:
        axis = AXES[(LOW_WALL + HIGH_WALL).index(self.wall) % 3]
        if self.braking:
            return (f"blimp {self.blimp} is sent at {axis} = {self.reach_m:.2f} m at {self.speed_mps:.2f} m/s, too fast "
                    f"to brake before the room's {self.wall} barrier (the runtime assurance's rollout): if it tracks "
                    "its reference that closely it is handed to the backup there, braked and held, and its position "
                    "error then measures the wall")
        where = "starts" if self.at_start else "is sent"
        return (f"blimp {self.blimp} {where} {self.beyond_m:.2f} m past the room's {self.wall} barrier ({axis} = "
                f"{self.reach_m:.2f} m, limit {self.limit_m:.2f} m: room less room.blimp_radius_m and "
                "rta.model_margin_m): it will be held at the wall, and its position error will measure the wall")


def room_box(config: SystemConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) NED corners of where a blimp's centre may go without a barrier or the runtime assurance holding it."""
    inset = config.room.blimp_radius_m + (config.rta.model_margin_m if config.rta.enabled else 0.0)
    return np.asarray(config.room.min_ned, dtype=float) + inset, np.asarray(config.room.max_ned, dtype=float) - inset


def room_excursions(config: SystemConfig, kind: str, speed: float, members: Sequence[FleetMember],
                    starts: Sequence[Sequence[float]], start_yaw: float = 0.0) -> list[Excursion]:
    """Each member whose reference (trajectory `kind` at `speed` from its start in `starts`, NED) leaves the room's
    box (`room_box`), at its worst point; none when the room has no barriers."""
    if not config.room.barriers:
        return []
    low, high = room_box(config)
    monitor = RuntimeAssurance(config, 100.0, None) if config.rta.enabled else None
    found = []
    for member, start in zip(members, starts):
        begin = np.asarray(start, dtype=float)
        trajectory = member_trajectory(config, kind, member, members, begin - np.asarray(member.slot), start_yaw,
                                       speed, start=begin)
        references = [trajectory(t) for t in np.linspace(0.0, trajectory.duration, SAMPLES)]
        points = np.array([r.y[:3] for r in references])
        worst = _worst(member.id, points, low, high)
        if worst is None and monitor is not None:
            worst = _braking(member.id, monitor, references[::BRAKING_EVERY], start_yaw)
        if worst is not None:
            found.append(worst)
    return found


def _braking(blimp: str, monitor: RuntimeAssurance, references: Sequence[Any], yaw: float) -> Excursion | None:
    """The first reference point (a blimp tracking it exactly: its position and velocity, level) from which the
    runtime assurance's own rollout predicts a wall: there it hands over to the backup, which brakes and holds."""
    c, s = math.cos(yaw), math.sin(yaw)
    for r in references:
        p, v = r.y[:3], r.y_dot[:3]
        body_v = (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])  # level, heading `yaw`: world -> body
        check = monitor.check([*body_v, 0.0, 0.0, 0.0, *p, 0.0, 0.0, yaw], float(p[2]), yaw)
        if check.room_margin_m < monitor.settings.model_margin_m:
            axis = WALL_NAMES.index(check.wall) // 2
            return Excursion(blimp, check.wall, float(p[axis]), math.nan, at_start=False, braking=True,
                             speed_mps=math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2))
    return None


def _worst(blimp: str, points: np.ndarray, low: np.ndarray, high: np.ndarray) -> Excursion | None:
    """The point and wall of the largest excursion beyond the box (None: none)."""
    below, above = low - points, points - high  # > 0: beyond that wall
    depth = np.maximum(below, above)
    i, axis = np.unravel_index(int(np.argmax(depth)), depth.shape)
    if depth[i, axis] <= 0.0:
        return None
    low_side = below[i, axis] >= above[i, axis]
    wall = LOW_WALL[axis] if low_side else HIGH_WALL[axis]
    limit = low[axis] if low_side else high[axis]
    return Excursion(blimp, wall, float(points[i, axis]), float(limit), at_start=bool(depth[0, axis] > 0.0))
