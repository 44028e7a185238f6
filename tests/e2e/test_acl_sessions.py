"""The access control by role with real mutual TLS sessions on 127.0.0.1 in this process: what each lab role can put,
declare and receive at the bridge and at the ground station (the ACL is the first gate: what it drops never reaches
the application), and what a viewer takes. How the ACLs are built: tests/unit/test_security.py."""

from __future__ import annotations

import time

import pytest
import zenoh

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import check_certificate, tls_files
from firmware_bridge.shared.session import SessionSecurity, link_roles, open_session, own_locators, session_config
from firmware_bridge.shared.settings import LinkSettings

pytestmark = pytest.mark.e2e


def raw_peer(link: LinkSettings, role: str, connect: list[str]) -> zenoh.Session:
    """A peer with the role's lab certificate but none of our ACLs on its own side (what an intruder would run)."""
    files = tls_files(link, role)
    return zenoh.open(session_config([], connect, link, False, SessionSecurity(role, files, check_certificate(files), None)))


def listening(link: LinkSettings, role: str) -> zenoh.Session:
    """Our own session of `role` for blimp 01 (its ACL applied), listening on a free port of 127.0.0.1."""
    return open_session(listen=["tls/127.0.0.1:0"], link=link, admin=True, role=role, blimps=["01"])


