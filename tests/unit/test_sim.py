"""The lock-step simulator: the paper's claims reproduced in lab realism (targets of the model issue).

The paper's controllers are reproduced with the runtime assurance off (`rta=False`): it is the station's layer around
them, and its backup cuts plain FBL's excursions (tested here too, and in tests/unit/test_rta.py)."""

from __future__ import annotations

import json

import pytest
from gs_cli import run_here

from groundstation.analysis.sim import simulate
from groundstation.config import SystemConfig

CONFIG = SystemConfig()
LIMIT_DEG = 5.0


def peak(m):
    return max(m["peak_roll_deg"], m["peak_pitch_deg"])


@pytest.mark.parametrize("trajectory", ["line", "helix", "sawtooth"])
def test_lab_20hz_fbl_cbf_keeps_the_limit_and_beats_lqr(trajectory):
    cbf = simulate(CONFIG, controller="fbl-cbf", trajectory=trajectory, rate_hz=20, realism="lab", rta=False).metrics()
    lqr = simulate(CONFIG, controller="lqr", trajectory=trajectory, rate_hz=20, realism="lab", rta=False).metrics()
    assert peak(cbf) <= LIMIT_DEG + 0.25, cbf
    assert cbf["mean_position_error_m"] < lqr["mean_position_error_m"], (cbf, lqr)
    assert cbf["controller_errors"] == 0 and cbf["cbf_solver_failed"] == 0


@pytest.mark.parametrize("trajectory, speed", [("line", 3.0), ("sawtooth", 8.0)])
def test_lab_100hz_aggressive_runs_fbl_exceeds_the_limit_cbf_does_not(trajectory, speed):
    fbl = simulate(CONFIG, controller="fbl", trajectory=trajectory, speed=speed, rate_hz=100, realism="lab",
                   rta=False).metrics()
    cbf = simulate(CONFIG, controller="fbl-cbf", trajectory=trajectory, speed=speed, rate_hz=100, realism="lab",
                   rta=False).metrics()
    assert peak(fbl) > LIMIT_DEG + 1.5, fbl        # "clearly"
    assert peak(cbf) <= LIMIT_DEG + 0.5, cbf
    assert cbf["cbf_active_fraction"] > 0.01


@pytest.mark.parametrize("trajectory, speed", [("line", 3.0), ("sawtooth", 8.0)])
def test_with_the_runtime_assurance_plain_fbl_keeps_the_limit(trajectory, speed):
    """The station's layer: the monitor sees plain FBL's commands lead past the attitude limit and hands over."""
    result = simulate(CONFIG, controller="fbl", trajectory=trajectory, speed=speed, rate_hz=100, realism="lab", rta=True)
    m = {**result.metrics(), **result.rta_metrics(CONFIG.room)}
    assert peak(m) <= LIMIT_DEG + 0.5, m
    assert m["rta_switches"] >= 1 and not m["aborted"] and m["room_min_margin_m"] >= 0.0


def test_ideal_helix_matches_the_independent_reference():
    """Issue reference (an independent ideal-model simulation): helix at 20 Hz, FBL 6.0 deg, FBL + HOCBF 4.9 deg."""
    fbl = simulate(CONFIG, controller="fbl", trajectory="helix", rate_hz=20, realism="ideal", rta=False).metrics()
    cbf = simulate(CONFIG, controller="fbl-cbf", trajectory="helix", rate_hz=20, realism="ideal", rta=False).metrics()
    assert peak(fbl) == pytest.approx(6.0, abs=0.3)
    assert peak(cbf) == pytest.approx(4.9, abs=0.2)


def test_seeded_lab_runs_are_reproducible():
    a = simulate(CONFIG, controller="fbl-cbf", trajectory="line", rate_hz=50, realism="lab", duration_s=5).metrics()
    b = simulate(CONFIG, controller="fbl-cbf", trajectory="line", rate_hz=50, realism="lab", duration_s=5).metrics()
    for key in ("mean_position_error_m", "peak_pitch_deg", "peak_roll_deg"):
        assert a[key] == b[key]


def test_sim_cli_json_and_log(tmp_path):
    log = tmp_path / "run.mcap"
    out = run_here("sim", "--controller", "lqr", "--trajectory", "line", "--rate", "20", "--duration", "4", "--json",
                   "--log", str(log))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in ("mean_position_error_m", "mean_yaw_error_deg", "peak_roll_deg", "peak_pitch_deg", "rms_position_error_m"):
        assert isinstance(data[key], float)
    from groundstation.logs.reader import read_flight_log

    ticks = [r for r in read_flight_log(log) if r.channel == "tick"]
    assert len(ticks) == 81 and ticks[-1].data["controller"] == "lqr"
