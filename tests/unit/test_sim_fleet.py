"""The fleet simulator: the swap through the middle of the formation, with and without the separation barrier
(`groundstation sim --blimps N` as a process: tests/e2e/test_sim_cli.py).

The swap is shortened (1 s hover, 30 s crossing, 12 s hover) and the control runs at 50 Hz so that each run takes
seconds; the barrier runs are in lab realism (estimator, latency, fan lag, mismatch: what the claims are about).
"""

from __future__ import annotations

import dataclasses

import pytest

from groundstation.analysis.fleet_sim import simulate_fleet
from groundstation.config import SystemConfig

BASE = SystemConfig()
CONFIG = dataclasses.replace(
    BASE,
    sim=dataclasses.replace(BASE.sim, physics_step_s=0.002),
    trajectories=dataclasses.replace(BASE.trajectories, swap=dataclasses.replace(BASE.trajectories.swap, hold_s=1.0,
                                                                                 move_s=30.0, settle_s=12.0)),
)
D = CONFIG.fleet.min_separation_m
ATTITUDE_DEG = 5.5
GOAL_TOLERANCE_M = 0.05


@pytest.mark.parametrize("blimps, formation", [(2, "line"), (4, "grid")])
def test_swap_with_the_barrier_keeps_them_apart_and_level_and_gets_them_home(blimps, formation):
    result = simulate_fleet(CONFIG, blimps, formation, trajectory="swap", rate_hz=50.0, realism="lab")
    m = result.metrics()
    assert m["min_separation_m"] >= D - 0.02, m["closest"]
    for b in m["blimps"]:
        assert b["peak_roll_deg"] <= ATTITUDE_DEG and b["peak_pitch_deg"] <= ATTITUDE_DEG, b
        assert b["final_position_error_m"] <= GOAL_TOLERANCE_M, b
        assert b["controller_errors"] == 0 and b["cbf_solver_failed"] == 0, b
    for member, r in zip(result.members, result.results):  # they really did cross: each ends at the opposite slot
        assert abs(r.state[-1, 6] + member.slot[0] - CONFIG.sim.start_ned[0]) < GOAL_TOLERANCE_M
        assert abs(r.state[-1, 7] + member.slot[1] - CONFIG.sim.start_ned[1]) < GOAL_TOLERANCE_M


@pytest.mark.parametrize("blimps, formation", [(2, "line"), (4, "grid")])
def test_swap_without_the_barrier_collides(blimps, formation):
    swap = CONFIG.trajectories.swap
    result = simulate_fleet(CONFIG, blimps, formation, separation=False, trajectory="swap", rate_hz=50.0,
                            realism="ideal", duration_s=swap.hold_s + swap.move_s / 2 + 2.0, rta=False)  # the barrier's test
    m = result.metrics()
    assert not m["separation"]
    assert m["min_separation_m"] < 0.5 * D, m  # straight through each other (the plants do not touch)
