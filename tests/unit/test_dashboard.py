"""The dashboard: formatting and layout on sample telemetry, keys, the feed's counters, and the real thing in tmux.

The end-to-end tests run `groundstation dashboard` in a real 80x24 terminal (tmux) against a stand-in ground
station (tests/support/dashboard_standin.py, its own interpreter), type keys with send-keys and read the screen with
capture-pane; the stand-in reports every operator request and e-stop it receives on its stdout.
"""

from __future__ import annotations

import copy
import io
import itertools
import json
import os
import queue
import random
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from dashboard_standin import Safety, telemetry_at
from rich.cells import cell_len
from rich.console import Console
from tmux_harness import TmuxPane, dashboard_command, terminal_is_cooked

from groundstation.dashboard.app import _plain_line, handle_action, poll_telemetry
from groundstation.dashboard.keyboard import parse_keys
from groundstation.dashboard.link import Sent
from groundstation.dashboard.model import DashboardState
from groundstation.dashboard.status import status_line
from groundstation.dashboard.view import attitude_bar, build_view
from groundstation.records import Telemetry, from_plain

KEY = "blimp/01/telemetry"
STANDIN = Path(__file__).resolve().parents[1] / "support" / "dashboard_standin.py"


# ---------------------------------------------------------------------------------------------- helpers
def flying_telemetry(seq: int = 40, t: float = 12.0) -> dict:
    safety = Safety()
    safety.apply("arm", t - 5)
    safety.tick(t - 3)
    return telemetry_at(seq, t, safety=safety.as_dict())


def wire(message: dict) -> bytes:
    """A telemetry dict as a sender puts it on the wire (plain JSON)."""
    return json.dumps(message).encode()


def typed(message: dict) -> Telemetry:
    """What the dashboard makes of that message."""
    return Telemetry.from_wire(wire(message))


def state_with(messages: list[dict], stale_after_s: float = 1.0, start: float = 0.0) -> DashboardState:
    state = DashboardState(KEY, start, stale_after_s, ("tcp/127.0.0.1:7448",))
    for message in messages:
        state.on_telemetry(typed(message), message["t"])
    return state


def render(state: DashboardState, now: float, width: int = 80, height: int = 24) -> list[str]:
    console = Console(width=width, height=height, record=True, color_system=None, file=io.StringIO())
    console.print(build_view(state, now, width, height))
    return console.export_text().splitlines()


# ---------------------------------------------------------------------------------------------- status line
def test_status_line_shows_the_telemetry_values():
    t = flying_telemetry()
    line = status_line(typed(t))
    x, y, z = t["state"]["position"]
    assert "\n" not in line and line.isascii()
    assert line.startswith("blimp 01 FLYING")
    assert f"pos {x:+.2f} {y:+.2f} {z:+.2f}" in line
    assert f"err {t['error']['distance']:.3f}m" in line
    assert f"roll {t['state']['euler_deg'][0]:+.1f}/5.0" in line
    assert f"mocap {t['link']['mocap']['rate_hz']:.0f}Hz" in line
    assert "bridge up" in line and "rej 1" in line and "miss 0" in line
    later = flying_telemetry(seq=80, t=14.0)
    assert status_line(typed(later)) != line  # it follows the numbers, it is not a fixed string


def test_status_line_flags_estop_and_bridge_down():
    t = flying_telemetry()
    t["safety"].update(state="aborted", estop_latched=True, reason="e-stop (dashboard)")
    t["link"]["bridge"]["alive"] = False
    line = status_line(typed(t))
    assert "ABORTED ESTOP-LATCHED (e-stop (dashboard))" in line
    assert "bridge DOWN" in line


def test_status_line_with_only_the_required_keys():
    line = status_line(typed({"v": 1, "seq": 1, "t": 0.0, "safety": {}, "link": {}, "timing": {}}))
    assert "blimp ? UNKNOWN" in line
    assert "pos -- -- --" in line and "mocap -- -- imu --" in line and "miss --" in line


# ---------------------------------------------------------------------------------------------- the live view
def test_full_view_fits_80x24_and_shows_every_panel():
    t = flying_telemetry()
    state = state_with([telemetry_at(i, 10 + i * 0.05, safety=t["safety"]) for i in range(1, 41)])
    lines = render(state, now=state.last_rx + 0.1)
    assert len(lines) == 24
    assert max(cell_len(line) for line in lines) <= 80
    screen = "\n".join(lines)
    for title in ("tracking", "attitude / CBF", "link", "deadlines", "safety events"):
        assert title in screen
    assert " FLYING " in screen and "telemetry 20 Hz" in screen
    latest = state.latest
    assert f"{latest.state.position[0]:+9.3f}{latest.reference.position[0]:+9.3f}" in screen
    assert f"roll  {latest.state.euler_deg[0]:+5.1f}" in screen
    assert "operator arm" in screen and "take-off" in screen
    assert "[space] E-STOP" in screen and "[q] quit view" in screen


