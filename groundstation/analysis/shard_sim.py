"""A fleet split between stations, in lock-step simulation: what the shared states do to the barriers, without
processes or sockets (the flight's code is groundstation/flight/fleet_share.py; the rules it applies are the pure
functions of groundstation/control/remote_neighbours.py, used here unchanged).

Each blimp is the fleet simulator's (groundstation.analysis.fleet_sim: plant, sensors, estimator, controller). A
blimp sees the blimps of its own shard as a fleet station does (the estimates of the same frame), and the other
shard's through `judge`: their estimates of `delay_ticks` frames ago, stamped with that frame's time, so with the
margin for that age. `kill_at_s`: from then on the last shard's "station" is dead: its blimps get zero commands
(their bridges' failsafe) and the others keep judging the last states it published (lost after stale_s).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from groundstation.analysis.fleet_sim import FleetSimulator
from groundstation.analysis.sim import SimOptions, TickRecorder, tick_count
from groundstation.config import SystemConfig
from groundstation.control import neighbour_from_state
from groundstation.control.base import Controller
from groundstation.control.remote_neighbours import RemoteState, judge
from groundstation.control.separation import Neighbour
from groundstation.records import TrajectoryKind


@dataclass
class ShardSimResult:
    t: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, N, 3) true NED positions
    ids: list[str]
    shards: list[int]
    held: dict[str, np.ndarray]  # the dead shard's blimps: the positions last published (kill_at_s only)


def simulate_shards(config: SystemConfig, blimps: int, shards: list[int], *, trajectory: str = "swap",
                    formation: str = "grid", rate_hz: float = 60.0, speed: float = 1.0, delay_ticks: int = 2,
                    kill_at_s: float | None = None) -> ShardSimResult:
    """`shards[i]`: blimp i's station (0, 1, ...); the highest one dies at `kill_at_s`."""
    sim = FleetSimulator(config, SimOptions(trajectory=TrajectoryKind(trajectory), rate_hz=rate_hz, realism="lab",
                                            speed=speed),
                         blimps, formation)
    ids = [m.id for m in sim.members]
    dead = max(shards)
    history: collections.deque = collections.deque(maxlen=delay_ticks + 1)
    recorders = [TickRecorder() for _ in ids]
    held: dict[int, tuple[float, Neighbour]] = {}
    timeout = config.bridge.command_timeout_s
    step = 0
    for k in range(tick_count(sim.options, sim.rate, max(tr.duration for tr in sim.trajectories))):
        t = k / sim.rate
        seen = [b.observe(t) for b in sim.blimps]
        history.append((t, [neighbour_from_state(i, x) for i, x in zip(ids, seen)]))
        if kill_at_s is not None and t >= kill_at_s and not held:
            held = {j: (history[0][0], history[0][1][j]) for j in range(blimps) if shards[j] == dead}
        for i, (blimp, controller, recorder) in enumerate(zip(sim.blimps, sim.controllers, recorders)):
            if held and shards[i] == dead:
                blimp.command(t, np.zeros(4))  # its station is gone: the bridge zeroed the fans
                continue
            others = [_seen_by(i, j, t, history, held, shards, config, timeout) for j in range(blimps) if j != i]
            def before(c: Controller = controller, o: list[Neighbour] = others) -> None:
                c.set_neighbours(o)

            u = recorder.step(controller, t, seen[i], sim.trajectories[i](t), blimp.plant.state, before)
            blimp.command(t, u)
        for _ in range(sim.steps_per_tick):
            for b in sim.blimps:
                b.physics_step(step * sim.dt, sim.dt)
            step += 1
    results = [r.result(sim.options, sim.rate, 0.0, b.extra()) for r, b in zip(recorders, sim.blimps)]
    live = [r for r, s in zip(results, shards) if not (held and s == dead)]
    t_axis = live[0].t
    positions = np.full((len(t_axis), blimps, 3), np.nan)
    for i, r in enumerate(results):
        n = min(len(r.t), len(t_axis))
        positions[:n, i] = r.state[:n, 6:9]
    return ShardSimResult(t_axis, positions, ids, list(shards),
                          {ids[j]: np.asarray(n.position, dtype=float) for j, (_, n) in held.items()})


def _seen_by(i: int, j: int, t: float, history: collections.deque, held: dict, shards: list[int],
             config: SystemConfig, timeout: float) -> Neighbour:
    """Blimp j as blimp i's station knows it: this frame's estimate (same shard), else a shared state judged."""
    if shards[j] == shards[i]:
        return history[-1][1][j]
    stamp, n = held[j] if j in held else (history[0][0], history[0][1][j])
    p, v = (float(c) for c in n.position), (float(c) for c in n.velocity)
    state = RemoteState(n.id, stamp, 0, (next(p), next(p), next(p)), (next(v), next(v), next(v)))
    return judge(state, t, config.fleet.sharing, timeout).neighbour
