"""`groundstation dashboard` for real: in a real 80x24 terminal (tmux) against a stand-in ground station
(tests/support/dashboard_standin.py, its own interpreter), typing keys with send-keys and reading the screen with
capture-pane (the stand-in reports every operator request and e-stop it receives on its stdout); spawned as `fly`
spawns it; without a terminal; and its clean errors. (The views, keys and feed on sample telemetry:
tests/unit/test_dashboard.py; against a real emulator flight: test_dashboard_flight.py.)
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from free_ports import free_tcp_port
from tmux_harness import TmuxPane, dashboard_command, terminal_is_cooked

pytestmark = pytest.mark.e2e
STANDIN = Path(__file__).resolve().parents[1] / "support" / "dashboard_standin.py"


class StandIn:
    """tests/support/dashboard_standin.py in its own interpreter; its JSON events are collected by a reader thread."""

    def __init__(self, listen: str = "tcp/127.0.0.1:0", hold: bool = False) -> None:
        argv = [sys.executable, str(STANDIN), "--listen", listen, "--rate", "20"] + (["--hold"] if hold else [])
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        self.events: queue.Queue = queue.Queue()
        self.seen: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()
        self.locators = self.wait_event(lambda e: e["event"] == "locators", 20)["locators"]

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.events.put(json.loads(line))

    def wait_event(self, predicate, timeout_s: float = 15.0) -> dict:
        for event in self.seen:
            if predicate(event):
                return event
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                event = self.events.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(event)
            if predicate(event):
                return event
        raise AssertionError(f"stand-in: no such event within {timeout_s} s; seen {self.seen[-5:]}")

    def received(self, kind: str) -> list[dict]:
        while not self.events.empty():
            self.seen.append(self.events.get())
        return [e for e in self.seen if e["event"] == kind]

    def send(self, word: str) -> None:
        self.proc.stdin.write(word + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def t_flight(screen: str) -> float:
    match = re.search(r"track\s+([\d.]+) / ", screen)
    assert match, screen
    return float(match.group(1))


needs_tmux = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
# The view's tests run on a plain link (the stand-in listens on tcp/); the secured dashboard flies in
# test_fly_faults.py (its e-stop) and test_bridge_intruders.py (its certificate at the bridge).
INSECURE = ["--set", "link.security=insecure"]
FAST = ["--set", "dashboard.refresh_hz=10", *INSECURE]
OPERATOR = ["--operator", "tester"]  # an operator's dashboard (arm, reset, disarm): its requests on .../operator/tester


@needs_tmux
def test_dashboard_in_a_real_terminal(tmp_path):
    standin = StandIn(hold=True)
    pane = TmuxPane(dashboard_command(standin.locators, "01", [*FAST, *OPERATOR]), tmp_path)
    try:
        pane.start()
        # connected, but the ground station publishes nothing yet
        first = float(pane.wait_for(r"waited ([\d.]+) s", 20).group(1))
        assert "waiting for telemetry from blimp/01/telemetry..." in pane.last_screen
        later = float(pane.wait_for(lambda s: (m := re.search(r"waited ([\d.]+) s", s)) and float(m.group(1)) > first + 0.5
                                    and m, 10).group(1))
        assert later > first

        standin.send("go")
        pane.wait_for(r"tracking  \|e\| [\d.]+ m", 15)
        rate = int(pane.wait_for(r"telemetry (\d+) Hz", 10).group(1))
        assert 10 <= rate <= 30
        before = t_flight(pane.capture())
        time.sleep(1.2)
        after_screen = pane.capture()
        assert t_flight(after_screen) > before + 0.5  # live numbers, not a frozen screen
        assert " DISARMED " in after_screen

        pane.send_keys("a")
        pane.wait_for("ARM sent \\(seq 1\\) on blimp/01/operator/tester", 10)
        pane.wait_for(" FLYING ", 10)  # the stand-in reacted: armed, then flying after 1 s

        pane.send_keys(" ")
        pane.wait_for("E-STOP sent \\(seq 1\\) on blimp/01/estop", 10)
        pane.wait_for("E-STOP LATCHED", 10)
        assert " ABORTED " in pane.wait_for(lambda s: " ABORTED " in s and s, 10)

        pane.send_keys("r")
        pane.wait_for("RESET sent \\(seq 2\\)", 10)
        pane.wait_for(lambda s: " DISARMED " in s and "E-STOP LATCHED" not in s, 10)
        pane.send_keys("d")
        pane.wait_for("DISARM sent \\(seq 3\\)", 10)

        standin.wait_event(lambda e: e["event"] == "operator" and e["action"] == "disarm", 10)
        operator = [(e["key"], e["action"], e["seq"]) for e in standin.received("operator")]
        key = "blimp/01/operator/tester"
        assert operator == [(key, "arm", 1), (key, "reset", 2), (key, "disarm", 3)]
        assert all(e["source"].startswith("operator-tester:") for e in standin.received("operator"))
        estops = standin.received("estop")
        assert [(e["key"], e["source"], e["seq"]) for e in estops] == [("blimp/01/estop", 2, 1)]  # 2 = DASHBOARD

        standin.send("bad")
        pane.wait_for("bad telemetry 1", 10)
        standin.send("pause")
        pane.wait_for(r"telemetry stale \([\d.]+ s\)", 10)
        standin.send("go")
        pane.wait_for(lambda s: "telemetry stale" not in s and re.search(r"telemetry \d+ Hz", s), 10)

        pane.send_keys("q")
        assert pane.exit_status(15) == 0
        assert pane.terminal_restored() and terminal_is_cooked(pane.stty_after_exit())
        # quitting the view leaves the flight (here: the stand-in) running and publishing
        published = standin.received("published")[-1]["seq"]
        standin.wait_event(lambda e: e["event"] == "published" and e["seq"] > published + 10, 5)
        assert standin.proc.poll() is None
    finally:
        pane.kill()
        standin.stop()


@needs_tmux
def test_dashboard_started_before_the_ground_station_then_sigterm(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    pane = TmuxPane(dashboard_command([endpoint], "01", FAST), tmp_path)
    standin = None
    try:
        pane.start()
        pane.wait_for(r"waiting for telemetry from blimp/01/telemetry\.\.\.", 20)
        pane.wait_for(lambda s: (m := re.search(r"waited ([\d.]+) s", s)) and float(m.group(1)) >= 1.0, 10)
        assert endpoint in pane.last_screen
        standin = StandIn(listen=endpoint)
        assert standin.locators == [endpoint]
        pane.wait_for(r"tracking  \|e\| [\d.]+ m", 20)  # the dashboard's connect retries found it
        pane.send_keys(" ")  # the e-stop works before anything else was pressed
        standin.wait_event(lambda e: e["event"] == "estop" and e["seq"] == 1, 10)

        dashboard = pane.command_pid()
        os.kill(dashboard, signal.SIGTERM)
        assert pane.exit_status(15) == 128 + signal.SIGTERM
        assert pane.terminal_restored() and terminal_is_cooked(pane.stty_after_exit())
        assert standin.proc.poll() is None
    finally:
        pane.kill()
        if standin is not None:
            standin.stop()


@needs_tmux
def test_spawned_dashboard_quits_without_ending_its_parent(tmp_path):
    """`spawn_dashboard` as fly will call it: keys reach the child, `q` ends it, the parent flies on."""
    standin = StandIn()
    report = tmp_path / "launcher.txt"
    launcher = Path(__file__).resolve().parents[1] / "support" / "dashboard_spawn_launcher.py"
    command = shlex.join([sys.executable, str(launcher), str(report), standin.locators[0], *FAST])
    pane = TmuxPane(command, tmp_path)
    try:
        pane.start()
        pane.wait_for(r"tracking  \|e\| [\d.]+ m", 20)
        pane.send_keys(" ")
        pane.wait_for("E-STOP sent \\(seq 1\\) on blimp/01/estop", 10)
        standin.wait_event(lambda e: e["event"] == "estop" and e["source"] == 2, 10)
        pane.send_keys("q")
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and "still-flying 3" not in (report.read_text() if report.exists() else ""):
            time.sleep(0.1)
        lines = report.read_text().splitlines()
        assert lines[0] == "dashboard-exit 0" and "still-flying 3" in lines
        assert pane.exit_status(0.5) is None  # the "flight" is still running after the view quit
        os.kill(pane.command_pid(), signal.SIGTERM)
        assert pane.exit_status(15) == 0 and report.read_text().splitlines()[-1] == "launcher-exit"
        assert pane.terminal_restored() and terminal_is_cooked(pane.stty_after_exit())
    finally:
        pane.kill()
        standin.stop()


def test_without_a_terminal_it_prints_a_status_line_a_second(tmp_path):
    standin = StandIn()
    argv = [sys.executable, "-m", "groundstation", "dashboard", "--connect", standin.locators[0], *INSECURE]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    try:
        lines: list[str] = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and sum("FLYING" in x or "DISARMED" in x for x in lines) < 3:
            lines.append(proc.stdout.readline())
        status = [x for x in lines if x.startswith("blimp 01 DISARMED")]
        assert len(status) >= 3, lines
        elapsed = [float(re.search(r"track ([\d.]+)/", x).group(1)) for x in status]
        assert all(0.5 < b - a < 2.0 for a, b in itertools.pairwise(elapsed))  # about one line a second
        assert "\x1b" not in "".join(lines)  # plain text, no terminal control sequences
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 128 + signal.SIGTERM
        assert "Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        standin.stop()


def test_a_malformed_endpoint_is_a_clean_error():
    argv = [sys.executable, "-m", "groundstation", "dashboard", "--connect", "nonsense", "--plain", "--set", "link.security=insecure"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    assert done.returncode == 2
    assert "groundstation dashboard: Zenoh:" in done.stderr and "Traceback" not in done.stderr


def test_a_dashboard_without_the_labs_keys_is_a_clean_error():
    """Secure by default: a plain endpoint, or a tls/ one without keys, stops before anything is drawn."""
    for endpoint, says in (("tcp/127.0.0.1:7448", "set link.security: insecure explicitly"),
                           ("tls/127.0.0.1:7448", "groundstation pki init")):
        argv = [sys.executable, "-m", "groundstation", "dashboard", "--connect", endpoint, "--plain"]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=30)
        assert done.returncode == 2, done.stderr
        assert says in done.stderr and "Traceback" not in done.stderr
