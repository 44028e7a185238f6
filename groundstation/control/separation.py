"""Pairwise separation between blimps: a second-order barrier on |p_i - p_j|^2 in the same QP as roll and pitch.

With feedback linearization the positions are outputs of relative degree two: p_ddot = a_p(x) + b_p(x) mu, the
first three rows of the model's output dynamics (the same a, b the FBL command is computed from). For blimp i and a
neighbour j (r = p_i - p_j, r_dot = v_i - v_j, NED)
    h       = |r|^2 - d^2
    h_dot   = 2 r . r_dot
    h_ddot  = 2 |r_dot|^2 + 2 r . (a_i - a_j)
and the HOCBF with linear class-K functions gamma_1, gamma_2 (psi_1 = h_dot + gamma_1 h, psi_2 = psi_1_dot +
gamma_2 psi_1 >= 0) asks
    2 r . (a_i - a_j) >= -(2 |r_dot|^2 + (gamma_1 + gamma_2) h_dot + gamma_1 gamma_2 h) =: -K_ij.
Shared responsibility: blimp i's QP takes the share rho of it and treats the neighbour's acceleration as unknown
(zero),
    2 r . b_p mu >= -rho K_ij - 2 r . a_p,
and blimp j takes 1 - rho of the same K_ij (symmetric in i, j) in its own QP: when both hold, their sum is the
pairwise condition above. rho = 0.5 (`fleet.separation_share`) when every neighbour runs this barrier; rho = 1 makes
a blimp avoid alone a neighbour that does not react (holding its velocity). Each QP needs only the neighbours'
positions and velocities (the same mocap frame), so every blimp's command goes out the moment it is computed, and
stations on different machines can fly parts of one fleet. docs/controller.md has the reasons and the figures.

A symmetric encounter (head-on, or a formation crossing through its centre) has the barrier's normal along the
line between the blimps, so the QP only brakes: the blimps would stop face to face (the known deadlock of
decentralized CBFs), and the FBL's lateral tracking holds them there. `swerve` breaks it: a sideways acceleration,
to the right of the direction towards the neighbour, added to the nominal command, proportional to the closing
speed while the pair approaches (`fleet.swerve_gain`) and a constant one while the barrier holds it together
(`fleet.swerve_push`). Every blimp turns the same way, so a crossing becomes a roundabout; the QP still filters
the result, so the swerve cannot bring a pair closer than the barrier allows. With neighbours, the position error
that pulls a blimp towards its reference is also saturated (`fleet.error_limit_m`, in FblCbfController).

The QP has a fixed number of separation rows (`capacity`, at most `fleet.max_neighbours`): OSQP's update needs the
same sparsity pattern every tick, so rows without a neighbour are kept with a zero row and no lower bound.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from firmware_bridge.shared import attitude as kernel
from groundstation.config import FleetSettings
from groundstation.control.hocbf import BarrierRow
from groundstation.rotations import euler_to_matrix

ROW_PREFIX = "sep_"
CONTACT = 1.25  # the push acts within CONTACT x d (fully at d): the pair is held at the barrier
PRESS_MPS2 = 0.05  # the push is full when the nominal command presses towards the neighbour this hard or more


@dataclass(frozen=True)
class Neighbour:
    """What one blimp's controller knows of another: its id and its estimated position and velocity (NED), and for
    a blimp another station flies, the margin for its state's age and the share (control.remote_neighbours)."""

    id: str
    position: np.ndarray | Sequence[float]  # (3,) NED, m
    velocity: np.ndarray | Sequence[float]  # (3,) NED, m/s
    margin_m: float = 0.0  # kept beyond fleet.min_separation_m from it: how far it may have moved since its state
    share: float | None = None  # this blimp's share of the pair's constraint (None: fleet.separation_share)


NeighbourLike = (Neighbour | tuple[str, Sequence[float] | np.ndarray]
                 | tuple[str, Sequence[float] | np.ndarray, Sequence[float] | np.ndarray])
"""A Neighbour, (id, estimated 12-state), or (id, position NED, velocity NED)."""


