"""Intruders against a real `firmware-bridge` process on the emulated gondola, secured with a test lab PKI (as a lab
runs it): over plain TCP, over TLS without a client certificate, with a certificate of another CA named
groundstation, with an expired station certificate, with the lab's own dashboard certificate publishing commands,
and with the station's certificate but not the blimp's command secret. None moves a fan (the emulated motor board is
read), and each refusal is visible: a TLS refusal as one line of the bridge's log, the dashboard by its link in the
status and by the command subscription it never learns of, a command without the secret by its counter in the
status. The station's certificate flies; the dashboard's e-stop stops it; a recorded stream does not fly again
after the bridge restarts; the bridge refuses to start with an expired certificate or on plain TCP."""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from recording_gondola import ZERO_BYTES as ZERO
from recording_gondola import RecordingGondola
from recording_gondola import packet_bytes as packet_for

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import DASHBOARD, GROUNDSTATION
from firmware_bridge.shared.session import open_session, wait_matching
from firmware_bridge.shared.wire import BridgeState, CommandAuth, RejectReason, decode_status, encode_command, encode_estop, new_epoch
from groundstation.config import SystemConfig
from groundstation.emulator.gondola import Gondola
from groundstation.security.pki import _cert_pem, _key_pem, make_ca, make_leaf

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[2]
STANDIN = REPO / "tests" / "support" / "gs_standin.py"
W = (0.02, 0.0, -0.05, 0.0)  # the intruder made fx = 0.020 N, fz = -0.050 N


def v1_armed_command(seq: int, epoch: int) -> bytes:
    """The 40-byte command of docs/wire-formats.md before this change: what the issue's outsider sent."""
    import struct

    return struct.pack("<BBHIIIQ4f", 1, 1, 0, epoch, seq, 0, time.monotonic_ns(), *W)


class SecuredBridge:
    """A bridge process on the gondola's ptys, on tls/127.0.0.1:0 (or `listen`) with the lab's overlay; its stderr in
    a file."""

    def __init__(self, tmp: Path, pki, *extra: str, listen: str = "tls/127.0.0.1:0") -> None:
        self.pki, self.tmp, self.listen = pki, tmp, listen
        self.board = RecordingGondola(tmp / "dev", imu_reset_time_s=0.05)
        self.n = 0
        self.proc: subprocess.Popen | None = None
        self.start(*extra)

    def start(self, *extra: str) -> None:
        self.n += 1
        self.log_path = self.tmp / f"bridge-{self.n}.log"
        with open(self.log_path, "w") as err:  # the child keeps its own copy of the descriptor
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "firmware_bridge.main", "--config", str(self.pki.overlay), "--motor-port",
                 self.board.gondola.motor_path, "--no-imu", "--listen", self.listen, "--print-locators", "--stats-on-exit",
                 "--log-level", "INFO", *extra],
                cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("LOCATORS"), (line, self.log())
        self.locators = json.loads(line.split(" ", 1)[1])
        assert self.proc.stdout.readline().startswith("READY")

    def stop(self) -> dict:
        assert self.proc is not None
        self.proc.terminate()
        out, _ = self.proc.communicate(timeout=15)
        stats = next(json.loads(x.split(" ", 1)[1]) for x in out.splitlines() if x.startswith("STATS"))
        self.proc = None
        return stats

    def log(self) -> str:
        return self.log_path.read_text()

    def close(self) -> None:
        try:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)
        finally:
            self.board.close()


class Observer:
    """A dashboard-certificate session that reads the bridge's status (the ACL lets a dashboard do that)."""

    def __init__(self, pki, locators) -> None:
        self.status = None
        self.session = open_session(connect=locators, link=pki.link, role=DASHBOARD, blimps=["01"])
        self.sub = self.session.declare_subscriber(blimp_keys(pki.link, "01").status, self._on)

    def _on(self, sample) -> None:
        self.status = decode_status(sample.payload.to_bytes())

    def fresh(self, timeout: float = 2.0):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            s = self.status
            if s is not None and s.t_pub_ns > t0 * 1e9:
                return s
            time.sleep(0.02)
        raise AssertionError("no fresh bridge status")

    def close(self) -> None:
        self.session.close()


