"""Viewers and operators at the station, with real mutual-TLS Zenoh sessions of the test lab PKI (operators alice
and bob): only an operator's request reaches the station's link, which names the asker by the certificate the ACL
checked (the request's key), never by the request's own `source`; a viewer's dashboard sends no request and says
so; a name outside link.operators is refused before a session opens."""

from __future__ import annotations

import io
import time

import pytest
import zenoh
from rich.console import Console

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import SecurityError, check_certificate, tls_files
from firmware_bridge.shared.session import SessionSecurity, open_session, session_config, session_security
from firmware_bridge.shared.typed_config import to_plain
from groundstation.config import load_config
from groundstation.dashboard.app import handle_action
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.fleet_view import build_fleet_view
from groundstation.dashboard.link import DashboardLink, NotAnOperator
from groundstation.dashboard.view import build_view
from groundstation.flight.interfaces import OperatorCall
from groundstation.flight.link import GroundLink
from groundstation.records import OperatorAction, OperatorRequest

pytestmark = pytest.mark.e2e  # real Zenoh sessions on 127.0.0.1: not a unit test


def station_config(link):
    return load_config([], {"link": to_plain(link)})


def raw_peer(link, role: str, connect: list[str]) -> zenoh.Session:
    """A peer with the role's lab certificate and none of our ACLs on its own side (what an intruder would run)."""
    files = tls_files(link, role)
    return zenoh.open(session_config([], connect, link, False, SessionSecurity(role, files, check_certificate(files), None)))


def poll_until(link: GroundLink, count: int, timeout_s: float = 5.0) -> list[OperatorCall]:
    calls: list[OperatorCall] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(calls) < count:
        calls += link.poll(time.monotonic()).operator
        time.sleep(0.02)
    time.sleep(0.3)  # anything else that was coming
    return calls + link.poll(time.monotonic()).operator


def test_only_operators_reach_the_station_and_the_key_names_who_asked(lab_pki):
    """A raw `dashboard` session (no ACL of its own) puts arm and reset on every operator key and on the old shared
    key, claiming to be operator-alice; raw operator-bob puts alice's key: the station's link takes none of them.
    Alice's own dashboard (DashboardLink as operator-alice) arms: the link hands the pilot ARM from operator-alice."""
    k = blimp_keys(lab_pki.link, "01")
    station = GroundLink(station_config(lab_pki.link), listen=["tls/127.0.0.1:0"], connect=[], admin=True).open()
    sessions: list[zenoh.Session] = []
    try:
        loc = station.locators()
        intruders = {"dashboard": raw_peer(lab_pki.link, "dashboard", loc),
                     "operator-bob": raw_peer(lab_pki.link, "operator-bob", loc)}
        alice = open_session(connect=loc, link=lab_pki.link, role="operator-alice", blimps=["01"])
        sessions += [*intruders.values(), alice]
        time.sleep(0.5)
        forged = [OperatorRequest(action, 1, "operator-alice").to_wire() for action in (OperatorAction.ARM, OperatorAction.RESET)]
        tries = {"dashboard": [k.operator_request(n) for n in ("alice", "bob", "dashboard")] + ["blimp/01/operator"],
                 "operator-bob": [k.operator_request("alice")]}
        for _ in range(3):
            for role, keys in tries.items():
                for key in keys:
                    for payload in forged:
                        intruders[role].put(key, payload)
            time.sleep(0.05)
        assert poll_until(station, 1, timeout_s=1.0) == []
        sent = DashboardLink(alice, lab_pki.link, "01", "alice").request("01", "arm")
        assert sent.key == "blimp/01/operator/alice" and sent.matched
        assert poll_until(station, 1) == [OperatorCall(OperatorAction.ARM, "operator-alice")]
        assert station.counters.operator_bad == station.counters.operator_refused == 0  # the ACL dropped them first
    finally:
        for s in sessions:
            s.close()
        station.close()


