"""Lock-step simulation of a fleet: N plants, each with its own sensors, estimator, controller and reference.

Every blimp is the single-blimp simulator's pipeline (`SimulatedBlimp`: plant, mocap and IMU samples, estimator,
bridge and fans in lab realism; its own random stream, seeded `sim.seed + index`). On each tick every blimp is
observed first, then each controller gets the other blimps' *estimated* states (what a station has from the same
mocap frame: `set_neighbours`) and steps; the physics of all plants then advance together. The plants do not touch
each other: blimps that come closer than their envelopes simply pass through each other here, which is how a run
without the barrier (`separation=False`) shows a collision as a separation below d.

References come from `groundstation.fleet.member_trajectory` (the function a flight uses), around the fleet's
centre `sim.start_ned`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.analysis.sim import (
    SimOptions,
    SimResult,
    SimulatedBlimp,
    TickRecorder,
    assured_command,
    new_assurance,
    resolved_options,
    tick_count,
)
from groundstation.config import RoomSettings, SystemConfig
from groundstation.control import Controller, make_controller, neighbour_from_state
from groundstation.fleet import ClosestApproach, FleetMember, closest_approach, fleet_members, member_trajectory
from groundstation.trajectory import Trajectory, cbf_gamma_override


@dataclass
class FleetSimResult:
    """One simulated fleet flight: a SimResult per blimp, and how close any two came."""

    options: SimOptions
    formation: str
    separation: bool
    members: list[FleetMember]
    results: list[SimResult]
    closest: ClosestApproach | None
    wall_time_s: float
    room: RoomSettings = RoomSettings()

    def metrics(self) -> dict[str, Any]:
        """{"blimps": [per blimp: id, slot, goal error and the single-blimp metrics], "min_separation_m",
        "closest": {"t", "between"}, and the run's settings}."""
        blimps = []
        for member, result in zip(self.members, self.results):
            m = result.metrics()
            final = result.state[-1, 6:9] - result.reference[-1, :3] if len(result.t) else np.full(3, np.nan)
            blimps.append({"id": member.id, "slot": list(member.slot), "final_position_error_m": float(np.linalg.norm(final)),
                           **m, **result.rta_metrics(self.room)})
        closest = self.closest
        return {
            "blimps": blimps,
            "min_separation_m": closest.distance_m if closest is not None else None,
            "closest": {"t": closest.t, "between": list(closest.ids)} if closest is not None else None,
            "controller": self.options.controller,
            "trajectory": self.options.trajectory,
            "formation": self.formation,
            "separation": self.separation,
            "speed": self.options.speed,
            "rate_hz": self.results[0].rate_hz if self.results else None,
            "realism": self.options.realism,
            "simulated_s": float(self.results[0].t[-1]) if self.results and len(self.results[0].t) else 0.0,
            "wall_time_s": self.wall_time_s,
        }


class FleetSimulator:
    """Runs a fleet flight faster than real time; `run()` returns a FleetSimResult."""

    def __init__(self, config: SystemConfig, options: SimOptions, blimps: int, formation: str | None = None,
                 separation: bool | None = None) -> None:
        """`blimps` blimps in `formation` (default fleet.formation); `separation` overrides fleet.separation."""
        if separation is not None:
            config = dataclasses.replace(config, fleet=dataclasses.replace(config.fleet, separation=separation))
        self.config = config
        self.options, self.rate, self.steps_per_tick, self.dt = resolved_options(config, options)
        self.lab = self.options.realism == "lab"
        self.formation = formation or config.fleet.formation
        self.members = fleet_members(config, blimps, self.formation)
        centre = np.asarray(config.sim.start_ned, dtype=float)
        gamma = options.gamma if options.gamma is not None else cbf_gamma_override(options.trajectory, config.trajectories)
        self.trajectories: list[Trajectory] = []
        self.blimps: list[SimulatedBlimp] = []
        self.controllers: list[Controller] = []
        for m in self.members:
            trajectory = member_trajectory(config, options.trajectory, m, self.members, centre, 0.0, options.speed)
            self.trajectories.append(trajectory)
            start = trajectory(0.0).position
            self.blimps.append(SimulatedBlimp(config, self.lab, start, 0.0, np.random.default_rng(config.sim.seed + m.index)))
            self.controllers.append(make_controller(options.controller, config, self.rate, gamma=gamma,
                                                    fleet_size=len(self.members)))
        self.assurances = [new_assurance(config, self.options, self.rate, self.lab) for _ in self.members]

    def run(self) -> FleetSimResult:
        n_ticks = tick_count(self.options, self.rate, max(tr.duration for tr in self.trajectories))
        recorders = [TickRecorder() for _ in self.members]
        ids = [m.id for m in self.members]
        separation = self.config.fleet.separation
        wall0 = time.perf_counter()
        step = 0
        for k in range(n_ticks):
            t = k / self.rate
            seen = [b.observe(t) for b in self.blimps]  # one mocap frame: every estimate first
            neighbours = [neighbour_from_state(i, x) for i, x in zip(ids, seen)]
            for i, (blimp, controller, recorder) in enumerate(zip(self.blimps, self.controllers, recorders)):
                others = [n for j, n in enumerate(neighbours) if j != i]

                def before(controller: Controller = controller, others: list = others) -> None:
                    if separation:
                        controller.set_neighbours(others)

                u = recorder.step(controller, t, seen[i], self.trajectories[i](t), blimp.plant.state, before)
                rta = self.assurances[i]
                if rta is not None:  # each blimp's monitor sees the others brake with the same backup
                    rta.set_neighbours(others)
                    u = assured_command(rta, self.config, recorder, t, seen[i], u, t - blimp.last_mocap_t, 0)
                blimp.command(t, u)
            if k == n_ticks - 1:
                break
            for _ in range(self.steps_per_tick):
                ts = step * self.dt
                for blimp in self.blimps:
                    blimp.physics_step(ts, self.dt)
                step += 1
        wall = time.perf_counter() - wall0
        results = [rec.result(self.options, self.rate, wall, b.extra()) for rec, b in zip(recorders, self.blimps)]
        for result, rta in zip(results, self.assurances):
            if rta is not None:
                result.rta_switches = [(sw.t, sw.mode, sw.reason) for sw in rta.switches]
        positions = np.stack([r.state[:, 6:9] for r in results], axis=1)  # (T, N, 3), the true positions
        closest = closest_approach(results[0].t, positions, ids)
        return FleetSimResult(self.options, self.formation, separation, self.members, results, closest, wall,
                              self.config.room)


def simulate_fleet(config: SystemConfig, blimps: int, formation: str | None = None, separation: bool | None = None,
                   **options: Any) -> FleetSimResult:
    """Shortcut: `simulate_fleet(config, 2, "line", trajectory="swap", rate_hz=50, realism="ideal")`."""
    return FleetSimulator(config, SimOptions(**options), blimps, formation, separation).run()