def intruder_config(endpoint: str, tls: dict | None) -> zenoh.Config:
    conf: dict = {"mode": "peer", "connect": {"endpoints": [endpoint]},
                  "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    if tls is not None:
        conf["transport"] = {"link": {"tls": tls}}
    return zenoh.Config.from_json5(json.dumps(conf))


def attack(conf: zenoh.Config, keys, seconds: float = 1.2) -> dict:
    """What the issue's outsider did: declare the station's token and publish armed commands (old and new format)."""
    s = zenoh.open(conf)  # never raises for a refused TLS handshake: the session just has no link
    try:
        tok = s.liveliness().declare_token(keys.alive_groundstation)
        pub = s.declare_publisher(keys.cmd)
        t0 = time.monotonic()
        seq, epoch = 0, new_epoch()
        while time.monotonic() - t0 < seconds:
            seq += 1
            pub.put(v1_armed_command(seq, epoch))
            pub.put(encode_command(seq, *W, epoch=epoch))
            time.sleep(0.01)
        out = {"link": bool(s.info.peers_zid()), "matching": pub.matching_status.matching}
        tok.undeclare()
        return out
    finally:
        s.close()


def bridge_and_observer(tmp: Path, pki, listen: str):
    bridge = SecuredBridge(tmp, pki, listen=listen)
    observer = Observer(pki, bridge.locators)
    try:
        yield bridge, observer
    finally:
        observer.close()
        bridge.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory, lab_pki):
    """A bridge on tls/ (TLS over TCP, the fallback transport) and a dashboard session that reads its status."""
    yield from bridge_and_observer(tmp_path_factory.mktemp("intruders"), lab_pki, "tls/127.0.0.1:0")


@pytest.fixture(scope="module")
def quic_rig(tmp_path_factory, lab_pki):
    """The same on quic/ (TLS 1.3 over UDP, the default transport), for the refusals over QUIC."""
    yield from bridge_and_observer(tmp_path_factory.mktemp("intruders-quic"), lab_pki, "quic/127.0.0.1:0")


@pytest.fixture(scope="module")
def foreign(tmp_path_factory, lab_pki):
    """An outsider's own CA with a certificate named groundstation, and an expired station certificate of the lab."""
    d = tmp_path_factory.mktemp("foreign")
    other_key, other_ca = make_ca("someone else's CA")
    ca_key, ca = lab_pki._load_ca()
    now = dt.datetime.now(dt.UTC)
    certs = {"rogue": make_leaf(GROUNDSTATION, other_key, other_ca),
             "expired": make_leaf(GROUNDSTATION, ca_key, ca, not_before=now - dt.timedelta(days=30),
                                  not_after=now - dt.timedelta(days=1))}
    for name, (key, cert) in certs.items():
        (d / f"{name}.pem").write_bytes(_cert_pem(cert))
        (d / f"{name}.key").write_bytes(_key_pem(key))
    (d / "other-ca.pem").write_bytes(_cert_pem(other_ca))
    return d


@pytest.mark.parametrize(("transport", "who"), [
    ("tls", "plain tcp"), *((t, w) for t in ("tls", "quic") for w in (
        "tls without a client certificate", "another CA's groundstation", "an expired station certificate"))])