def test_the_station_refuses_a_name_it_does_not_know_and_a_bad_request_counted(lab_pki, insecure_link):
    """Behind the ACL (a router that was given another list, say): a name outside link.operators is refused and
    counted, and so is a payload that is not a request. On an insecure link any name is taken, marked as such."""
    station = GroundLink(station_config(lab_pki.link))
    request = OperatorRequest(OperatorAction.RESET, 1, "x").to_wire()
    assert station._operator_call("blimp/01/operator/mallory", request) is None
    assert station._operator_call("blimp/01/operator/alice", b"{not json") is None
    assert (station.counters.operator_refused, station.counters.operator_bad) == (1, 1)
    assert station._operator_call("blimp/01/operator/alice", request) == OperatorCall(OperatorAction.RESET, "operator-alice")
    plain = GroundLink(station_config(insecure_link))
    call = plain._operator_call("blimp/01/operator/mallory", request)
    assert call is not None and call.asker == "operator-mallory (not authenticated: link.security insecure)"


def test_a_viewers_dashboard_sends_no_request_and_shows_the_keys_unavailable(insecure_link):
    """A viewer's link has no request publisher: a, d, r, l note "operators" and nothing goes out; its e-stop goes
    out as before; the help lines (one blimp, the fleet) show the operator keys as unavailable."""
    got: list[str] = []
    with zenoh.open(session_config(["tcp/127.0.0.1:0"], [], insecure_link)) as session:
        sub = session.declare_subscriber("blimp/01/**", lambda s: got.append(str(s.key_expr)))
        viewer = DashboardLink(session, insecure_link, "01")
        assert not viewer.may_operate
        with pytest.raises(NotAnOperator, match="for operators"):
            viewer.request("01", "arm")
        state = FleetDashboardState.of_one("01", 0.0, 1.0)
        state.set_viewer(not viewer.may_operate)
        for action in ("arm", "reset", "land", "estop"):  # a blimp keeps its last four notices
            handle_action(viewer, state, action, 1.0)
        notes = [n.text for n in state.notices(1.0)]
        assert [n.split(":")[0] for n in notes] == ["ARM NOT SENT", "RESET NOT SENT", "LAND NOT SENT",
                                                    "E-STOP sent (seq 1) on blimp/01/estop"]
        with pytest.raises(NotAnOperator):
            viewer.request("01", "disarm")
        assert "arm is for operators" in notes[0]
        time.sleep(0.3)
        del sub
    assert got == ["blimp/01/estop"]
    blimp = state.selected_blimp
    assert blimp is not None
    one = screen(build_view(blimp, 1.0, 120, 30), 120, 30)
    assert "arm/disarm/reset unavailable" in one and "[a] arm" not in one
    fleet = FleetDashboardState(0.0, 1.0)
    fleet.blimp("01", 1.0)
    fleet.set_viewer(True)
    assert "arm/disarm/reset/land unavailable" in screen(build_fleet_view(fleet, 1.0, 160, 30), 160, 30)
    assert fleet.blimp("02", 1.0).viewer  # a blimp seen later is a viewer's too


def screen(renderable, width: int, height: int) -> str:
    console = Console(width=width, height=height, record=True, color_system=None, file=io.StringIO())
    console.print(renderable)
    return console.export_text()


def test_an_operator_outside_link_operators_is_refused_before_a_session_opens(lab_pki):
    """operator-carol's files may exist, but carol is not in link.operators: no session, and the message says how."""
    from firmware_bridge.shared.typed_config import with_updates

    link = with_updates(lab_pki.link, {"operators": ["alice"]})
    assert session_security(link, "operator-alice", ["tls/127.0.0.1:0"], ["01"]) is not None
    with pytest.raises(SecurityError, match="pki add-operator bob"):
        session_security(link, "operator-bob", ["tls/127.0.0.1:0"], ["01"])
