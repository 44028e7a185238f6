"""The dashboard: formatting and layout on sample telemetry, keys, the feed's counters, the one-blimp dashboard as
a fleet of one, and its link on real Zenoh sessions. (The real thing in tmux, and the command's processes:
tests/e2e/test_dashboard_tmux.py.)
"""

from __future__ import annotations

import copy
import io
import json
import random
import re

import pytest
from dashboard_standin import Safety, telemetry_at
from rich.cells import cell_len
from rich.console import Console

from groundstation.config import SystemConfig
from groundstation.dashboard.app import FLEET, ONE_BLIMP, _plain_line, dashboard_state, handle_action, plain_lines, poll_telemetry
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.keyboard import FLEET_KEY_ACTIONS, KEY_ACTIONS, parse_keys
from groundstation.dashboard.link import Sent
from groundstation.dashboard.model import DashboardState
from groundstation.dashboard.status import status_line
from groundstation.dashboard.view import attitude_bar, build_view
from groundstation.records import Telemetry, from_plain

KEY = "blimp/01/telemetry"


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


def test_the_runtime_assurance_is_a_line_of_the_header_and_of_the_status_line():
    t = flying_telemetry()
    t["rta"] = {"mode": "backup", "margin_m": 0.123, "reason": "predicted breach", "switches": 1, "backup_s": 0.4}
    state = state_with([t])
    screen = "\n".join(render(state, now=state.last_rx + 0.1))
    assert "RTA BACKUP 0.12 m" in screen
    assert "rta backup" in status_line(typed(t))
    t["rta"] = {"mode": "nominal", "margin_m": 1.5}
    assert "RTA nominal 1.50 m" in "\n".join(render(state_with([t]), now=t["t"] + 0.1))
    del t["rta"]  # the runtime assurance off (or an older station): nothing shown
    assert "RTA" not in "\n".join(render(state_with([t]), now=t["t"] + 0.1))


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
    """A one-blimp DashboardLink without Zenoh: one payload per poll (a ring of one), what was sent."""

    def __init__(self, payloads=(), matched=True, fail=False):
        self._payloads = list(payloads)
        self.sent: list[tuple[str, int]] = []
        self.matched, self.fail = matched, fail

    def payloads(self):
        return [("01", self._payloads.pop(0))] if self._payloads else []

    def know(self, blimp_id):
        pass

    def _send(self, what, key):
        if self.fail:
            raise RuntimeError("session closed")
        self.sent.append((what, len(self.sent) + 1))
        return Sent(key, len(self.sent), self.matched)

    def request(self, blimp_id, action):
        return self._send(action, f"blimp/{blimp_id}/operator/tester")

    def estop(self, blimp_id):
        return self._send("estop", f"blimp/{blimp_id}/estop")


def one_blimp(started: float = 0.0, stale_after_s: float = 1.0) -> FleetDashboardState:
    """A one-blimp dashboard's state: the fleet of blimp 01."""
    return FleetDashboardState.of_one("01", started, stale_after_s)


def test_undecodable_telemetry_is_counted_and_shown_never_raised():
    bad = [b"\xff\xfe", b"[1, 2]", b'{"v": 2, "seq": 1}', b'{"v": 1}', b"[" * 100_000, b"null"]
    good = wire(flying_telemetry())
    link = FakeLink([*bad, good])
    fleet = one_blimp()
    state = fleet.blimps["01"]
    while poll_telemetry(link, fleet, 1.0):
        pass
    assert state.bad == len(bad) and state.received == 1
    screen = "\n".join(render(state, now=1.0))
    assert f"bad telemetry {len(bad)}" in screen
    waiting_fleet = one_blimp()
    waiting = waiting_fleet.blimps["01"]
    poll_telemetry(FakeLink([b"garbage"]), waiting_fleet, 1.0)
    assert "1 undecodable payloads on that key" in "\n".join(render(waiting, now=1.0))


def test_key_actions_publish_and_confirm():
    link = FakeLink()
    state = one_blimp()
    for action in ("arm", "estop", "reset", "disarm"):
        handle_action(link, state, action, 1.0)
    assert link.sent == [("arm", 1), ("estop", 2), ("reset", 3), ("disarm", 4)]
    texts = [n.text for n in state.notices(1.0)]
    assert texts[1] == "E-STOP sent (seq 2) on blimp/01/estop" and texts[-1].startswith("DISARM sent")
    assert state.notices(100.0) == []  # confirmations go away after a while

    lonely = one_blimp()
    handle_action(FakeLink(matched=False), lonely, "estop", 1.0)
    assert lonely.notices(1.0)[-1].text.endswith("no subscriber yet!")
    assert lonely.notices(1.0)[-1].level == "alarm"
    broken = one_blimp()
    handle_action(FakeLink(fail=True), broken, "estop", 1.0)
    assert broken.notices(1.0)[-1].text == "ESTOP NOT SENT: session closed"


