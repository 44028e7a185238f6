"""`groundstation fly --emulator --blimps N` end to end: one station flies N emulated blimps from one Motive stream,
each through its own real `firmware-bridge` on its own ptys, over one Zenoh session; one blimp's failure lands only
that blimp; two blimps swap places through each other and the separation barrier keeps them apart; a fleet file with a
duplicate id is refused; the fleet dashboard in a real terminal e-stops them all."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from flight_harness import TEST_OPTIONS, FlightRun, fans_off_after, log_events, start_flight
from tmux_harness import TmuxPane

from groundstation.records import MocapRecord, SafetyState

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]
# The whole line (10 s at x4), not short_line's first metre: on that one a fleet of three's mean error is mostly its
# start (0.31 m once, on a slow day, against < 0.15), and the bridge's kill 1 s after flying landed after the flight.
LINE = {"trajectories": {"line": {"settle_s": 2.0}}}
# The swap shortened (1 s hover, 12 s crossing, 3 s hover; 8 s less than with 20 and 5): measured in 3 flights,
# 0.83 m at closest (the barrier's d is 0.8) and peak roll and pitch 5.00-5.06 deg, the attitude barrier binding.
SWAP = {"trajectories": {"swap": {"hold_s": 1.0, "move_s": 12.0, "settle_s": 3.0}}}


def test_a_fleet_of_three_flies_the_line_and_every_blimp_lands(tmp_path):
    run = start_flight(tmp_path, "--blimps", "3", "--formation", "line", "--trajectory", "line", "--speed", "4",
                       "--json", overlay=LINE)
    try:
        run.finish(180)
    finally:
        run.kill_leftovers()
    assert run.returncode == 0, run.stdout[-3000:]
    assert "doctor: 3 blimps, 18 quick checks passed in" in run.stdout  # one doctor pass for the fleet
    result = run.printed_manifest()
    assert [b.id for b in result.blimps] == ["01", "02", "03"]
    for b in result.blimps:
        assert b.final_state == SafetyState.DISARMED and b.flown, b
        assert b.deadline_misses is not None and b.releases is not None and b.deadline_misses <= 0.01 * b.releases, b
        assert b.mean_position_error_m is not None and b.mean_position_error_m < 0.15, b
        assert b.peak_roll_deg is not None and b.peak_roll_deg < 5.5 and b.peak_pitch_deg is not None and b.peak_pitch_deg < 5.5, b
    # the line moves every blimp alike from slots 1.5 m apart: nobody comes close to anybody
    assert result.min_separation_m is not None and 1.2 < result.min_separation_m < 1.8
    assert run.manifest() == result  # the manifest file says what was printed
    assert len(run.run_info().log_writers) == 1  # the fleet's three logs on one writer process (log.writer: shared)
    for b in result.blimps:
        assert b.log is not None
        meta = run.metadata(Path(b.log))
        assert meta.fleet is not None and meta.fleet.id == b.id and meta.fleet.blimps == ("01", "02", "03")
        assert meta.fleet.slot is not None
        y = [m.position[1] for m in run.records(MocapRecord, Path(b.log))[:20]]
        slot_y = meta.fleet.slot[1]
        assert all(abs(v - slot_y) < 0.3 for v in y), (b.id, y[:3], slot_y)  # its own body, not a neighbour's


def test_one_blimps_bridge_killed_mid_flight_aborts_that_blimp_and_the_others_land(tmp_path):
    run = start_flight(tmp_path, "--blimps", "3", "--trajectory", "line", "--speed", "4", "--json", overlay=LINE)
    try:
        second = FlightRun(run.proc, tmp_path, run.log.with_name(f"{run.log.stem}-02.mcap"), run.info_path)
        second.wait_state(SafetyState.FLYING, timeout_s=90)
        time.sleep(1.0)
        bridge = run.run_info().children["bridge-02"]
        assert bridge is not None
        os.kill(bridge, signal.SIGKILL)
        run.finish(180)
    finally:
        run.kill_leftovers()
    assert run.returncode == 3, run.stdout[-3000:]  # one blimp aborted
    result = run.printed_manifest()
    states = {b.id: (b.final_state, b.reason or "") for b in result.blimps}
    assert states["02"][0] == SafetyState.ABORTED and "bridge" in states["02"][1], states
    assert states["01"][0] == states["03"][0] == SafetyState.DISARMED, states
    assert all(b.flown for b in result.blimps)


def test_two_blimps_swap_places_and_the_barrier_keeps_them_apart(tmp_path):
    """Each flies straight at the other's slot; only the separation rows in their QPs make them pass each other."""
    run = start_flight(tmp_path, "--blimps", "2", "--trajectory", "swap", "--json", overlay=SWAP)
    try:
        run.finish(150)
    finally:
        run.kill_leftovers()
    assert run.returncode == 0, run.stdout[-3000:]
    result = run.printed_manifest()
    assert all(b.final_state == SafetyState.DISARMED and b.flown for b in result.blimps), result
    assert result.min_separation_m is not None and result.min_separation_m > 0.7, result  # barrier d = 0.8 m; abort < 0.55
    for b in result.blimps:
        assert b.log is not None
        meta = run.metadata(Path(b.log))
        assert meta.fleet is not None and meta.fleet.slot is not None
        ticks = [t for t in run.ticks(Path(b.log)) if t.safety != SafetyState.DISARMED]
        moved = ticks[-1].state[7] - ticks[0].state[7]  # NED y, from arming to touch-down
        assert abs(moved + 2 * meta.fleet.slot[1]) < 0.25, (b.id, moved, meta.fleet.slot)  # at the other's slot
        assert b.peak_roll_deg is not None and b.peak_roll_deg < 5.5 and b.peak_pitch_deg is not None and b.peak_pitch_deg < 5.5, b