def test_an_intruder_without_a_lab_certificate_gets_no_link_and_moves_no_fan(request, foreign, lab_pki, transport, who):
    """Over tls/ (TLS over TCP, the fallback) and quic/ (the default): mutual TLS refuses each of them."""
    bridge, observer = request.getfixturevalue("quic_rig" if transport == "quic" else "rig")
    keys = blimp_keys(lab_pki.link, "01")
    port = bridge.locators[0].rsplit(":", 1)[1]
    ca = str(lab_pki.path("ca", ".pem"))
    conf, log_says = {
        "plain tcp": (intruder_config(f"tcp/127.0.0.1:{port}", None), "received corrupt message"),
        "tls without a client certificate": (intruder_config(bridge.locators[0], {"root_ca_certificate": ca}),
                                             "peer sent no certificates"),
        # it even trusts the lab's (public) CA certificate, so the refusal is the bridge's, of its certificate
        "another CA's groundstation": (intruder_config(bridge.locators[0], {
            "root_ca_certificate": ca, "enable_mtls": True,
            "connect_certificate": str(foreign / "rogue.pem"), "connect_private_key": str(foreign / "rogue.key")}),
            "invalid peer certificate: UnknownIssuer"),
        "an expired station certificate": (intruder_config(bridge.locators[0], {
            "root_ca_certificate": ca, "enable_mtls": True,
            "connect_certificate": str(foreign / "expired.pem"), "connect_private_key": str(foreign / "expired.key")}),
            "invalid peer certificate: certificate expired"),
    }[who]
    before = observer.fresh()
    seen = bridge.log().count(log_says)
    t0 = time.monotonic()
    result = attack(conf, keys)
    after = observer.fresh()
    assert not result["link"] and not result["matching"]
    assert bridge.board.kinds_since(t0) <= {ZERO} and bridge.board.gondola.wrench() == (0.0, 0.0, 0.0, 0.0)  # no fan moved
    assert after.received == before.received and after.links == (0, 1, 0, 0)  # only the observer's link
    assert bridge.log().count(log_says) > seen  # this refusal, one line per attempt, in the bridge's log


def test_the_labs_dashboard_certificate_cannot_command(rig, lab_pki):
    """A lab member's dashboard (a certificate of the lab CA) publishing commands and the station's token: the ACL
    never even announces the command subscription to it, so nothing is sent; its link is counted in the status."""
    bridge, observer = rig
    keys = blimp_keys(lab_pki.link, "01")
    tls = {"root_ca_certificate": str(lab_pki.path("ca", ".pem")), "enable_mtls": True,
           "connect_certificate": str(lab_pki.path("dashboard", ".pem")),
           "connect_private_key": str(lab_pki.path("dashboard", ".key"))}
    before = observer.fresh()
    t0 = time.monotonic()
    seen: list = []

    def watch() -> None:
        while time.monotonic() - t0 < 1.0:
            seen.append(observer.status)
            time.sleep(0.05)

    watcher = threading.Thread(target=watch)
    watcher.start()
    result = attack(intruder_config(bridge.locators[0], tls), keys)
    watcher.join()
    after = observer.fresh()
    assert result["link"] and not result["matching"]  # a link, but nobody to send commands to
    assert bridge.board.kinds_since(t0) <= {ZERO} and after.received == before.received
    assert not after.groundstation_alive  # its token on alive/groundstation was dropped too
    assert any(s is not None and s.links[1] == 2 for s in seen)  # the observer and the intruding dashboard


def test_the_station_certificate_without_the_command_secret_is_refused_and_counted(rig, lab_pki):
    """A session with the ground station's certificate (past the ACL) but not the blimp's secret, or replaying an
    old signed stream: each command refused by the bridge itself, by reason, in the status."""
    bridge, observer = rig
    keys = blimp_keys(lab_pki.link, "01")
    before = observer.fresh()
    t0 = time.monotonic()
    s = open_session(connect=bridge.locators, link=lab_pki.link, role=GROUNDSTATION, blimps=["01"])
    try:
        tok = s.liveliness().declare_token(keys.alive_groundstation)
        pub = s.declare_publisher(keys.cmd)
        assert wait_matching(pub, 5.0)
        nonce = observer.fresh().session_nonce
        guess = CommandAuth(os.urandom(32), "01")
        for seq in range(1, 21):
            pub.put(encode_command(seq, *W, epoch=7, nonce=nonce))  # no MAC
            pub.put(encode_command(seq, *W, epoch=7, nonce=nonce, auth=guess))  # a MAC under a guessed secret
            time.sleep(0.01)
        time.sleep(0.3)
        tok.undeclare()
    finally:
        s.close()
    after = observer.fresh()
    assert bridge.board.kinds_since(t0) <= {ZERO}
    assert after.rejected_by(RejectReason.BAD_MAC) - before.rejected_by(RejectReason.BAD_MAC) == 40
    assert after.accepted == before.accepted
    assert "bad or missing MAC" in bridge.log()