def test_keys_are_parsed_and_escape_sequences_skipped():
    assert parse_keys(b"a d r q") == ["arm", "estop", "disarm", "estop", "reset", "estop", "quit"]
    assert parse_keys(b"A D Q x") == ["estop", "estop", "estop"]  # only lower case; space is the e-stop
    # arrows, Insert, F1 and Alt+a: none of their bytes is a key
    assert parse_keys(b"\x1b[A\x1b[2~\x1bOP\x1ba") == []
    assert parse_keys(b"\x1b[1;5Dd") == ["disarm"]




# ---------------------------------------------------------------------------------------------- one blimp, a fleet of one
def screen_text(renderable, width: int = 80, height: int = 24) -> str:
    console = Console(width=width, height=height, record=True, color_system=None, file=io.StringIO())
    console.print(renderable)
    return console.export_text()


def test_a_one_blimp_dashboard_is_a_fleet_of_one_drawn_as_the_blimps_detail():
    config = SystemConfig()
    state = dashboard_state(config, ("tcp/127.0.0.1:7448",), "01", 100.0)
    assert state.ids == ["01"] and state.selected_id == "01"  # known before its first message
    blimp = state.blimps["01"]
    waiting = screen_text(ONE_BLIMP.draw(state, 103.3, 80, 24))
    assert waiting == screen_text(build_view(blimp, 103.3, 80, 24))
    assert "GT-MAB dashboard" in waiting and "waiting for telemetry from blimp/01/telemetry..." in waiting
    assert plain_lines(state, 103.3) == ["waiting for telemetry from blimp/01/telemetry... 3 s"]

    state.on_telemetry("01", typed(flying_telemetry(t=104.0)), 104.0)
    flying = screen_text(ONE_BLIMP.draw(state, 104.1, 80, 24))
    assert " FLYING " in flying and "[space] E-STOP" in flying and "fleet:" not in flying
    assert plain_lines(state, 104.1) == [_plain_line(blimp, 104.1)] and plain_lines(state, 104.1)[0].startswith("blimp 01")
    state.set_keyboard(False)
    assert "keys disabled" in screen_text(ONE_BLIMP.draw(state, 104.1, 80, 24))

    link = FakeLink()
    assert parse_keys(b" ", dict(ONE_BLIMP.keys)) == ["estop"]  # space stops this blimp, as it always did
    handle_action(link, state, "estop", 105.0)
    assert link.sent == [("estop", 1)] and state.notices(105.0)[-1].text == "E-STOP sent (seq 1) on blimp/01/estop"
    assert ONE_BLIMP.keys == KEY_ACTIONS and FLEET.keys == FLEET_KEY_ACTIONS


def test_a_fleet_dashboard_discovers_its_blimps_and_prints_a_line_each():
    state = dashboard_state(SystemConfig(), (), None, 0.0)
    assert state.ids == [] and plain_lines(state, 2.0) == ["waiting for telemetry from blimp/*/telemetry... 2 s"]
    handle_action(FakeLink(), state, "estop", 2.0)
    assert state.notices(2.0)[-1].text == "estop: no blimp seen yet"
    for blimp_id in ("02", "01"):
        message = flying_telemetry(t=3.0)
        message["blimp"] = blimp_id
        state.on_telemetry(blimp_id, typed(message), 3.0)
    lines = plain_lines(state, 3.1)
    assert [line.split()[1] for line in lines] == ["01", "02"]
    assert "fleet: 2 blimps" in screen_text(FLEET.draw(state, 3.1, 80, 24))


def test_a_link_health_warning_is_a_line_of_the_view_and_ends_the_status_line():
    t = flying_telemetry()
    t["link"]["health"] = {"delivery_ratio": 0.71, "delay_p99_ms": 48.0, "longest_gap_ms": 420.0,
                           "warning": "commands applied 71% < 90%; command gap 420 ms > 150 ms"}
    assert status_line(typed(t)).endswith("| LINK: commands applied 71% < 90%; command gap 420 ms > 150 ms")
    state = state_with([telemetry_at(i, 10 + i * 0.05, safety=t["safety"]) for i in range(1, 40)] + [t | {"seq": 41, "t": 12.0}])
    screen = "\n".join(render(state, now=12.1, width=120, height=30))
    assert "link: commands applied 71% < 90%" in screen
    quiet = flying_telemetry()
    assert "LINK" not in status_line(typed(quiet))
    assert "link: " not in "\n".join(render(state_with([quiet]), now=quiet["t"] + 0.1, width=120, height=30))
