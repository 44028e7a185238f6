"""Across machines: `groundstation router` between stations, bridges and dashboards (`link.topology: router`).

With real processes: the router (`groundstation router`), `firmware-bridge` processes on emulated gondolas (ptys,
read back here), stand-in stations (tests/support/gs_standin.py) and a stand-in fleet dashboard (the fleet dashboard's own
link and model, tests/support/fleet_dashboard_standin.py), every link mutual TLS with a test lab PKI and every command signed.

- on 127.0.0.1: commands flow through the router and the IMU comes back; a dashboard's certificate cannot command
  (the router drops it, although the bridge's ACL would take a command from the router); no certificate, or another
  CA's, gets no link to the router; the fleet dashboard sees every blimp (and, with exact-key rules only, would see
  none: the wildcard finding); a bridge that starts before the router waits for it; the router's exits;
- across network namespaces (one per machine, veth pairs to the router's, no IP forwarding: nothing but the router
  process joins two machines): two stations each flying its own blimp, one fleet dashboard that sees both, the veth
  counters on the router's side; where namespaces cannot be made (not root), the same scenario on 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest
import yaml
import zenoh
from netlab import Child, NetLab, bridge_argv, fleet_dashboard_argv, ip, router_argv, station_argv
from recording_gondola import ZERO_BYTES as ZERO
from recording_gondola import RecordingGondola
from recording_gondola import packet_bytes as packet_for

from firmware_bridge.shared.acl import router_acl
from firmware_bridge.shared.keys import blimp_keys, fleet_telemetry
from firmware_bridge.shared.security import DASHBOARD, GROUNDSTATION, ROUTER, check_certificate, read_command_secret, tls_files
from firmware_bridge.shared.session import (
    SessionSecurity,
    open_session,
    open_zenoh,
    own_locators,
    session_config,
    wait_matching,
)
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from firmware_bridge.shared.wire import (
    BridgeStatus,
    CommandAuth,
    EStopSource,
    RejectReason,
    decode_imu,
    decode_status,
    encode_command,
    encode_estop,
    new_epoch,
)
from groundstation.dashboard.link import DashboardLink
from groundstation.records import OperatorAction, OperatorRequest, Telemetry
from groundstation.security.pki import _cert_pem, _key_pem, make_ca, make_leaf

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[2]


def wait_log(child: Child, text: str, timeout: float = 5.0, more_than: int = 0) -> bool:
    """`text` in the child's stderr more than `more_than` times within `timeout` (the router logs its links every
    half second)."""
    deadline = time.monotonic() + timeout
    while child.log().count(text) <= more_than:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.fixture(scope="module")
def routed(lab_pki, tmp_path_factory) -> Path:
    """The lab's overlay with `link.topology: router`: every process a client of the router."""
    data = yaml.safe_load(lab_pki.overlay.read_text())
    data["link"]["topology"] = "router"
    path = tmp_path_factory.mktemp("routed") / "routed.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def routed_link(path: Path) -> LinkSettings:
    return build(LinkSettings, yaml.safe_load(path.read_text())["link"])