def test_a_fleet_file_with_a_duplicate_id_is_refused_naming_the_key(tmp_path):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(yaml.safe_dump({"fleet": {"blimps": [{"id": "01", "rigid_body": "a"},
                                                          {"id": "02", "rigid_body": "b"},
                                                          {"id": "01", "rigid_body": "c"}]}}))
    p = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--fleet", str(fleet), "--trajectory", "line"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "fleet.blimps[2].id" in p.stderr and "unique" in p.stderr, p.stderr


def test_the_fleet_dashboard_space_key_stops_every_blimps_fans(tmp_path):
    overlay = tmp_path / "overlay.yaml"
    overlay.write_text(yaml.safe_dump(LINE))
    log = tmp_path / "fleet.mcap"
    info = tmp_path / "fleet.run.json"
    argv = [sys.executable, "-m", "groundstation", "fly", "--emulator", "--blimps", "3", "--dashboard", "on",
            "--trajectory", "line", "--speed", "2", "--config", str(overlay), "--log", str(log), "--run-info", str(info),
            *TEST_OPTIONS]
    with TmuxPane(shlex.join(argv), tmp_path, width=80, height=24) as pane:
        pane.wait_for(r"3 flying", timeout_s=90)
        screen = pane.capture()
        assert all(f"{i:02d}" in screen for i in (1, 2, 3)) and "E-STOP ALL" in screen
        t_key = time.monotonic()
        pane.send_keys(" ")  # e-stop all
        pane.wait_for(r"E-STOP ALL sent to 3 blimps", timeout_s=20)
        assert pane.exit_status(timeout_s=90) == 3
    for i in ("01", "02", "03"):
        aborts = [e for e in log_events(log.with_name(f"fleet-{i}.mcap")) if e.state == SafetyState.ABORTED]
        assert aborts and "e-stop" in aborts[0].reason, i
        fans_off = fans_off_after(tmp_path / "fleet.motor.csv", i, t_key)
        assert fans_off and fans_off[0] - t_key < 1.0, i
