"""The fleet's runtime-assurance monitor as one batch: every blimp's `RolloutCheck` of a tick in one numpy pass.

`RuntimeAssurance.decide` for one blimp predicts (two plain-float model derivatives), rolls the backup out (one
matrix product), takes the walls' margins, the attitude maxima and the closest neighbour: ~45-75 us a blimp, most of
it numpy's dispatch on small arrays, so N blimps pay N times a fixed cost on the path to their commands. Here the same
arithmetic runs once on (N, ...) arrays: the predict step with `BatchModel.derivative` on (N, 12) / (N, 4), every
rollout as one product of the stacked deltas with the rollout matrix, every wall's margin, every attitude maximum,
and every (blimp, neighbour) pair's closest approach at once, the minimum taken per blimp. The mode logic stays in
each blimp's `decide`, which takes the check handed to it (tested equal to each blimp's own check and decisions:
tests/unit/test_fleet_rta.py).

A blimp whose monitor differs from the first one seen (other settings, model, rate or room), or whose state or
command is not finite, gets no check here: its `decide` checks it alone. Should the batch itself raise, no blimp gets
one, so every `decide` checks its own (as FleetBatch.step falls back to each blimp's own step).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from groundstation.control.rta import RolloutCheck, RuntimeAssurance
from groundstation.model import BatchModel

_HELD = [6, 7, 8, 11]  # x and y, and the altitude and heading the rollout holds (its own): zero in its delta


class FleetRtaCheck:
    """`check(predict(x, u), ...)` for a fleet of RuntimeAssurance monitors of one set of settings (the template's).

    Not thread-safe: an instance keeps its work arrays (and its BatchModel its own), as the tick is one thread."""

    def __init__(self, template: RuntimeAssurance) -> None:
        self.key = _monitor_key(template)
        self.model = BatchModel(template.model)
        self.lead_s = template.lead_s
        ro = template.rollout
        self.samples = ro.samples
        self.matrix_t = ro.matrix.T.copy()  # (12, 5 samples): every delta's rollout in one product
        self.paths = _braking_paths(ro.neighbour_h, ro.neighbour_v)
        w = template.walls
        self.wall_names = [x.name for x in w]
        self.wall_axes = np.array([x.axis for x in w], dtype=np.intp)
        self.low_walls = np.array([x.sign > 0 for x in w])
        self.bounds = np.array([x.bound for x in w])
        self.radius = template.radius
        self.model_margin_m = template.settings.model_margin_m
        self.attitude_limit = math.radians(template.attitude_limit_deg)
        self.min_distance = template.min_distance
        self._accepted: dict[int, object] = {}  # id -> monitor (held, so the id is not reused)
        self._held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def accepts(self, rta: RuntimeAssurance) -> bool:
        """Whether `rta` checks like the template (its key compared once per monitor object)."""
        if id(rta) in self._accepted:
            return True
        if _monitor_key(rta) != self.key:
            return False
        self._accepted[id(rta)] = rta
        return True

    def checks(self, rtas: Sequence[RuntimeAssurance], x: Sequence[np.ndarray],
               u: Sequence[np.ndarray]) -> list[RolloutCheck | None]:
        """Each monitor's check of its command u from its state x (its neighbours as set), in order; None for those
        to check alone (see the module docstring). Never raises."""
        out: list[RolloutCheck | None] = [None] * len(rtas)
        try:
            xs, us = np.array(x, dtype=float).reshape(-1, 12), np.array(u, dtype=float).reshape(-1, 4)
            finite = (np.isfinite(xs).all(axis=1) & np.isfinite(us).all(axis=1)).tolist()
            batched = [i for i, rta in enumerate(rtas) if finite[i] and self.accepts(rta)]
            if batched:
                for i, check in zip(batched, self._batch([rtas[i] for i in batched], xs[batched], us[batched])):
                    out[i] = check
        except Exception:  # a bug of the batch must not take the fleet down: every monitor checks its own
            return [None] * len(rtas)
        return out

    def _batch(self, rtas: Sequence[RuntimeAssurance], x: np.ndarray, u: np.ndarray) -> list[RolloutCheck]:
        x1 = self._predict(x, u)
        position, attitude = self._rollouts(x1)
        margin, wall = self._walls(position)
        separation = self._separation(rtas, position)
        safe = (margin >= self.model_margin_m) & (attitude <= self.attitude_limit) & (separation >= self.min_distance)
        names = self.wall_names
        return [RolloutCheck(s, m, names[w], math.degrees(a), d) for s, m, w, a, d in
                zip(safe.tolist(), margin.tolist(), wall.tolist(), attitude.tolist(), separation.tolist())]

    def _predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """RuntimeAssurance.predict for every blimp: one midpoint step of `lead_s`, the same arithmetic per row."""
        h = self.lead_s
        f = self.model.derivative(x, u)
        mid = x + 0.5 * h * f
        f = self.model.derivative(mid, u)
        return x + h * f

    def _rollouts(self, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """BackupRollout.run from each x1 holding its own altitude and heading (as `decide` checks: the delta is x1
        with x, y, dz and dpsi zero): the positions (N, 3, samples) and the largest |roll| or |pitch| (N,)."""
        n = self.samples
        d = x1.copy()
        d[:, _HELD] = 0.0
        out = (d @ self.matrix_t).reshape(len(x1), 5, n)
        dx, dy = out[:, 0], out[:, 1]
        psi = x1[:, 11:12]
        c, s = np.cos(psi), np.sin(psi)
        position = np.empty((len(x1), 3, n))
        position[:, 0] = x1[:, 6:7] + c * dx - s * dy
        position[:, 1] = x1[:, 7:8] + s * dx + c * dy
        position[:, 2] = x1[:, 8:9] + out[:, 2]
        return position, np.abs(out[:, 3:]).max(axis=(1, 2))

    def _walls(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every blimp's closest wall along its rollout: (margin (N,), the wall's index (N,)); the first wall of a
        tie, as `check`'s strict comparison keeps it."""
        axes = self.wall_axes
        lo, hi = position.min(axis=2)[:, axes], position.max(axis=2)[:, axes]  # (N, walls)
        h = np.where(self.low_walls, lo - self.bounds, self.bounds - hi) - self.radius
        wall = h.argmin(axis=1)
        return h[np.arange(len(h)), wall], wall

    def _separation(self, rtas: Sequence[RuntimeAssurance], position: np.ndarray) -> np.ndarray:
        """Every blimp's closest neighbour (braking likewise) along its rollout (inf: none): every (blimp, neighbour)
        pair at once, the minimum per blimp. Each neighbour's braking path (its position plus its velocity times the
        responses) is one product (pairs, 6) x (6, 3 samples); each neighbour is converted to floats once however
        many blimps list it (a fleet's CheckedNeighbours hand every blimp the same objects); the rest is
        RuntimeAssurance._separation's arithmetic."""
        counts = [len(r.neighbours) for r in rtas]
        out = np.full(len(rtas), math.inf)
        if not any(counts):
            return out
        n = self.samples
        owner = np.repeat(np.arange(len(rtas)), counts)
        unique = {id(nb): nb for r in rtas for nb in r.neighbours}  # the fleet's own: one object in every list
        index = {key: i for i, key in enumerate(unique)}
        pv = np.array([nb[1] + nb[2] for nb in unique.values()])  # (neighbours, 6): position, velocity
        d, path, d2 = self._scratch(len(owner))
        np.take(position.reshape(len(rtas), 3 * n), owner, axis=0, out=d)
        np.matmul(pv.take([index[id(nb)] for r in rtas for nb in r.neighbours], axis=0), self.paths, out=path)
        d -= path
        d *= d
        np.add(d[:, :n], d[:, n:2 * n], out=d2)
        d2 += d[:, 2 * n:]
        with_neighbours = np.flatnonzero(counts)
        starts = np.searchsorted(owner, with_neighbours)
        out[with_neighbours] = np.sqrt(np.minimum.reduceat(d2.min(axis=1), starts))
        return out

    def _scratch(self, pairs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The separation's work arrays for `pairs` pairs, held from tick to tick: fresh ones (~0.5 MB each at 16
        blimps) are paged in anew at every tick, since the allocator hands such blocks back to the system when they
        are freed; that cost four times the arithmetic (measured: ~0.5 ms against ~0.1 ms a 16-blimp tick)."""
        held = self._held
        if held is None or len(held[0]) != pairs:
            n = self.samples
            held = self._held = (np.empty((pairs, 3 * n)), np.empty((pairs, 3 * n)), np.empty((pairs, n)))
        return held


def _monitor_key(rta: RuntimeAssurance) -> tuple:
    """What a monitor's check depends on (besides its neighbours): its settings, model, look-ahead and room."""
    return (rta.settings, rta.model.params, rta.lead_s, rta.walls, rta.radius, rta.min_distance,
            rta.attitude_limit_deg)


def _braking_paths(gh: np.ndarray, gv: np.ndarray) -> np.ndarray:
    """(6, 3 samples): a neighbour's (position, velocity) times this is its path braking with the backup, all x then
    all y then all z (BackupRollout's neighbour responses: gh on x and y, gv on z)."""
    n = len(gh)
    paths = np.zeros((6, 3 * n))
    for axis, response in enumerate((gh, gh, gv)):
        paths[axis, axis * n:(axis + 1) * n] = 1.0
        paths[3 + axis, axis * n:(axis + 1) * n] = response
    return paths