class RoutedLab:
    """On 127.0.0.1: a router for blimps 01 and 02, the bridge of blimp 01 on a gondola (a client of the router),
    and an observer here: a `groundstation` session through the router that reads the bridge's status and IMU.
    The router listens on quic/ (the default; `locators`, what everyone here uses) and on tls/ (`tls_locators`,
    the fallback: the refusals are tested over both)."""

    def __init__(self, tmp: Path, overlay: Path) -> None:
        self.tmp, self.overlay, self.link = tmp, overlay, routed_link(overlay)
        self.children: list[Child] = []
        self.board: RecordingGondola | None = None
        self.session: zenoh.Session | None = None
        try:
            self.router = self.child("router", router_argv(overlay, ["quic/127.0.0.1:0", "tls/127.0.0.1:0"], ["01", "02"]))
            every = json.loads(self.router.wait_for("LOCATORS", 30).split(" ", 1)[1])
            self.locators = [e for e in every if e.startswith("quic/")]
            self.tls_locators = [e for e in every if e.startswith("tls/")]
            assert self.locators and self.tls_locators, every
            self.router.wait_for("READY", 10)
            self.board = RecordingGondola(tmp / "dev", imu_reset_time_s=0.05)
            g = self.board.gondola
            self.bridge = self.child("bridge-01", bridge_argv(overlay, "01", self.locators[0], g.motor_path, g.imu_path))
            self.bridge.wait_for("READY", 30)
            self.keys = blimp_keys(self.link, "01")
            self.session = open_session(connect=self.locators, link=self.link, role=GROUNDSTATION, blimps=["01"])
            self.status: BridgeStatus | None = None
            self.imu: list = []
            self.subs = [self.session.declare_subscriber(self.keys.status, self._on_status),
                         self.session.declare_subscriber(self.keys.imu, lambda s: self.imu.append(decode_imu(s.payload.to_bytes())))]
        except BaseException:
            self.close()
            raise

    def child(self, name: str, argv: list[str]) -> Child:
        c = Child(name, argv, self.tmp)
        self.children.append(c)
        return c

    def _on_status(self, sample) -> None:
        self.status = decode_status(sample.payload.to_bytes())

    def fresh_status(self, timeout: float = 3.0) -> BridgeStatus:
        """A status published after this call."""
        seq = self.status.seq if self.status is not None else -1
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.status
            if s is not None and s.seq > seq + 1:
                return s
            time.sleep(0.02)
        raise AssertionError("no fresh bridge status through the router")

    def close(self) -> None:
        try:
            if self.session is not None:
                self.session.close()
        finally:
            for c in reversed(self.children):
                c.stop()
            if self.board is not None:
                self.board.close()


@pytest.fixture(scope="module")
def lab(tmp_path_factory, routed):
    with closing(RoutedLab(tmp_path_factory.mktemp("router-lab"), routed)) as lab:
        yield lab


def test_commands_flow_through_the_router_and_the_imu_comes_back(lab):
    """A station that knows only the router's address flies the bridge; the IMU, the status and the tokens come
    back the same way; the bridge counts one link, to the router, and no unexpected peer."""
    w = (0.01, -0.005, -0.02, 1e-4)
    station = lab.child("station-01", station_argv(lab.overlay, "01", lab.locators[0], w))
    station.wait_for("READY", 30)
    assert lab.board.wait_packet(packet_for(w), 5.0)
    n_imu = len(lab.imu)
    time.sleep(0.5)
    assert len(lab.imu) - n_imu >= 20  # 100 Hz from the bridge, through the router (a loaded VM: half of it)
    s = lab.fresh_status()
    assert s.links == (0, 0, 0, 1) and not s.unexpected_peer and s.groundstation_alive and s.accepted > 0
    assert s.rejected_auth == 0
    assert wait_log(lab.router, "link up: bridge-01") and wait_log(lab.router, "link up: groundstation")
    t_kill = time.monotonic()
    station.stop(signal.SIGKILL)
    assert lab.board.wait_packet(ZERO, 2.0)  # its token went away through the router: fans off
    first_zero = next(t for t, p in lab.board.bytes_since(t_kill) if p == ZERO)
    assert first_zero - t_kill < 1.0


def _client(link: LinkSettings, connect: list[str], tls: dict | None) -> zenoh.Session:
    """One try of a bare client (no ACL of its own: what an intruder would run) with a raw TLS block."""
    conf = session_config([], connect, link)
    if tls is not None:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    """Another CA's `groundstation` certificate."""
    d = tmp_path_factory.mktemp("foreign")
    ca_key, ca = make_ca("someone else's CA")
    key, cert = make_leaf(GROUNDSTATION, ca_key, ca)
    (d / "rogue.pem").write_bytes(_cert_pem(cert))
    (d / "rogue.key").write_bytes(_key_pem(key))
    return d


@pytest.mark.parametrize(("transport", "who"), [
    ("tls", "plain tcp"), *((t, w) for t in ("tls", "quic") for w in ("tls without a client certificate",
                                                                      "another CA's groundstation"))])
def test_without_a_lab_certificate_no_link_to_the_router(lab, foreign, lab_pki, transport, who):
    ca = str(lab_pki.path("ca", ".pem"))
    locators = lab.locators if transport == "quic" else lab.tls_locators
    port = locators[0].rsplit(":", 1)[1]
    insecure = build(LinkSettings, {"security": "insecure", "topology": "router"})
    connect, tls, reason = {
        "plain tcp": ([f"tcp/127.0.0.1:{port}"], None, "received corrupt message"),
        "tls without a client certificate": (locators, {"root_ca_certificate": ca}, "peer sent no certificates"),
        "another CA's groundstation": (locators, {
            "root_ca_certificate": ca, "enable_mtls": True, "connect_certificate": str(foreign / "rogue.pem"),
            "connect_private_key": str(foreign / "rogue.key")}, "invalid peer certificate: UnknownIssuer"),
    }[who]
    seen = lab.router.log().count(reason)  # the same refusal over the other transport is logged the same way
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        session = _client(insecure, connect, tls)
        session.close()
    assert wait_log(lab.router, reason, more_than=seen)  # this refusal, in the router's log


