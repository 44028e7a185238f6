"""The fleet dashboard without processes: 8 blimps fit 80x24 with the selected one's detail, the selection keys,
e-stop all / selected through a fake link, peaks, stale and undecodable telemetry. (The fleet dashboard against a
real fleet flight, in tmux, is in tests/e2e/test_fly_fleet.py.)"""

from __future__ import annotations

import io
import json

from dashboard_standin import Safety, telemetry_at
from rich.console import Console

from groundstation.dashboard.app import handle_action, poll_telemetry
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.fleet_view import build_fleet_view
from groundstation.dashboard.keyboard import FLEET_KEY_ACTIONS, parse_keys
from groundstation.dashboard.link import Sent
from groundstation.records import Telemetry


def flying(blimp: str, seq: int = 40, t: float = 12.0, state: str = "flying") -> Telemetry:
    safety = Safety()
    safety.apply("arm", t - 5)
    safety.tick(t - 3)
    message = telemetry_at(seq, t, blimp=blimp, safety=safety.as_dict())
    message["safety"]["state"] = state
    return Telemetry.from_wire(json.dumps(message).encode())


def fleet_of(n: int, now: float = 12.0) -> FleetDashboardState:
    state = FleetDashboardState(0.0, 1.0, ("tcp/127.0.0.1:7447",))
    for i in range(n, 0, -1):  # arrival order does not matter: the table is in id order
        state.on_telemetry(f"{i:02d}", flying(f"{i:02d}", t=now), now)
    return state


def render(state: FleetDashboardState, now: float, width: int = 80, height: int = 24) -> list[str]:
    console = Console(width=width, height=height, record=True, color_system=None, file=io.StringIO())
    console.print(build_fleet_view(state, now, width, height))
    return console.export_text().splitlines()


def test_eight_blimps_fit_80x24_with_the_selected_detail():
    state = fleet_of(8)
    state.select_index(2)
    lines = render(state, 12.0)
    assert len(lines) <= 24 and all(len(line) <= 80 for line in lines)
    text = "\n".join(lines)
    for i in range(1, 9):
        assert any(line.strip(" │").startswith(("> " if i == 3 else "") + f"{i:02d}") for line in lines), i
    assert "fleet: 8 blimps" in text and "8 flying" in text
    assert "blimp 03  FLYING" in text  # the detail panel is the selected blimp's
    assert "E-STOP ALL" in lines[-1]


def test_more_blimps_than_rows_scroll_to_the_selection():
    state = fleet_of(16)
    state.select_index(14)
    lines = render(state, 12.0)
    assert len(lines) <= 24
    text = "\n".join(lines)
    assert "> 15" in text and "of 16)" in text and "blimp 15" in text


def test_selection_keys_move_and_wrap():
    state = fleet_of(3)
    assert state.selected_id == "03"  # the first seen stays selected while others are discovered
    state.select_index(0)
    keys = parse_keys(b"\x1b[B\x1b[Bj\x1b[A3k", FLEET_KEY_ACTIONS)
    assert keys == ["down", "down", "down", "up", "select3", "up"]
    seen = []
    for action in keys:
        handle_action(FakeFleetLink(), state, action, 1.0)
        seen.append(state.selected_id)
    assert seen == ["02", "03", "01", "03", "03", "02"]
    assert parse_keys(b" x", FLEET_KEY_ACTIONS) == ["estop_all", "estop"]


class FakeFleetLink:
    def __init__(self, matched: bool = True, payloads=None) -> None:
        self.matched = matched
        self.sent: list[tuple[str, str]] = []
        self.known: set[str] = set()
        self._payloads = list(payloads or [])

    def payloads(self):
        out, self._payloads = self._payloads, []
        return out

    def know(self, blimp_id: str) -> None:
        self.known.add(blimp_id)

    def estop(self, blimp_id: str) -> Sent:
        self.sent.append(("estop", blimp_id))
        return Sent(f"blimp/{blimp_id}/estop", len(self.sent), self.matched)

    def estop_all(self) -> list[Sent]:
        return [self.estop(b) for b in sorted(self.known)]

    def request(self, blimp_id: str, action: str) -> Sent:
        self.sent.append((action, blimp_id))
        return Sent(f"blimp/{blimp_id}/operator", len(self.sent), self.matched)


def test_estop_all_reaches_every_blimp_seen_and_x_only_the_selected():
    state = FleetDashboardState(0.0, 1.0)
    payloads = [(f"{i:02d}", flying(f"{i:02d}").to_wire()) for i in (1, 2, 3)] + [("04", b"not telemetry")]
    link = FakeFleetLink(payloads=payloads)
    assert poll_telemetry(link, state, 1.0)
    assert state.ids == ["01", "02", "03"] and state.bad == 1 and link.known == {"01", "02", "03", "04"}
    handle_action(link, state, "estop_all", 1.0)
    assert link.sent == [("estop", "01"), ("estop", "02"), ("estop", "03"), ("estop", "04")]
    assert state.notices(1.0)[-1].text == "E-STOP ALL sent to 4 blimps" and state.notices(1.0)[-1].level == "alarm"
    link.sent.clear()
    state.select_index(1)
    handle_action(link, state, "estop", 1.0)
    handle_action(link, state, "land", 1.0)
    assert link.sent == [("estop", "02"), ("land", "02")]
    unheard = FakeFleetLink(matched=False)
    unheard.known = {"01"}
    handle_action(unheard, state, "estop_all", 2.0)
    assert "no subscriber on blimp/01/estop" in state.notices(2.0)[-1].text


def test_peaks_count_only_flying_and_stale_blimps_are_marked():
    state = FleetDashboardState(0.0, 1.0)
    state.on_telemetry("01", flying("01", t=10.0, state="armed"), 10.0)
    assert state.peaks["01"].roll_deg is None  # not flying: the hold before take-off does not count
    for k in range(40):
        t = 10.0 + 0.1 * k
        state.on_telemetry("01", flying("01", seq=41 + k, t=t), t)
    roll_peak = state.peaks["01"].roll_deg
    assert roll_peak is not None and 3.0 < roll_peak <= 4.2 + 1e-9
    state.on_telemetry("02", flying("02", t=14.0), 14.0)
    text = "\n".join(render(state, 16.0))
    assert "telemetry stale: 01, 02" in text and "stale" in text