def neighbour_from_state(blimp_id: str, x: Sequence[float] | np.ndarray) -> Neighbour:
    """A neighbour from its estimated 12-state (v_b, w_b, p, Theta): the velocity rotated into NED."""
    x = np.asarray(x, dtype=float)
    return Neighbour(str(blimp_id), x[6:9].copy(), euler_to_matrix(float(x[9]), float(x[10]), float(x[11])) @ x[0:3])


def plain_neighbour(blimp_id: str, x: Sequence[float] | np.ndarray) -> tuple[str, tuple[float, ...], tuple[float, ...]]:
    """(id, NED position, NED velocity) in plain floats from an estimated 12-state: what `set_neighbours` takes
    cheapest. A fleet tick makes each blimp's once and hands it to every other blimp (not N - 1 conversions each)."""
    return _plain_neighbour((blimp_id, x))


class CheckedNeighbours(list):
    """Neighbours already in plain floats, every one finite: (id, NED position, NED velocity) tuples. A fleet tick
    converts and checks each blimp's state once (`of`) and hands every blimp the others in one of these, which
    `set_neighbours` (the separation barrier's and the runtime assurance's) then take as they are, instead of
    converting N - 1 neighbours again for each of N blimps (at 16 blimps that was ~0.6 ms a tick: docs/timing.md)."""

    @classmethod
    def of(cls, items: Iterable[NeighbourLike]) -> CheckedNeighbours:
        """The finite ones of `items`, converted."""
        out = cls()
        for item in items:
            n = _plain_neighbour(item)
            if all(math.isfinite(c) for c in n[1]) and all(math.isfinite(c) for c in n[2]):
                out.append(n)
        return out

    spacing: list[tuple[float, float | None]] | None = None
    """Per neighbour, (margin_m, share) as a `Neighbour` carries them; None: every one at the barrier's own."""

    def without(self, blimp_id: str) -> CheckedNeighbours:
        """Every neighbour but `blimp_id` (this station's own blimps: no spacing of their own)."""
        assert self.spacing is None, "without() is for this station's own blimps"
        return CheckedNeighbours(n for n in self if n[0] != blimp_id)

    def plus(self, others: Sequence[Neighbour]) -> CheckedNeighbours:
        """These and `others` (another station's blimps, each with its margin and share); the finite ones of those."""
        if not others:
            return self
        out = CheckedNeighbours(self)
        spacing: list[tuple[float, float | None]] = [(0.0, None)] * len(self)
        for item in others:
            n = _plain_neighbour(item)
            if all(math.isfinite(c) for c in n[1]) and all(math.isfinite(c) for c in n[2]):
                out.append(n)
                spacing.append((item.margin_m, item.share))
        out.spacing = spacing
        return out


def neighbour_floats(item: NeighbourLike) -> tuple[str, tuple[float, ...], tuple[float, ...]]:
    """(id, NED position, NED velocity) as plain floats, from any NeighbourLike (the runtime assurance reads these)."""
    return _plain_neighbour(item)


def _plain_neighbour(item: NeighbourLike) -> tuple[str, tuple[float, ...], tuple[float, ...]]:
    """(id, position, NED velocity) as plain floats, from any NeighbourLike."""
    p: Sequence[float] | np.ndarray
    v: Sequence[float] | np.ndarray
    if isinstance(item, Neighbour):
        nid, p, v = item.id, item.position, item.velocity
    elif len(item) == 2:
        nid, x = item[0], [float(c) for c in item[1]]
        r = kernel.euler_to_matrix(x[9], x[10], x[11])
        p = x[6:9]
        v = [r[i][0] * x[0] + r[i][1] * x[1] + r[i][2] * x[2] for i in range(3)]
    else:
        nid, p, v = item[0], item[1], item[2]
    pf = tuple(float(c) for c in p)
    vf = tuple(float(c) for c in v)
    if len(pf) != 3 or len(vf) != 3:
        raise ValueError(f"neighbour {nid!r}: expected a 3-vector position and velocity")
    return str(nid), pf, vf


