"""The fleet simulator: the swap through the middle of the formation, with and without the separation barrier, and
`groundstation sim --blimps N`.

The swap is shortened (1 s hover, 30 s crossing, 12 s hover) and the control runs at 50 Hz so that each run takes
seconds; the barrier runs are in lab realism (estimator, latency, fan lag, mismatch: what the claims are about).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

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


def _sim_json(*args: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "groundstation", "sim", "--json", "--rate", "50", *args],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_cli_fleet_json_has_every_blimp_and_the_closest_approach():
    m = _sim_json("--blimps", "3", "--formation", "line", "--trajectory", "swap", "--duration", "2")
    assert [b["id"] for b in m["blimps"]] == ["01", "02", "03"]
    for b in m["blimps"]:
        for key in ("mean_position_error_m", "rms_position_error_m", "mean_yaw_error_deg", "peak_roll_deg",
                    "peak_pitch_deg", "final_position_error_m", "slot", "cbf_active_fraction", "compute_p99_us"):
            assert key in b, key
    assert m["min_separation_m"] == pytest.approx(CONFIG.fleet.spacing_m, abs=0.01)  # neighbours in the line
    assert set(m["closest"]) == {"t", "between"} and len(m["closest"]["between"]) == 2
    assert m["formation"] == "line" and m["separation"] is True
    off = _sim_json("--blimps", "2", "--no-separation", "--duration", "1")
    assert off["separation"] is False and len(off["blimps"]) == 2


def test_cli_one_blimp_is_the_single_blimp_simulation():
    timing = {"wall_time_s", "compute_p50_us", "compute_p99_us", "compute_max_us"}
    plain = _sim_json("--trajectory", "line", "--duration", "3", "--realism", "lab")
    one = _sim_json("--trajectory", "line", "--duration", "3", "--realism", "lab", "--blimps", "1")
    assert set(plain) == set(one)
    assert {k: v for k, v in plain.items() if k not in timing} == {k: v for k, v in one.items() if k not in timing}