def test_the_station_flies_the_dashboard_estops_and_a_recording_does_not_fly_after_a_restart(rig, lab_pki, tmp_path):
    bridge, observer = rig
    keys = blimp_keys(lab_pki.link, "01")
    recording = tmp_path / "stream.hex"
    gs = subprocess.Popen([sys.executable, str(STANDIN), "--connect", json.dumps(bridge.locators),
                           "--link", str(lab_pki.overlay), "--wrench", *map(str, W), "--record", str(recording)],
                          cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert gs.stdout.readline().startswith("READY")
        assert bridge.board.wait_packet(packet_for(W), 5.0)  # the station's certificate and secret fly
        flying = observer.fresh()
        assert flying.state == BridgeState.ACTIVE and flying.links[0] >= 1 and not flying.insecure
        # the dashboard's e-stop (its own certificate, unauthenticated payload): obeyed at once, latched
        observer.session.put(keys.estop, encode_estop(source=2))
        assert bridge.board.wait_packet(ZERO, 1.0)
        time.sleep(0.1)
        s = observer.fresh()
        assert s.state == BridgeState.ESTOP and s.estop_latched and s.rejected_by(RejectReason.ESTOP) > 0
    finally:
        gs.terminate()
        gs.wait(10)
    time.sleep(0.3)
    def replay() -> None:
        done = subprocess.run([sys.executable, str(STANDIN), "--connect", json.dumps(bridge.locators),
                               "--link", str(lab_pki.overlay), "--replay", str(recording)],
                              cwd=REPO, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and "READY" in done.stdout, done.stdout + done.stderr

    # the same bridge session: the recorded epoch's seqs are all old
    before = observer.fresh()
    t0 = time.monotonic()
    replay()
    after = observer.fresh()
    assert bridge.board.kinds_since(t0) <= {ZERO} and after.accepted == before.accepted
    assert after.rejected_by(RejectReason.STALE) > before.rejected_by(RejectReason.STALE)
    # a restarted bridge (a new session nonce): the whole recording is refused as being for another session
    stats = bridge.stop()
    assert stats["accepted"] > 10
    n = len(recording.read_text().split())
    observer.close()
    bridge.start()
    new_observer = Observer(lab_pki, bridge.locators)
    try:
        first = new_observer.fresh(5.0)
        assert first.session_nonce != flying.session_nonce
        t0 = time.monotonic()
        replay()
        last = new_observer.fresh()
        assert bridge.board.kinds_since(t0) <= {ZERO} and last.accepted == 0
        assert last.rejected_by(RejectReason.BAD_NONCE) == n and last.rejected_auth == n
        assert "is not this session's" in bridge.log()
    finally:
        new_observer.close()
        observer.session = open_session(connect=bridge.locators, link=lab_pki.link, role=DASHBOARD, blimps=["01"])  # for the fixture
        observer.sub = observer.session.declare_subscriber(keys.status, observer._on)


# ----------------------------------------------------------------- issue 17: insiders who see signed commands in clear
@pytest.fixture
def fresh(tmp_path, lab_pki):
    """A bridge process of its own (no e-stop latched, no epoch taken) and a dashboard reading its status."""
    bridge = SecuredBridge(tmp_path, lab_pki, "--set", "bridge.max_command_rate_hz=200")
    observer = Observer(lab_pki, bridge.locators)
    try:
        observer.fresh(5.0)
        yield bridge, observer
    finally:
        observer.close()
        bridge.close()


def standin(bridge: SecuredBridge, pki, *extra: str) -> list[str]:
    """A stand-in station with the lab's keys (or, with --replay, an insider playing payloads it saw)."""
    return [sys.executable, str(STANDIN), "--connect", json.dumps(bridge.locators), "--link", str(pki.overlay), *extra]


def run_standin(bridge: SecuredBridge, pki, *extra: str) -> None:
    done = subprocess.run(standin(bridge, pki, *extra), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "READY" in done.stdout, done.stdout + done.stderr


def flying_station(bridge: SecuredBridge, pki, wrench=W) -> subprocess.Popen:
    gs = subprocess.Popen(standin(bridge, pki, "--wrench", *map(str, wrench)), cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert gs.stdout is not None and gs.stdout.readline().startswith("READY")
    assert bridge.board.wait_packet(packet_for(wrench), 5.0)
    return gs


def test_attack_1_a_stream_refused_as_busy_never_flies_later(fresh, lab_pki, tmp_path):
    """A second station's signed stream, refused as epoch_busy while the first flies and recorded by an insider,
    replayed once the first station has been silent for longer than command_timeout_s: its epoch was burnt when
    first seen, so every command is refused (epoch_reused) and no fan moves."""
    bridge, observer = fresh
    w2, recording = (0.0, 0.02, -0.03, 0.0), tmp_path / "busy.hex"
    t_start = time.monotonic()
    first = flying_station(bridge, lab_pki)
    try:
        before = observer.fresh()
        run_standin(bridge, lab_pki, "--wrench", *map(str, w2), "--record", str(recording), "--duration", "0.5")
        n = len(recording.read_text().split())
        busy = observer.fresh()
        assert n >= 20 and busy.rejected_by(RejectReason.EPOCH_BUSY) - before.rejected_by(RejectReason.EPOCH_BUSY) == n
    finally:
        first.terminate()
        first.wait(10)
    time.sleep(0.5)  # the flying station is gone: silent for longer than command_timeout_s (0.25 s)
    quiet = observer.fresh()
    t0 = time.monotonic()
    run_standin(bridge, lab_pki, "--replay", str(recording))
    after = observer.fresh()
    assert bridge.board.kinds_since(t0) <= {ZERO} and packet_for(w2) not in bridge.board.kinds_since(t_start)  # it never flew
    assert after.accepted == quiet.accepted
    assert after.rejected_by(RejectReason.EPOCH_REUSED) - quiet.rejected_by(RejectReason.EPOCH_REUSED) == n
    assert "was seen earlier in this session" in bridge.log()


def test_attack_2_a_held_back_tail_released_later_is_refused_as_delayed(fresh, lab_pki, tmp_path):
    """A relaying router holds back the tail of a flight (the station made the commands, the bridge never got them)
    and releases it later, in order, with newer seqs of the same epoch: each arrives far later than the epoch's
    fastest command did, and is refused as delayed; no fan moves."""
    bridge, observer = fresh
    tail = tmp_path / "tail.hex"
    run_standin(bridge, lab_pki, "--wrench", *map(str, W), "--hold-after", "0.8", "--withhold", str(tail),
                "--duration", "1.4")
    n = len(tail.read_text().split())
    quiet = observer.fresh()
    assert n >= 20 and quiet.accepted >= 40 and bridge.board.last_bytes() == ZERO  # it flew, then the watchdog cut it
    t0 = time.monotonic()
    run_standin(bridge, lab_pki, "--replay", str(tail))
    after = observer.fresh()
    assert bridge.board.kinds_since(t0) <= {ZERO} and after.accepted == quiet.accepted
    assert after.rejected_by(RejectReason.DELAYED) - quiet.rejected_by(RejectReason.DELAYED) == n
    assert "held back on the way" in bridge.log()


def test_attack_4_a_flood_with_a_copied_station_certificate_does_not_crowd_out_the_station(fresh, lab_pki):
    """Junk commands from the station's certificate (no secret) at 3000 a second beside the station's 100 Hz: the
    junk over the cap (200 a second here) is dropped unread, the rest refused by its MAC outside the motor lock;
    the station's stream is not capped, the fans never stop and no timeout trips."""
    from tools.bench_bridge_flood import flood_cmd

    bridge, observer = fresh
    station = flying_station(bridge, lab_pki)
    try:
        before = observer.fresh()
        flooder = subprocess.Popen(flood_cmd(bridge.locators, lab_pki.overlay, "junk", 2.0, nonce=before.session_nonce,
                                             rate=3000.0), cwd=REPO, stdout=subprocess.PIPE, text=True)
        out, _ = flooder.communicate(timeout=60)
        assert flooder.returncode == 0 and "READY" in out, out
        sent = json.loads(next(x for x in out.splitlines() if x.startswith("FLOOD")).split(" ", 1)[1])["sent"]
        t_end = time.monotonic()
        after = observer.fresh()
    finally:
        station.terminate()
        station.wait(10)
    assert sent >= 1000
    rate_limited = after.rejected_by(RejectReason.RATE_LIMITED) - before.rejected_by(RejectReason.RATE_LIMITED)
    bad_mac = after.rejected_by(RejectReason.BAD_MAC) - before.rejected_by(RejectReason.BAD_MAC)
    assert rate_limited > 0 and bad_mac > 0 and rate_limited + bad_mac <= sent
    assert bad_mac <= 200 * 2.5 + 20  # the cap and its burst: the rest were never read
    assert after.trips == before.trips and after.state == BridgeState.ACTIVE
    window_s = (after.t_pub_ns - before.t_pub_ns) * 1e-9
    assert after.accepted - before.accepted >= 0.9 * 100 * window_s  # the station's commands kept flying
    # from the status before the flood (the bridge's CLOCK_MONOTONIC is this process's) to its end
    during = {p for ts, p in bridge.board.bytes_since(before.t_pub_ns * 1e-9) if ts <= t_end}
    assert during == {packet_for(W)}  # the fans never stopped


def test_the_bridge_refuses_to_start_with_an_expired_certificate_or_on_plain_tcp(tmp_path, lab_pki):
    from groundstation.security.pki import LabPki

    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    ca_key, ca = pki._load_ca()
    now = dt.datetime.now(dt.UTC)
    key, cert = make_leaf("bridge-01", ca_key, ca, not_before=now - dt.timedelta(days=30), not_after=now - dt.timedelta(days=1))
    pki.path("bridge-01", ".pem").write_bytes(_cert_pem(cert))
    pki.path("bridge-01", ".key").unlink()
    pki.path("bridge-01", ".key").write_bytes(_key_pem(key))
    pki.path("bridge-01", ".key").chmod(0o600)
    base = [sys.executable, "-m", "firmware_bridge.main", "--motor-port", str(tmp_path / "none"), "--no-imu"]
    expired = subprocess.run([*base, "--config", str(pki.overlay), "--listen", "tls/127.0.0.1:0"], capture_output=True,
                             text=True, timeout=60)
    assert expired.returncode == 2
    assert "refusing to start" in expired.stderr and "certificate has expired" in expired.stderr
    assert "groundstation pki renew bridge-01" in expired.stderr
    plain = subprocess.run([*base, "--listen", "tcp/127.0.0.1:0"], capture_output=True, text=True, timeout=60)
    assert plain.returncode == 2 and "set link.security: insecure explicitly" in plain.stderr
    nokeys = subprocess.run([*base, "--listen", "tls/127.0.0.1:0"], capture_output=True, text=True, timeout=60)
    assert nokeys.returncode == 2 and "groundstation pki init" in nokeys.stderr


def test_an_insecure_bridge_warns_at_start_and_flags_its_status(tmp_path):
    g = Gondola(SystemConfig(), realism="ideal", link_dir=tmp_path / "dev")
    g.start()
    proc = subprocess.Popen([sys.executable, "-m", "firmware_bridge.main", "--motor-port", g.motor_path, "--no-imu",
                             "--listen", "tcp/127.0.0.1:0", "--set", "link.security=insecure", "--stats-on-exit"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("READY")
        proc.terminate()
        out, err = proc.communicate(timeout=15)
        stats = json.loads(next(x for x in out.splitlines() if x.startswith("STATS")).split(" ", 1)[1])
        assert stats["insecure"] is True
        assert "link.security is insecure" in err and "any peer on the network can fly this blimp" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        g.close()