def test_a_station_without_its_keys_does_not_start(lab, tmp_path):
    data = yaml.safe_load(lab.overlay.read_text())
    data["link"]["tls"]["certificate"] = str(tmp_path / "missing-{role}.pem")
    overlay = tmp_path / "nokeys.yaml"
    overlay.write_text(yaml.safe_dump(data))
    out = subprocess.run(station_argv(overlay, "01", lab.locators[0], (0.01, 0, 0, 0)), cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode != 0 and "no such file" in out.stderr and "READY" not in out.stdout


def test_the_fleet_dashboard_sees_every_blimp_through_the_router(lab):
    """Two stations (blimps 01 and 02) publish telemetry; one fleet dashboard (a DashboardLink of no blimp: one
    subscriber on blimp/*/telemetry) sees both, and each station's own dashboard link too."""
    stations = [open_session(connect=lab.locators, link=lab.link, role=GROUNDSTATION, blimps=[b]) for b in ("01", "02")]
    dash = open_session(connect=lab.locators, link=lab.link, role=DASHBOARD)
    try:
        fleet = DashboardLink(dash, lab.link)
        pubs = [s.declare_publisher(blimp_keys(lab.link, b).telemetry) for s, b in zip(stations, ("01", "02"))]
        assert all(wait_matching(p, 10.0) for p in pubs)
        seen: dict[str, int] = {}
        for seq in range(20):
            for p, b in zip(pubs, ("01", "02")):
                p.put(Telemetry(seq=seq, t=time.monotonic(), blimp=b).to_wire())
            time.sleep(0.02)
            for blimp_id, payload in fleet.payloads():
                assert Telemetry.from_wire(payload).blimp == blimp_id
                seen[blimp_id] = seen.get(blimp_id, 0) + 1
        time.sleep(0.2)
        for blimp_id, _ in fleet.payloads():
            seen[blimp_id] = seen.get(blimp_id, 0) + 1
        assert sorted(seen) == ["01", "02"] and min(seen.values()) >= 15, seen
    finally:
        dash.close()
        for s in stations:
            s.close()


def test_the_wildcard_finding_an_exact_rule_drops_a_wildcard_subscriber(lab_pki, routed):
    """What Zenoh's ACL does with a subscriber declared on blimp/*/telemetry when the rules name blimp/01/telemetry
    exactly: the declaration is dropped (a rule must include the declared expression), so the station never learns
    of the subscriber and the fleet view stays empty, silently; a subscriber on the exact key still gets its data.
    With the wildcard in the subscription rule (router_acl) both work (the test above)."""
    link = routed_link(routed)
    acl = router_acl(link, ["01"])
    for rule in acl["rules"]:
        rule["key_exprs"] = [k for k in rule["key_exprs"] if k != fleet_telemetry(link)]
    acl["rules"] = [r for r in acl["rules"] if r["key_exprs"]]
    kept = {r["id"] for r in acl["rules"]}
    for p in acl["policies"]:
        p["rules"] = [r for r in p["rules"] if r in kept]
    files = tls_files(link, ROUTER)
    security = SessionSecurity(ROUTER, files, check_certificate(files), acl)
    router = zenoh.open(session_config(["tls/127.0.0.1:0"], [], link, admin=True, security=security, mode="router"))
    try:
        loc = own_locators(router)
        station = open_session(connect=loc, link=link, role=GROUNDSTATION, blimps=["01"])
        # Two dashboards: within one session a sample that arrived for an allowed subscriber is also handed to its
        # wildcard subscriber (local delivery), which would hide the finding.
        fleet_view = open_session(connect=loc, link=link, role=DASHBOARD)
        one_blimp = open_session(connect=loc, link=link, role=DASHBOARD)
        try:
            wild, exact = [], []
            subs = [fleet_view.declare_subscriber(fleet_telemetry(link), lambda s: wild.append(1)),
                    one_blimp.declare_subscriber(blimp_keys(link, "01").telemetry, lambda s: exact.append(1))]
            pub = station.declare_publisher(blimp_keys(link, "01").telemetry)
            assert wait_matching(pub, 10.0)  # the exact subscriber
            time.sleep(0.3)
            for seq in range(10):
                pub.put(Telemetry(seq=seq, t=time.monotonic(), blimp="01").to_wire())
                time.sleep(0.02)
            time.sleep(0.3)
            assert len(exact) == 10 and not wild, (len(exact), len(wild))
            del subs
        finally:
            one_blimp.close()
            fleet_view.close()
            station.close()
    finally:
        router.close()


def test_the_zenohd_config_is_the_same_router(tmp_path, routed):
    """`groundstation router --zenohd-config FILE` writes what zenohd would run: Zenoh's own config parser (the
    one zenohd uses) reads it, and a router opened from it routes the station's command and drops a dashboard's."""
    path = tmp_path / "zenohd.json5"
    out = subprocess.run([sys.executable, "-m", "groundstation", "router", "--config", str(routed), "--blimps", "01",
                          "--listen", "tls/127.0.0.1:0", "--zenohd-config", str(path)], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    conf = zenoh.Config.from_file(str(path))
    assert json.loads(conf.get_json("mode")) == "router"
    conf.insert_json5("adminspace/enabled", "true")  # to read its port here; zenohd needs none
    link = routed_link(routed)
    k = blimp_keys(link, "01")
    router = zenoh.open(conf)
    try:
        loc = own_locators(router)
        sessions = {role: open_session(connect=loc, link=link, role=role, blimps=["01"])
                    for role in ("bridge-01", GROUNDSTATION, DASHBOARD)}
        try:
            got: list[bytes] = []
            sub = sessions["bridge-01"].declare_subscriber(k.cmd, lambda s: got.append(s.payload.to_bytes()))
            pubs = {role: sessions[role].declare_publisher(k.cmd) for role in (GROUNDSTATION, DASHBOARD)}
            assert wait_matching(pubs[GROUNDSTATION], 10.0)
            time.sleep(0.2)
            for role, pub in pubs.items():
                pub.put(role.encode())
            time.sleep(0.3)
            assert got == [GROUNDSTATION.encode()]
            del sub
        finally:
            for session in sessions.values():
                session.close()
    finally:
        router.close()


def free_tls_endpoint() -> str:
    """A TLS endpoint on 127.0.0.1 at a port nothing holds now (bound, read, released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tls/127.0.0.1:{s.getsockname()[1]}"


def started(children: list[Child], name: str, argv: list[str], log_dir: Path, ready_s: float | None = 30) -> Child:
    """A child of the lab, kept in `children` (stopped in the test's finally) and, unless `ready_s` is None, READY."""
    child = Child(name, argv, log_dir)
    children.append(child)
    if ready_s is not None:
        child.wait_for("READY", ready_s)
    return child


def test_a_bridge_started_before_the_router_waits_for_it(tmp_path, routed):
    """The bridge is a client of the router: it waits (re-sending zeros) until the router answers, then flies; a
    SIGTERM while it waits ends it at once with status 0."""
    board = RecordingGondola(tmp_path / "dev", imu_reset_time_s=0.05)
    children: list[Child] = []
    try:
        endpoint = free_tls_endpoint()  # a free port for a router that is not there yet
        g = board.gondola
        early = Child("early-bridge", bridge_argv(routed, "01", endpoint, g.motor_path, g.imu_path), tmp_path)
        children.append(early)
        time.sleep(3.0)
        assert early.proc.poll() is None and "READY" not in "".join(early.out.all)
        assert "waiting for the router at " + endpoint in early.log()
        assert board.last_bytes() == ZERO  # zeros, re-sent while it waits
        t0 = time.monotonic()
        assert early.stop() == 0 and time.monotonic() - t0 < 3.0
        bridge = started(children, "bridge", bridge_argv(routed, "01", endpoint, g.motor_path, g.imu_path), tmp_path, None)
        time.sleep(1.5)
        started(children, "router", router_argv(routed, endpoint, ["01"]), tmp_path)
        bridge.wait_for("READY", 30)
        w = (0.0, 0.01, -0.03, 0.0)
        started(children, "station", station_argv(routed, "01", endpoint, w), tmp_path)
        assert board.wait_packet(packet_for(w), 5.0)
    finally:
        for c in reversed(children):
            c.stop()
        board.close()


def test_a_router_restart_stops_the_fans_and_the_flight_resumes(tmp_path, routed):
    """The router goes (SIGKILL): behind it the bridge loses the station's token and zeroes the fans at once; the
    router comes back on the same endpoint: both clients reconnect by themselves and the same station flies again."""
    board = RecordingGondola(tmp_path / "dev", imu_reset_time_s=0.05)
    children: list[Child] = []
    try:
        endpoint = free_tls_endpoint()
        router = started(children, "router-1", router_argv(routed, endpoint, ["01"]), tmp_path)
        g = board.gondola
        started(children, "bridge", bridge_argv(routed, "01", endpoint, g.motor_path, g.imu_path), tmp_path)
        w = (0.01, 0.0, -0.03, 0.0)
        started(children, "station", station_argv(routed, "01", endpoint, w), tmp_path)
        assert board.wait_packet(packet_for(w), 5.0)
        t_kill = time.monotonic()
        router.stop(signal.SIGKILL)
        assert board.wait_packet(ZERO, 2.0)
        first_zero = next(t for t, p in board.bytes_since(t_kill) if p == ZERO)
        assert first_zero - t_kill < 1.0  # the link to the router closed: the token went with it
        router2 = started(children, "router-2", router_argv(routed, endpoint, ["01"]), tmp_path)
        assert board.wait_packet(packet_for(w), 10.0)  # reconnected, token back, the same epoch flies on
        assert wait_log(router2, "link up: bridge-01") and wait_log(router2, "link up: groundstation")
    finally:
        for c in reversed(children):
            c.stop()
        board.close()


def test_the_router_exits_cleanly_and_refuses_to_start_without_its_keys(tmp_path, routed, lab_pki):
    for sig in (signal.SIGINT, signal.SIGTERM):
        router = Child(f"router-{sig}", router_argv(routed, "tls/127.0.0.1:0", ["01"]), tmp_path)
        router.wait_for("READY", 30)
        assert router.stop(sig) == 0
    data = yaml.safe_load(routed.read_text())
    data["link"]["tls"]["private_key"] = str(tmp_path / "nowhere-{role}.key")
    nokeys = tmp_path / "nokeys.yaml"
    nokeys.write_text(yaml.safe_dump(data))
    for argv, says in ((router_argv(nokeys, "tls/127.0.0.1:0", ["01"]), "nowhere-router.key: no such file"),
                       (router_argv(routed, "tcp/127.0.0.1:0", ["01"]), "tcp/ is not encrypted"),
                       (router_argv(routed, "tls/127.0.0.1:0", ["0/1"]), "key-safe id")):
        out = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and says in out.stderr, (argv, out.stderr)


def test_only_an_operator_asks_through_the_router_and_only_on_its_own_key(lab):
    """Operator requests through the router: a viewer's certificate (dashboard) gets nothing across, whichever key
    it tries; operator-bob cannot put alice's key (so cannot ask in her name); operator-alice's request on her own key
    reaches the station, which reads who asked from the key, whatever the request's `source` claims."""
    k = lab.keys
    got: list[tuple[str, str]] = []
    sub = lab.session.declare_subscriber(
        k.operators, lambda s: got.append((str(s.key_expr), OperatorRequest.from_wire(s.payload.to_bytes()).source)))

    def raw_client(role: str) -> zenoh.Session:
        files = tls_files(lab.link, role)
        security = SessionSecurity(role, files, check_certificate(files), None)  # no ACL of its own
        session = open_zenoh(lambda: session_config([], lab.locators, lab.link, security=security), "client", lab.locators)
        assert session is not None
        return session

    clients = {role: raw_client(role) for role in ("dashboard", "operator-bob", "operator-alice")}
    try:
        time.sleep(0.5)
        tries = {"dashboard": [k.operator_request("alice"), k.operator_request("dashboard"), f"{k.operators[:-2]}"],
                 "operator-bob": [k.operator_request("alice")], "operator-alice": [k.operator_request("alice")]}
        for _ in range(5):
            for role, keys in tries.items():
                for key in keys:
                    clients[role].put(key, OperatorRequest(OperatorAction.RESET, 1, f"{role} says operator-carol").to_wire())
            time.sleep(0.05)
        time.sleep(0.5)
    finally:
        for c in clients.values():
            c.close()
        sub.undeclare()
    assert got and set(got) == {(k.operator_request("alice"), "operator-alice says operator-carol")}


def test_a_dashboard_certificate_cannot_command_through_the_router(lab, lab_pki):
    """A dashboard's certificate that even holds the blimp's command secret (a valid MAC, the bridge's nonce) and
    declares the station's token: the router drops its commands and its token, so nothing reaches the bridge,
    whose own ACL would take a command from the router. Its e-stop (any lab certificate) does reach the bridge.
    (Last of the tests on `lab`: the e-stop stays latched.)"""
    keys = lab.keys
    files = tls_files(lab.link, DASHBOARD)
    security = SessionSecurity(DASHBOARD, files, check_certificate(files), None)  # no ACL of its own
    intruder = open_zenoh(lambda: session_config([], lab.locators, lab.link, security=security), "client", lab.locators)
    assert intruder is not None
    try:
        nonce = {"value": 0}

        def on_status(sample) -> None:
            nonce["value"] = decode_status(sample.payload.to_bytes()).session_nonce

        sub = intruder.declare_subscriber(keys.status, on_status)
        token = intruder.liveliness().declare_token(keys.alive_groundstation)
        cmd = intruder.declare_publisher(keys.cmd)
        deadline = time.monotonic() + 5
        while not nonce["value"] and time.monotonic() < deadline:
            time.sleep(0.02)
        assert nonce["value"]  # it reads the status (a dashboard may): it knows the nonce
        before = lab.fresh_status()
        t0 = time.monotonic()
        auth, epoch = CommandAuth(read_command_secret(lab.link, "01"), "01"), new_epoch()
        for seq in range(1, 51):
            cmd.put(encode_command(seq, 0.02, 0.0, -0.05, 0.0, armed=True, epoch=epoch, nonce=nonce["value"], auth=auth))
            time.sleep(0.01)
        after = lab.fresh_status()
        assert not cmd.matching_status.matching  # the router never told it of the bridge's subscription
        assert after.received == before.received and not after.groundstation_alive
        assert lab.board.kinds_since(t0) <= {ZERO}
        intruder.put(keys.estop, encode_estop(source=EStopSource.DASHBOARD, reason=0, seq=1))
        deadline = time.monotonic() + 3
        while lab.status.estops == before.estops and time.monotonic() < deadline:
            time.sleep(0.02)
        assert lab.status.estops == before.estops + 1 and lab.status.estop_latched
        token.undeclare()
        del sub
    finally:
        intruder.close()


# ============================================================================================ across machines
MACHINES = ["s1", "s2", "p1", "p2", "d"]  # station 1, station 2, the Pi of blimp 01, of blimp 02, a dashboard


@pytest.fixture
def machines(request):
    """"netns": a NetLab (namespaces made, removed on every path); "loopback": None (everything on 127.0.0.1)."""
    if request.param == "loopback":
        yield None
        return
    net = NetLab(MACHINES)
    try:
        try:
            net.create()
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot make network namespaces here (`ip netns add`: {exc.stderr.strip()}; the test needs root): "
                        "the loopback variant of this test runs the same scenario on 127.0.0.1")
        yield net
    finally:
        net.close()
        assert not [n for n in ip("netns", "list", check=False).stdout.split() if n.startswith(net.tag)]


@pytest.mark.parametrize("machines", ["netns", "loopback"], indirect=True)
def test_two_stations_one_router_one_fleet_dashboard(machines, tmp_path, routed):
    """Station 1 flies blimp 01, station 2 blimp 02, each knowing only the router's address; one fleet dashboard
    sees both. Across namespaces, every byte between two machines crosses the router's veths (counted), and a
    station cannot even reach a bridge's machine."""
    net: NetLab | None = machines
    boards = {b: RecordingGondola(tmp_path / f"dev-{b}", imu_reset_time_s=0.05) for b in ("01", "02")}
    children: list[Child] = []

    def start(name: str, machine: str, argv: list[str]) -> Child:
        c = Child(name, [*(net.prefix(machine) if net else []), *argv], tmp_path)
        children.append(c)
        return c

    try:
        router = start("router", "r", router_argv(routed, "tls/0.0.0.0:7447" if net else "tls/127.0.0.1:0", ["01", "02"]))
        locators = json.loads(router.wait_for("LOCATORS", 30).split(" ", 1)[1])
        router.wait_for("READY", 10)

        def endpoint(machine: str) -> str:
            return net.router_endpoint(machine) if net else locators[0]

        if net:
            # tls/0.0.0.0 is every address of the router's namespace: one per machine's link
            assert all(any(f"/{net.router_address(m)}:" in loc for loc in locators) for m in MACHINES), locators
            before = {m: net.counters(m) for m in MACHINES}
        bridges = {}
        for b, machine in (("01", "p1"), ("02", "p2")):
            g = boards[b].gondola
            bridges[b] = start(f"bridge-{b}", machine, bridge_argv(routed, b, endpoint(machine), g.motor_path, g.imu_path))
        for c in bridges.values():
            c.wait_for("READY", 60)
        dashboard = start("dashboard", "d", fleet_dashboard_argv(routed, endpoint("d"), 60.0))
        dashboard.wait_for("READY", 60)
        wrench = {"01": (0.01, 0.0, -0.02, 0.0), "02": (0.0, 0.012, -0.03, 1e-4)}
        # The stand-in's 0.15 s disarmed start leaves 50 ms beyond the bridge's 0.1 s epoch hold: its first command
        # must not be late (it once was, 57-69 ms, by an import on its loop's first turn: docs/link.md).
        stations = {b: start(f"station-{b}", machine, station_argv(routed, b, endpoint(machine), wrench[b], "--telemetry-hz", "10"))
                    for b, machine in (("01", "s1"), ("02", "s2"))}
        for c in stations.values():
            c.wait_for("READY", 60)
        for b in ("01", "02"):
            assert boards[b].wait_packet(packet_for(wrench[b]), 10.0), b  # each station flies its own blimp
        dashboard.wait_for('SEEN ["01", "02"]', 20)
        time.sleep(1.0)
        if net:
            # a station cannot reach a bridge's machine: no route, only the router's /30
            assert net.can_connect("s1", net.address("p1"), 7447) == "Network is unreachable"
            assert net.can_connect("s1", net.router_address("s1"), 7447) == "connected"
            after = {m: net.counters(m) for m in MACHINES}
            for m in MACHINES:
                assert after[m]["rx_bytes"] - before[m]["rx_bytes"] > 2_000, (m, before[m], after[m])
                assert after[m]["tx_bytes"] - before[m]["tx_bytes"] > 2_000, (m, before[m], after[m])
            # commands go station -> router -> bridge: what the router receives from s1 it sends on to p1
            assert after["p1"]["tx_packets"] - before["p1"]["tx_packets"] > 100
        for c in stations.values():
            c.stop()
        for b in ("01", "02"):
            assert boards[b].wait_packet(ZERO, 2.0), b
        assert dashboard.stop() == 0
        fleet = json.loads(dashboard.out.last("FLEET").split(" ", 1)[1])
        assert fleet["ids"] == ["01", "02"] and fleet["bad"] == 0 and min(fleet["messages"].values()) >= 10, fleet
        for b, c in bridges.items():
            assert c.stop() == 0
            stats = json.loads(c.out.last("STATS").split(" ", 1)[1])
            refused = [n for reason, n in enumerate(stats["rejected"]) if reason != RejectReason.DISARMED]
            assert stats["accepted"] > 50 and stats["links"] == [0, 0, 0, 1] and sum(refused) == 0, (b, stats)
            assert stats["rejected"][RejectReason.DISARMED] > 0  # the station's disarmed start (before it arms)
        assert router.stop() == 0
        log = router.log()
        for role in ("groundstation", "bridge-01", "bridge-02", "dashboard"):
            assert f"link up: {role}" in log
    finally:
        for c in reversed(children):
            c.kill()
        for board in boards.values():
            board.close()


def test_stale_namespaces_of_crashed_runs_are_removed():
    """A run killed before its finalizer leaves gtmab-<pid>-* behind: the next NetLab deletes those whose pid is
    gone, and never another live run's."""
    from netlab import remove_stale_namespaces

    dead, live = "gtmab-4194305-x", f"gtmab-{os.getpid()}-alive"  # 4194305: above the largest pid Linux has (2^22)
    try:
        ip("netns", "add", dead)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot make network namespaces here: {exc.stderr.strip()}")
    try:
        ip("netns", "add", live)
        assert dead in remove_stale_namespaces()
        names = ip("netns", "list").stdout.split()
        assert dead not in names and live in names
    finally:
        ip("netns", "del", dead, check=False)
        ip("netns", "del", live, check=False)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