class SeparationBarrier:
    """The separation rows and the swerve of one blimp, from the neighbours set before each step.

    Per tick this is a handful of neighbours and 3-vectors: plain floats, not numpy (numpy's per-call overhead is
    most of the cost at this size).
    """

    def __init__(self, settings: FleetSettings, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"a separation barrier needs at least one row, got capacity {capacity}")
        self.capacity = int(capacity)
        self.d = float(settings.min_separation_m)
        self.gamma_1, self.gamma_2 = (float(g) for g in settings.separation_gamma)
        self.share = float(settings.separation_share)
        self.swerve_gain = float(settings.swerve_gain)
        self.swerve_radius = float(settings.swerve_radius_m)
        self.swerve_push = float(settings.swerve_push)
        self.error_limit = float(settings.error_limit_m)
        self._neighbours: list[tuple[str, tuple[float, ...], tuple[float, ...]]] = []
        self._distances: list[tuple[float, float]] = []  # each neighbour's (d + margin, share), in the same order

    @property
    def count(self) -> int:
        """How many neighbours are set."""
        return len(self._neighbours)

    @property
    def neighbours(self) -> list[tuple[str, tuple[float, ...], tuple[float, ...]]]:
        """The neighbours set (finite ones), as (id, NED position, NED velocity) plain floats."""
        return self._neighbours

    @property
    def distances(self) -> list[tuple[float, float]]:
        """Per neighbour set, (the distance kept: d plus its margin, this blimp's share of the pair's constraint)."""
        return self._distances

    @property
    def ids(self) -> list[str]:
        return [n[0] for n in self._neighbours]

    @property
    def positions(self) -> np.ndarray:
        """(count, 3) NED positions of the neighbours set."""
        return np.array([n[1] for n in self._neighbours], dtype=float).reshape(-1, 3)

    @property
    def velocities(self) -> np.ndarray:
        """(count, 3) NED velocities of the neighbours set."""
        return np.array([n[2] for n in self._neighbours], dtype=float).reshape(-1, 3)

    def set_neighbours(self, neighbours: Iterable[NeighbourLike]) -> None:
        """The neighbours for the next steps: Neighbour objects, (id, estimated 12-state) or (id, position NED,
        velocity NED) tuples.

        They hold until the next call (pass an empty sequence when there are none). A neighbour with a non-finite
        position or velocity (lost, unknown) is left out: the supervisor's separation monitor covers it.
        `CheckedNeighbours` are taken as they are (converted and checked already).
        """
        if type(neighbours) is CheckedNeighbours:
            self._neighbours = neighbours
            spacing = neighbours.spacing
            self._distances = ([(self.d, self.share)] * len(neighbours) if spacing is None else
                               [(self.d + m, self.share if share is None else share) for m, share in spacing])
            return
        out = []
        distances = []
        for item in neighbours:
            n = _plain_neighbour(item)
            if all(math.isfinite(c) for c in n[1]) and all(math.isfinite(c) for c in n[2]):
                out.append(n)
                if isinstance(item, Neighbour):
                    distances.append((self.d + item.margin_m, self.share if item.share is None else item.share))
                else:
                    distances.append((self.d, self.share))
        self._neighbours = out
        self._distances = distances

    def evaluate(self, p: np.ndarray, v: np.ndarray, q: np.ndarray, a_p: np.ndarray,
                 b_p: np.ndarray) -> tuple[list[BarrierRow], np.ndarray | None]:
        """(rows, swerve) at this state: `rows(...)` and `swerve(...)` in one pass over the neighbours."""
        px, py, pz = (float(c) for c in p)
        vx, vy, vz = (float(c) for c in v)
        qx, qy = float(q[0]), float(q[1])
        a0, a1, a2 = (float(c) for c in a_p)
        g1, g2 = self.gamma_1, self.gamma_2
        radius, gain, push = self.swerve_radius, self.swerve_gain, self.swerve_push
        found: list[tuple[float, str, float, float, float, float, float]] = []
        sx = sy = 0.0
        swerved = False
        for (nid, (nx, ny, nz), (nvx, nvy, nvz)), (d, share) in zip(self._neighbours, self._distances):
            rx, ry, rz = px - nx, py - ny, pz - nz
            wx, wy, wz = vx - nvx, vy - nvy, vz - nvz
            rr = rx * rx + ry * ry + rz * rz
            h = rr - d * d
            h_dot = 2.0 * (rx * wx + ry * wy + rz * wz)
            k = 2.0 * (wx * wx + wy * wy + wz * wz) + (g1 + g2) * h_dot + g1 * g2 * h
            rhs = -share * k - 2.0 * (rx * a0 + ry * a1 + rz * a2)
            found.append((h, nid, rx, ry, rz, rhs, h_dot + g1 * h))
            # the swerve (see `swerve`)
            dist = math.sqrt(rr)
            horizontal = math.hypot(rx, ry)
            if dist >= radius or horizontal < 1e-9:
                continue
            closing = -(rx * wx + ry * wy + rz * wz) / dist
            drive = gain * max(closing, 0.0) * min(1.0, (radius - dist) / max(radius - d, 1e-3))  # d may pass the radius with a margin
            if dist < CONTACT * d:
                pressing = min(1.0, max(-(rx * qx + ry * qy + rz * float(q[2])) / (dist * PRESS_MPS2), 0.0))
                drive += push * min(1.0, (CONTACT * d - dist) / ((CONTACT - 1.0) * d)) * pressing
            if drive > 0.0:
                # towards the neighbour f = -r (horizontal); its right in NED (z down) is z x f = (-f_y, f_x, 0)
                sx += drive * ry / horizontal
                sy -= drive * rx / horizontal
                swerved = True
        if len(found) > self.capacity:
            found.sort(key=lambda f: f[0])
            found = found[: self.capacity]
        elif len(found) > 1:
            found.sort(key=lambda f: f[0])
        # lg = 2 r' b_p on plain floats, the same arithmetic in the same order as numpy's elementwise form (so the
        # same bits), one array a row: six numpy operations a neighbour cost ~4 us, most of a fleet member's rows.
        b0, b1, b2 = np.asarray(b_p, dtype=float).tolist()
        rows = [BarrierRow(ROW_PREFIX + nid, np.array([2.0 * (rx * x0 + ry * x1 + rz * x2) for x0, x1, x2 in zip(b0, b1, b2)]),
                           rhs, h, psi)
                for h, nid, rx, ry, rz, rhs, psi in found]
        return rows, (np.array([sx, sy, 0.0]) if swerved else None)

    def rows(self, p: np.ndarray, v: np.ndarray, a_p: np.ndarray, b_p: np.ndarray) -> list[BarrierRow]:
        """This blimp's share of each pairwise HOCBF, nearest neighbours first, at most `capacity` rows.

        p, v: own position and velocity (NED); p_ddot = a_p + b_p mu (rows 0..2 of model.output_dynamics).
        Each row is lg . mu >= rhs with lg = 2 r' b_p, rhs = -share K - 2 r . a_p; `h` is |r|^2 - d^2 (m^2) and
        `psi` is psi_1 = h_dot + gamma_1 h.
        """
        return self.evaluate(p, v, np.zeros(3), a_p, b_p)[0]

    def swerve(self, p: np.ndarray, v: np.ndarray, q: np.ndarray) -> np.ndarray | None:
        """The deadlock-breaking acceleration (NED, m/s^2) to add to the nominal command, or None when it is zero.

        q: the nominal position acceleration (FBL's virtual input). For each neighbour nearer than
        `swerve_radius_m`, horizontal and to the right of the direction towards it, the sum of
        - `swerve_gain` x the closing speed x a weight fading linearly from 1 at d to 0 at the radius: the pair
          starts to roll around each other while it approaches;
        - `swerve_push` while the pair is held at the barrier (nearer than CONTACT x d, fading to 0 there) and the
          nominal command presses towards the neighbour (fully from PRESS_MPS2 on): with no closing speed left the
          FBL's lateral tracking would otherwise pull the pair back face to face, a stable deadlock.
        A formation holding its spacing (nothing closing, nobody near the barrier) is left alone.
        """
        return self.evaluate(p, v, q, np.zeros(3), np.zeros((3, 4)))[1]
