"""`groundstation sim --blimps N` run as a process: the fleet's JSON, and one blimp's equal to the single-blimp
simulation's. (The fleet simulator in process: tests/unit/test_sim_fleet.py.)"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from groundstation.config import SystemConfig

pytestmark = pytest.mark.e2e  # each run is a new interpreter: a process, not a unit test
CONFIG = SystemConfig()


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
    # Two processes on this machine: the same numerics (groundstation/logs/numerics.py), so every figure is equal
    # exactly; only the timings differ.
    assert {k: v for k, v in plain.items() if k not in timing} == {k: v for k, v in one.items() if k not in timing}
