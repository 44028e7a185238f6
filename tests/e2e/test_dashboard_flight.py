"""The dashboard in a real terminal (tmux) during a real emulator flight: live numbers, e-stop, quitting the view."""

from __future__ import annotations

import re
import shlex
import sys
import time

import pytest
import yaml
from flight_harness import TEST_OPTIONS, FlightRun, short_line
from tmux_harness import TmuxPane

from groundstation.logs.reader import read_flight_log

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]


def fly_command(tmp_path, name: str) -> tuple[str, object]:
    overlay = tmp_path / f"{name}.overlay.yaml"
    overlay.write_text(yaml.safe_dump(short_line()))
    log = tmp_path / f"{name}.mcap"
    argv = [sys.executable, "-m", "groundstation", "fly", "--emulator", "--dashboard", "on", "--trajectory", "line",
            "--speed", "4", "--config", str(overlay), "--log", str(log), "--run-info", str(tmp_path / f"{name}.run.json"),
            *TEST_OPTIONS]
    return shlex.join(argv), log


def events(log):
    return [r.data for r in read_flight_log(log, ["event"])]


def positions_on_screen(screen: str) -> list[str]:
    return re.findall(r"[-+]?\d+\.\d{2,3}", screen)


def test_dashboard_shows_a_live_flight_and_its_estop_key_stops_the_fans(tmp_path):
    command, log = fly_command(tmp_path, "estop")
    with TmuxPane(command, tmp_path) as pane:
        pane.wait_for(r"FLYING", timeout_s=60)
        first = pane.capture()
        time.sleep(1.5)
        second = pane.capture()
        assert "FLYING" in second
        assert positions_on_screen(first) != positions_on_screen(second)  # live, changing numbers
        t_key = time.monotonic()
        pane.send_keys(" ")  # e-stop
        pane.wait_for(r"(?i)aborted|e-stop", timeout_s=20)
        assert pane.exit_status(timeout_s=60) == 3  # fly ended on the abort
    aborts = [e for e in events(log) if e.get("state") == "aborted"]
    assert aborts and "e-stop" in aborts[0]["reason"]
    run = FlightRun(None, tmp_path, log, tmp_path / "estop.run.json")
    fans_off = run.fans_off_after(t_key)
    assert fans_off and fans_off[0] - t_key < 1.0  # key press -> Zenoh e-stop -> bridge zeros


def test_quitting_the_view_leaves_the_flight_running(tmp_path):
    command, log = fly_command(tmp_path, "quit")
    with TmuxPane(command, tmp_path) as pane:
        pane.wait_for(r"FLYING", timeout_s=60)
        t_quit = time.monotonic()
        pane.send_keys("q")
        assert pane.exit_status(timeout_s=90) == 0  # fly carried on to the end and landed
    transitions = [e for e in events(log) if e.get("kind") == "transition"]
    assert transitions[-1]["state"] == "disarmed" and "landed" in transitions[-1]["reason"]
    ticks = [r for r in read_flight_log(log, ["tick"]) if r.data["safety"] == "flying"]
    assert ticks[-1].t > t_quit + 5  # the flight went on for many seconds after the view was gone
