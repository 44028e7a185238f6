"""The room as barriers: four walls, the floor and the ceiling, one HOCBF row each in the FBL + CBF QP.

For a wall at `bound` on axis i, facing inwards with sign s (+1: a low wall, the blimp must stay above
bound + r; -1: a high wall, below bound - r), the margin h = s (p_i - bound) - r is the distance from the blimp's
surface to the wall. It has relative degree two (h_dot = s v_i, h_ddot = s (a_i + b_i mu) with p_ddot = a_p + b_p mu,
rows 0..2 of `BlimpModel.output_dynamics`), so, like the separation rows, the constraint is the second-order HOCBF

    h_ddot + (g1 + g2) h_dot + g1 g2 h >= 0     i.e.   s b_i . mu >= -s a_i - (g1 + g2) h_dot - g1 g2 h,

whose safe set is h >= 0 and psi_1 = h_dot + g1 h >= 0 (the approach speed at most g1 x the margin); the floor and
the ceiling have gammas of their own (`room.gamma_vertical`: fz brakes without tilting the blimp). All six rows are
always in the QP (its sparsity is fixed); a far wall's row is simply inactive. Plain floats: six rows of three
numbers cost less than numpy's per-call overhead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.config import RoomSettings
from groundstation.control.hocbf import BarrierRow

ROW_PREFIX = "room_"
WALL_NAMES = ("x_min", "x_max", "y_min", "y_max", "ceiling", "floor")
"""Names of the six walls, in the order of `walls()`: z min is the ceiling (NED z points down)."""


@dataclass(frozen=True)
class Wall:
    """h = sign (p[axis] - bound) - radius >= 0."""

    name: str
    axis: int
    sign: float
    bound: float


def walls(room: RoomSettings) -> tuple[Wall, ...]:
    """The room's six walls: for each axis the low one (sign +1), then the high one (sign -1)."""
    out = []
    for axis in range(3):
        out.append(Wall(WALL_NAMES[2 * axis], axis, 1.0, float(room.min_ned[axis])))
        out.append(Wall(WALL_NAMES[2 * axis + 1], axis, -1.0, float(room.max_ned[axis])))
    return tuple(out)


def room_margins(room: RoomSettings, p: np.ndarray | tuple[float, ...]) -> dict[str, float]:
    """The distance from the blimp's surface to each wall at position p (negative: through it), by wall name."""
    r = float(room.blimp_radius_m)
    return {w.name: w.sign * (float(p[w.axis]) - w.bound) - r for w in walls(room)}


class RoomBarrier:
    """The six room rows at a state."""

    ROWS = len(WALL_NAMES)

    def __init__(self, room: RoomSettings) -> None:
        self.walls = walls(room)
        self.radius = float(room.blimp_radius_m)
        horizontal = tuple(float(g) for g in room.gamma)
        vertical = tuple(float(g) for g in room.gamma_vertical)
        self.gammas = tuple(vertical if w.axis == 2 else horizontal for w in self.walls)

    def rows(self, p: np.ndarray, v: np.ndarray, a_p: np.ndarray, b_p: np.ndarray) -> list[BarrierRow]:
        """One row per wall: lg . mu >= rhs with lg = s b_p[i], rhs = -s a_p[i] - (g1 + g2) h_dot - g1 g2 h; `h` is
        the margin (m) and `psi` is psi_1 = h_dot + g1 h (m/s)."""
        r = self.radius
        out = []
        for w, (g1, g2) in zip(self.walls, self.gammas):
            i, s = w.axis, w.sign
            h = s * (float(p[i]) - w.bound) - r
            h_dot = s * float(v[i])
            rhs = -s * float(a_p[i]) - (g1 + g2) * h_dot - g1 * g2 * h
            out.append(BarrierRow(ROW_PREFIX + w.name, s * b_p[i], rhs, h, h_dot + g1 * h))
        return out