def wait_link(session: zenoh.Session, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while not session.info.peers_zid():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_bridge_acl_by_role(lab_pki):
    """What reaches the bridge from each role: only groundstation puts commands and its token; any lab certificate
    puts an e-stop; the dashboard reads the status, never the IMU; a rejected put leaves no trace at the bridge."""
    link = lab_pki.link
    k = blimp_keys(link, "01")
    got: list[str] = []
    bridge = listening(link, "bridge-01")
    try:
        loc = own_locators(bridge)
        subs = [bridge.declare_subscriber(k.cmd, lambda s: got.append("cmd")),
                bridge.declare_subscriber(k.estop, lambda s: got.append("estop")),
                bridge.liveliness().declare_subscriber(k.alive_groundstation, lambda s: got.append("token"), history=True)]
        bridge_token = bridge.liveliness().declare_token(k.alive_bridge)
        pubs = {"status": bridge.declare_publisher(k.status), "imu": bridge.declare_publisher(k.imu)}
        seen = {}
        for role in ("groundstation", "dashboard", "emulator", "bridge-02"):
            got.clear()
            peer = raw_peer(link, role, loc)
            try:
                assert wait_link(peer), role
                rx: list[str] = []
                psubs = [peer.declare_subscriber(k.status, lambda s, rx=rx: rx.append("status")),
                         peer.declare_subscriber(k.imu, lambda s, rx=rx: rx.append("imu"))]
                tok = peer.liveliness().declare_token(k.alive_groundstation)
                time.sleep(0.4)
                for _ in range(3):
                    peer.put(k.cmd, b"c")
                    peer.put(k.estop, b"e")
                    for p in pubs.values():
                        p.put(b"x")
                    time.sleep(0.03)
                time.sleep(0.3)
                seen[role] = (sorted(set(got)), sorted(set(rx)), link_roles(bridge))
                tok.undeclare()
                del psubs
            finally:
                peer.close()
            time.sleep(0.2)
        del subs, bridge_token
    finally:
        bridge.close()
    assert seen["groundstation"] == (["cmd", "estop", "token"], ["imu", "status"], ["groundstation"])
    assert seen["dashboard"] == (["estop"], ["status"], ["dashboard"])
    assert seen["emulator"] == (["estop"], [], ["emulator"])
    assert seen["bridge-02"] == (["estop"], [], ["bridge-02"])


def test_station_acl_by_role(lab_pki):
    """What reaches the ground station: only bridge-01 its blimp's IMU, status and token; an operator its requests on
    its own key only; the dashboard (a viewer) e-stops, never a request; the emulator its truth; another blimp's
    bridge or a second station only e-stops. Every viewer gets the telemetry."""
    link = lab_pki.link
    k = blimp_keys(link, "01")
    got: list[str] = []
    station = listening(link, "groundstation")
    try:
        loc = own_locators(station)
        names = {"imu": k.imu, "status": k.status, "estop": k.estop, "truth": k.truth,
                 "operator/alice": k.operator_request("alice"), "operator/bob": k.operator_request("bob"),
                 "operator/mallory": k.operator_request("mallory")}
        subs = [station.declare_subscriber(key, lambda s, n=n: got.append(n)) for n, key in names.items()
                if not n.startswith("operator/")]
        # as GroundLink: one subscriber on blimp/01/operator/*, the asker is the key's last part
        subs.append(station.declare_subscriber(k.operators, lambda s: got.append(f"operator/{str(s.key_expr).split('/')[-1]}")))
        subs.append(station.liveliness().declare_subscriber(k.alive_bridge, lambda s: got.append("token"), history=True))
        telemetry = station.declare_publisher(k.telemetry)
        seen = {}
        for role in ("bridge-01", "bridge-02", "dashboard", "operator-alice", "emulator", "groundstation"):
            got.clear()
            peer = raw_peer(link, role, loc)
            try:
                assert wait_link(peer), role
                rx: list[str] = []
                psub = peer.declare_subscriber(k.telemetry, lambda s, rx=rx: rx.append("telemetry"))
                tok = peer.liveliness().declare_token(k.alive_bridge)
                time.sleep(0.4)
                for _ in range(3):
                    for key in names.values():
                        peer.put(key, b"x")
                    telemetry.put(b"t")
                    time.sleep(0.03)
                time.sleep(0.3)
                seen[role] = (sorted(set(got)), sorted(set(rx)))
                tok.undeclare()
                del psub
            finally:
                peer.close()
            time.sleep(0.2)
        del subs
    finally:
        station.close()
    assert seen["bridge-01"] == (["estop", "imu", "status", "token"], [])
    assert seen["bridge-02"] == (["estop"], [])
    assert seen["dashboard"] == (["estop"], ["telemetry"])
    assert seen["operator-alice"] == (["estop", "operator/alice"], ["telemetry"])
    assert seen["emulator"] == (["estop", "truth"], [])
    assert seen["groundstation"] == (["estop"], [])


def test_viewers_take_telemetry_from_the_station_only_and_still_stop_and_ask(lab_pki):
    """A viewer (dashboard, one blimp or the fleet's wildcard) and an operator's dashboard, each with its ACL,
    connect to the station and to four forgers (other lab certificates listening, as at the station's address):
    only the station's telemetry is shown; the same viewer without an ACL would take every forger's (so the forgers
    were heard). Their e-stops (and the operator's requests) still reach the station through their own ACL."""
    link = lab_pki.link
    k = blimp_keys(link, "01")
    station = listening(link, "groundstation")
    forgers = {role: raw_peer_listening(link, role) for role in ("emulator", "bridge-01", "dashboard", "operator-alice")}
    viewers: dict[str, zenoh.Session] = {}
    try:
        at_station: list[str] = []
        subs = [station.declare_subscriber(k.estop, lambda s: at_station.append(f"estop {s.payload.to_bytes().decode()}")),
                station.declare_subscriber(k.operators, lambda s: at_station.append(str(s.key_expr)))]
        endpoints = [*own_locators(station), *(loc for s in forgers.values() for loc in own_locators(s))]
        viewers = {"dashboard": open_session(connect=endpoints, link=link, role="dashboard", blimps=["01"]),
                   "fleet": open_session(connect=endpoints, link=link, role="dashboard"),
                   "operator-alice": open_session(connect=endpoints, link=link, role="operator-alice", blimps=["01"]),
                   "no acl": raw_peer(link, "dashboard", endpoints)}
        shown: dict[str, set[str]] = {name: set() for name in viewers}
        for name, v in viewers.items():
            key = "blimp/*/telemetry" if name == "fleet" else k.telemetry
            subs.append(v.declare_subscriber(key, lambda s, n=name: shown[n].add(s.payload.to_bytes().decode())))
        deadline = time.monotonic() + 10
        senders = {"groundstation": station, **forgers}
        while time.monotonic() < deadline and len(shown["no acl"]) < len(senders):
            for role, s in senders.items():
                s.put(k.telemetry, role.encode())
            time.sleep(0.05)
        time.sleep(0.3)
        for name in ("dashboard", "fleet", "operator-alice"):
            viewers[name].put(k.estop, name.encode())
        viewers["operator-alice"].put(k.operator_request("alice"), b"{}")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(at_station) < 4:
            time.sleep(0.02)
        del subs
    finally:
        for s in (*viewers.values(), *forgers.values(), station):
            s.close()
    assert shown["no acl"] == set(senders)  # every forger was heard by a viewer without the ACL
    assert shown["dashboard"] == shown["fleet"] == shown["operator-alice"] == {"groundstation"}
    assert sorted(at_station) == ["blimp/01/operator/alice", "estop dashboard", "estop fleet", "estop operator-alice"]


def raw_peer_listening(link: LinkSettings, role: str) -> zenoh.Session:
    """A listening peer with the role's lab certificate and no ACL: someone else at the station's address."""
    files = tls_files(link, role)
    security = SessionSecurity(role, files, check_certificate(files), None)
    return zenoh.open(session_config(["tls/127.0.0.1:0"], [], link, True, security))
