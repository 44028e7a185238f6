"""Whether each blimp's part of a flight fits the room, before it flies.

The room's barriers keep a blimp's centre `room.blimp_radius_m` inside every wall, and the runtime assurance hands
over to its backup (brake and hold) as soon as a rollout `rta.model_margin_m` further on would cross one. A blimp
whose reference leaves that box is therefore held at the wall by design: it flies safely, but its mean position
error then measures the wall, not the tracking (docs/fleet.md: the back row of an 8-blimp grid started on the
x_min barrier and held its place for the whole line, 1.2 m of "error"). `room_excursions` says so before arming.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from groundstation.config import SystemConfig
from groundstation.fleet import FleetMember, member_trajectory

SAMPLES = 200  # points of each reference checked (a line or a swap is smooth: its extremes are at the ends)
AXES = "xyz"
LOW_WALL = ("x_min", "y_min", "ceiling")  # NED: z min is the ceiling, z max the floor
HIGH_WALL = ("x_max", "y_max", "floor")


@dataclass(frozen=True)
class Excursion:
    """A blimp's reference beyond the box the barriers and the runtime assurance allow, at its worst."""

    blimp: str
    wall: str  # x_min, x_max, y_min, y_max, ceiling, floor
    reach_m: float  # the reference's coordinate there (NED)
    limit_m: float  # the box's edge on that axis
    at_start: bool  # already beyond it where the blimp starts

    @property
    def beyond_m(self) -> float:
        return abs(self.reach_m - self.limit_m)

    def line(self) -> str:
        axis = AXES[(LOW_WALL + HIGH_WALL).index(self.wall) % 3]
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
    found = []
    for member, start in zip(members, starts):
        begin = np.asarray(start, dtype=float)
        trajectory = member_trajectory(config, kind, member, members, begin - np.asarray(member.slot), start_yaw,
                                       speed, start=begin)
        points = np.array([trajectory(t).y[:3] for t in np.linspace(0.0, trajectory.duration, SAMPLES)])
        worst = _worst(member.id, points, low, high)
        if worst is not None:
            found.append(worst)
    return found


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