def test_view_with_missing_or_null_parts():
    bare = {"v": 1, "seq": 1, "t": 3.0, "safety": {"state": "disarmed"}, "link": {}, "timing": {},
            "state": None, "reference": None, "error": None, "command": None, "cbf": None}
    screen = "\n".join(render(state_with([bare]), now=3.1))
    assert "tracking  (no state yet)" in screen and " DISARMED " in screen
    assert "no safety events yet" in screen and "mocap  --" in screen


def test_view_survives_arbitrary_damage_to_the_telemetry():
    """Drop, null or retype random fields of a full message: the view and the status line never raise."""
    rng = random.Random(7)
    junk = [None, "x", -1, 1e308, [], {}, [1, "a"], True]

    def damage(node, depth=0):
        if isinstance(node, dict) and node:
            for k in rng.sample(sorted(node), k=max(1, len(node) // 3)):
                choice = rng.random()
                if choice < 0.3:
                    del node[k]
                elif choice < 0.7:
                    node[k] = rng.choice(junk)
                else:
                    damage(node[k], depth + 1)

    for i in range(200):
        message = copy.deepcopy(flying_telemetry())
        damage(message)
        message.update(v=1, seq=i + 1, t=float(i))
        telemetry = from_plain(Telemetry, message)  # what decoding leaves of it (required keys aside)
        state = DashboardState(KEY, 0.0, 1.0)
        state.on_telemetry(telemetry, float(i))
        status_line(telemetry)
        assert len(render(state, now=float(i), width=80, height=24)) == 24


def test_waiting_screen_says_what_it_waits_for_and_how_long():
    state = DashboardState(KEY, started=100.0, stale_after_s=1.0, endpoints=("tcp/127.0.0.1:7448",), name="GT-MAB")
    screen = "\n".join(render(state, now=103.3))
    assert "GT-MAB dashboard" in screen
    assert "waiting for telemetry from blimp/01/telemetry..." in screen
    assert "waited 3.3 s" in screen and "tcp/127.0.0.1:7448" in screen
    assert "waited 45 s" in "\n".join(render(state, now=145.0))
    assert _plain_line(state, 103.3) == "waiting for telemetry from blimp/01/telemetry... 3 s"


def test_stale_telemetry_is_marked_with_its_age():
    state = state_with([flying_telemetry(t=20.0)], stale_after_s=1.0)
    assert "telemetry stale" not in "\n".join(render(state, now=20.5))
    screen = "\n".join(render(state, now=25.0))
    assert "telemetry stale (5.0 s)" in screen
    assert _plain_line(state, 25.0).startswith("[telemetry stale 5.0 s] blimp 01 FLYING")


@pytest.mark.parametrize(("width", "height"), [(60, 24), (60, 20), (80, 16), (79, 12), (30, 10), (100, 40)])
def test_smaller_and_larger_terminals_degrade_without_overflow(width, height):
    state = state_with([flying_telemetry()])
    state.note("E-STOP sent (seq 1) on blimp/01/estop", "alarm", 12.0)
    lines = render(state, now=12.1, width=width, height=height)
    assert len(lines) == height
    assert max(cell_len(line) for line in lines) <= width
    screen = "\n".join(lines)
    assert "FLYING" in screen  # the safety state is always there
    assert not re.search(r"\(\d+ x \d+\)", screen)  # no region left to rich's placeholder
    assert "E-STOP sent" in screen  # and so is the confirmation of the last key
    if width >= 60 and height >= 24:
        assert "attitude / CBF" in screen and "tracking" in screen


def test_attitude_bar_fills_towards_the_value_and_colours_by_limit():
    width = 21
    center = width // 2

    def filled(value):
        bar = attitude_bar(value, 5.0, width)
        cells = [i for i, ch in enumerate(bar.plain) if ch in "█<>"]
        return bar, cells

    bar, cells = filled(2.5)  # half the limit: a quarter of the half-bar (the bar spans two limits)
    assert min(cells) > center - 1 and max(cells) == center + round(2.5 / 10 * center)
    bar, cells = filled(-5.0)
    assert max(cells) < center and min(cells) == center - center // 2
    assert bar.plain.count("│") == 1  # the right limit marker; the left one is under the fill
    styles = {str(span.style) for span in attitude_bar(6.0, 5.0, width).spans}
    assert "bold red" in styles
    assert "green" in {str(span.style) for span in attitude_bar(1.0, 5.0, width).spans}
    assert attitude_bar(50.0, 5.0, width).plain.endswith(">")
    assert "█" not in attitude_bar(None, 5.0, width).plain and "█" not in attitude_bar(1.0, None, width).plain


# ---------------------------------------------------------------------------------------------- feed and keys
def test_rate_comes_from_the_sender_even_when_the_view_skips_messages():
    state = DashboardState(KEY, 0.0, 1.0)
    for seq in range(1, 61, 3):  # a 20 Hz stream of which the view saw every third message
        state.on_telemetry(Telemetry(seq=seq, t=seq * 0.05), now=seq * 0.05 + 0.01)
    assert state.rate_hz() == pytest.approx(20.0, rel=0.01)
    assert state.skipped == 2 * 19
    state.on_telemetry(Telemetry(seq=1, t=0.0), now=4.0)  # the ground station restarted
    assert state.rate_hz() is None and state.received == 21


class FakeLink:
    telemetry_key, operator_key, estop_key = KEY, "blimp/01/operator", "blimp/01/estop"

    def __init__(self, payloads=(), matched=True, fail=False):
        self.payloads = list(payloads)
        self.sent: list[tuple[str, int]] = []
        self.matched, self.fail = matched, fail

    def latest_payload(self):
        return self.payloads.pop(0) if self.payloads else None

    def _send(self, what, key):
        if self.fail:
            raise RuntimeError("session closed")
        self.sent.append((what, len(self.sent) + 1))
        return Sent(key, len(self.sent), self.matched)

    def request(self, action):
        return self._send(action, self.operator_key)

    def estop(self):
        return self._send("estop", self.estop_key)


def test_undecodable_telemetry_is_counted_and_shown_never_raised():
    bad = [b"\xff\xfe", b"[1, 2]", b'{"v": 2, "seq": 1}', b'{"v": 1}', b"[" * 100_000, b"null"]
    good = wire(flying_telemetry())
    link = FakeLink([*bad, good])
    state = DashboardState(KEY, 0.0, 1.0)
    while poll_telemetry(link, state, 1.0):
        pass
    assert state.bad == len(bad) and state.received == 1
    screen = "\n".join(render(state, now=1.0))
    assert f"bad telemetry {len(bad)}" in screen
    waiting = DashboardState(KEY, 0.0, 1.0)
    poll_telemetry(FakeLink([b"garbage"]), waiting, 1.0)
    assert "1 undecodable payloads on that key" in "\n".join(render(waiting, now=1.0))


def test_key_actions_publish_and_confirm():
    link = FakeLink()
    state = DashboardState(KEY, 0.0, 1.0)
    for action in ("arm", "estop", "reset", "disarm"):
        handle_action(link, state, action, 1.0)
    assert link.sent == [("arm", 1), ("estop", 2), ("reset", 3), ("disarm", 4)]
    texts = [n.text for n in state.notices(1.0)]
    assert texts[1] == "E-STOP sent (seq 2) on blimp/01/estop" and texts[-1].startswith("DISARM sent")
    assert state.notices(100.0) == []  # confirmations go away after a while

    lonely = DashboardState(KEY, 0.0, 1.0)
    handle_action(FakeLink(matched=False), lonely, "estop", 1.0)
    assert lonely.notices(1.0)[-1].text.endswith("no subscriber yet!")
    assert lonely.notices(1.0)[-1].level == "alarm"
    broken = DashboardState(KEY, 0.0, 1.0)
    handle_action(FakeLink(fail=True), broken, "estop", 1.0)
    assert broken.notices(1.0)[-1].text == "ESTOP NOT SENT: session closed"


def test_keys_are_parsed_and_escape_sequences_skipped():
    assert parse_keys(b"a d r q") == ["arm", "estop", "disarm", "estop", "reset", "estop", "quit"]
    assert parse_keys(b"A D Q x") == ["estop", "estop", "estop"]  # only lower case; space is the e-stop
    # arrows, Insert, F1 and Alt+a: none of their bytes is a key
    assert parse_keys(b"\x1b[A\x1b[2~\x1bOP\x1ba") == []
    assert parse_keys(b"\x1b[1;5Dd") == ["disarm"]


# ---------------------------------------------------------------------------------------------- in tmux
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


@pytest.mark.e2e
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


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.e2e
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


@pytest.mark.e2e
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


@pytest.mark.e2e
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
