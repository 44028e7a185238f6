"""End to end, with real processes: a `firmware-bridge` process on the emulated gondola's ptys, stand-in
ground-station processes over Zenoh on 127.0.0.1, SIGKILL / SIGSTOP of the ground station, random bytes on the
motor line, SIGTERM of the bridge. The link is the secured one (mutual TLS with a test lab PKI, signed commands), as
in a flight; the intruders are in test_bridge_intruders.py."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest
from netlab import Lines
from recording_gondola import ZERO_BYTES as ZERO
from recording_gondola import RecordingGondola
from recording_gondola import packet_bytes as packet_for

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.motor_packet import PacketError, decode
from firmware_bridge.shared.security import GROUNDSTATION
from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.wire import BridgeState, decode_imu, decode_status
from groundstation.config import SystemConfig
from groundstation.emulator.gondola import Gondola

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[2]
STANDIN = REPO / "tests" / "support" / "gs_standin.py"


class Lab:
    def __init__(self, tmp: Path, pki) -> None:
        self.pki = pki
        self.board = RecordingGondola(tmp / "dev", imu_reset_time_s=0.05)
        self.bridge = subprocess.Popen(self.bridge_command(), cwd=self.bridge_cwd, env=self.bridge_env, stdout=subprocess.PIPE,
                                       text=True)
        self.bridge_out = Lines(self.bridge)
        self.locators = json.loads(self.bridge_out.wait_for("LOCATORS", 15).split(" ", 1)[1])
        self.bridge_out.wait_for("READY", 10)
        self.keys = blimp_keys(pki.link, "01")
        self.session = open_session(connect=self.locators, link=pki.link, role=GROUNDSTATION, blimps=["01"])
        self.status = None
        self.imu: list = []
        self.subs = [
            self.session.declare_subscriber(self.keys.status, self._on_status),
            self.session.declare_subscriber(self.keys.imu, lambda s: self.imu.append(decode_imu(s.payload.to_bytes()))),
        ]
        self.standins: list[subprocess.Popen] = []

    bridge_cwd = REPO
    bridge_env: dict[str, str] | None = None  # None: this process's environment

    def bridge_command(self) -> list[str]:
        """The bridge process (tests/e2e/test_pi_install.py runs the one installed in a Pi venv instead)."""
        return [sys.executable, "-m", "firmware_bridge.main", "--config", str(self.pki.overlay), "--motor-port",
                self.board.gondola.motor_path, "--imu-port", self.board.gondola.imu_path, "--listen", "tls/127.0.0.1:0", "--print-locators",
                "--stats-on-exit", "--set", "bridge.imu_reset_gpio=null", "--log-level", "WARNING"]

    def _on_status(self, sample) -> None:
        self.status = decode_status(sample.payload.to_bytes())

    def groundstation(self, wrench, *extra: str) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, str(STANDIN), "--connect", json.dumps(self.locators),
             "--link", str(self.pki.overlay), "--wrench", *map(str, wrench), *extra],
            cwd=REPO, stdout=subprocess.PIPE, text=True,
        )
        self.standins.append(p)
        Lines(p).wait_for("READY", 15)
        return p

    def close(self) -> None:
        for p in self.standins:
            if p.poll() is None:
                p.kill()
            p.wait(5)
        try:
            self.session.close()
        finally:
            if self.bridge.poll() is None:
                self.bridge.terminate()
                try:
                    self.bridge.wait(10)
                except subprocess.TimeoutExpired:
                    self.bridge.kill()
                    self.bridge.wait(5)
            self.board.close()


@pytest.fixture(scope="module")
def lab(tmp_path_factory, lab_pki):
    with closing(Lab(tmp_path_factory.mktemp("lab"), lab_pki)) as lab:
        yield lab


def test_sigkill_of_the_groundstation_zeros_the_fans_and_a_new_one_flies(lab):
    w = (0.01, -0.005, -0.02, 1e-4)
    gs = lab.groundstation(w)
    assert lab.board.wait_packet(packet_for(w), 3.0)
    time.sleep(0.2)
    t_kill = time.monotonic()
    gs.send_signal(signal.SIGKILL)
    gs.wait(5)
    assert lab.board.wait_packet(ZERO, 1.0)
    first_zero = next(t for t, p in lab.board.bytes_since(t_kill) if p == ZERO)
    assert first_zero - t_kill <= 0.3, first_zero - t_kill
    assert lab.board.gondola.wrench() == (0.0, 0.0, 0.0, 0.0)
    time.sleep(0.3)
    assert all(p == ZERO for _, p in lab.board.bytes_since(first_zero))  # zeros until valid commands resume
    # the bridge is still there: a new ground station (new epoch) flies again
    w2 = (0.0, 0.01, -0.03, 0.0)
    gs2 = lab.groundstation(w2)
    assert lab.board.wait_packet(packet_for(w2), 3.0)
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline and (lab.status is None or lab.status.state != BridgeState.ACTIVE):
        time.sleep(0.01)
    s = lab.status
    assert s.state == BridgeState.ACTIVE and s.trips[1] >= 1 and s.epoch_changes >= 1
    gs2.kill()
    gs2.wait(5)
    assert lab.board.wait_packet(ZERO, 1.0)
    # The killed station's epoch counts as commanding for command_timeout_s after its last command: a station whose
    # first command arrives sooner is refused as busy and its epoch burnt (docs/security.md section 4). The next
    # test's station must find the bridge free, as a restarted station (seconds, not 0.25 s) does.
    time.sleep(0.3)


def test_a_station_refused_as_busy_renews_its_epoch_while_disarmed_and_flies_once_the_bridge_is_free(lab):
    """A station that starts while another commands is refused by epoch (busy, then burnt: reused). Disarmed, it
    sees that in the bridge's status and takes a fresh epoch, so once the other one is gone it flies."""
    from firmware_bridge.shared.typed_config import to_plain, with_updates
    from groundstation.flight.link import GroundLink

    w = (0.01, -0.005, -0.02, 1e-4)
    gs = lab.groundstation(w)
    assert lab.board.wait_packet(packet_for(w), 3.0)
    config = with_updates(SystemConfig(), {"link": to_plain(lab.pki.link)})
    link = GroundLink(config, listen=[], connect=lab.locators).open()
    try:
        def send_for(seconds: float, wrench, armed: bool) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                link.poll(time.monotonic())
                link.send_command(wrench if armed else (0.0,) * 4, armed, time.monotonic())
                time.sleep(0.01)

        t_refused = time.monotonic()
        send_for(1.0, None, False)  # refused while the other one flies: its packets stay on the board
        first_epoch = link.epoch
        assert all(p == packet_for(w) for _, p in lab.board.bytes_since(t_refused))
        gs.kill()
        gs.wait(5)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and link.epoch == first_epoch:
            send_for(0.05, None, False)
        assert link.epoch != first_epoch and link.counters.epoch_renewals >= 1
        send_for(0.6, None, False)  # renewals stop once a disarmed command is taken (the epoch hold passes too)
        renewals = link.counters.epoch_renewals
        w2 = (0.0, 0.01, -0.03, 0.0)
        t_armed = time.monotonic()
        send_for(0.5, w2, True)
        assert any(p == packet_for(w2) for _, p in lab.board.bytes_since(t_armed))
        assert link.counters.epoch_renewals == renewals  # armed: never a new epoch
        send_for(0.1, None, False)
    finally:
        link.close()
    assert lab.board.wait_packet(ZERO, 1.0)
    time.sleep(0.3)  # as above: the next test's station finds the bridge free


def test_frozen_groundstation_hits_the_command_watchdog(lab):
    """SIGSTOP: no FIN, the token lives on until the lease (1 s); the 250 ms watchdog must act first."""
    w = (0.0, 0.0, -0.04, 0.0)
    gs = lab.groundstation(w)
    assert lab.board.wait_packet(packet_for(w), 3.0)
    trips_before = lab.status.trips[0] if lab.status else 0
    t_stop = time.monotonic()
    gs.send_signal(signal.SIGSTOP)
    try:
        assert lab.board.wait_packet(ZERO, 1.0)
        first_zero = next(t for t, p in lab.board.bytes_since(t_stop) if p == ZERO)
        # 245 ms after the last command on an idle machine; the bound is generous for a loaded VM but far below
        # the 1 s lease after which the token would vanish
        assert first_zero - t_stop <= 0.5, first_zero - t_stop
        time.sleep(0.3)
        assert lab.status.trips[0] == trips_before + 1
    finally:
        gs.send_signal(signal.SIGCONT)
        gs.kill()
        gs.wait(5)


def test_random_bytes_on_the_motor_line_never_command_a_new_wrench(lab):
    w = (0.005, 0.01, -0.015, -2e-4)
    gs = lab.groundstation(w)
    assert lab.board.wait_packet(packet_for(w), 3.0)
    rng = random.Random(20261212)
    fd = os.open(lab.board.gondola.motor_path, os.O_WRONLY | os.O_NOCTTY)
    bursts = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 1.5:
            burst = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 60)))
            os.write(fd, burst)  # one write: the tty layer keeps it whole between the bridge's packets
            bursts.append(burst)
            time.sleep(0.003)
    finally:
        os.close(fd)
    time.sleep(0.1)
    taken = {p for t, p in lab.board.bytes_since(t0)}
    spelled = set()
    for burst in bursts:  # packets a burst spells out on its own (the 2-bit checksum lets some through)
        for i in range(len(burst) - 8):
            try:
                decode(burst[i:i + 9])
                spelled.add(burst[i:i + 9])
            except PacketError:
                pass
    assert taken <= {packet_for(w), ZERO} | spelled
    assert lab.board.last_bytes() == packet_for(w)
    stats = lab.board.gondola.stats()
    assert stats["packets_bad"] + stats["skipped_bytes"] > 1000
    gs.kill()
    gs.wait(5)


def test_imu_stream_over_zenoh(lab):
    n0 = len(lab.imu)
    time.sleep(1.0)
    got = lab.imu[n0:]
    assert len(got) >= 40  # 100 Hz nominal; a loaded 2-core VM starves the emulated chip's thread
    last = got[-1]
    assert last.quat == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-3)  # the gondola's level blimp at rest
    assert last.gyro == pytest.approx((0.0, 0.0, 0.0), abs=2e-3)
    assert lab.status.imu_ok and lab.status.imu_samples > 50


def test_sigterm_stops_the_bridge_cleanly_with_zeros(lab):
    t = time.monotonic()
    lab.bridge.send_signal(signal.SIGTERM)
    assert lab.bridge.wait(10) == 0
    stats = json.loads(lab.bridge_out.wait_for("STATS", 5).split(" ", 1)[1])
    assert stats["accepted"] > 100 and stats["latency"]["n"] > 100
    assert lab.board.last_bytes() == ZERO
    assert time.monotonic() - t < 5


def test_bridge_that_connects_reconnects_after_the_listener_restarts(tmp_path, lab_pki):
    """Topology with the bridge as the connecting side: the ground station's listener goes away and comes back on
    the same port; the bridge reconnects by itself and applies the new ground station's commands."""
    from firmware_bridge.shared.security import read_command_secret
    from firmware_bridge.shared.wire import CommandAuth, encode_command, new_epoch

    packets: list[bytes] = []
    g = Gondola(SystemConfig(), realism="ideal", on_packet=lambda _t, p: packets.append(p.to_bytes()))
    g.start()
    link = lab_pki.link
    keys = blimp_keys(link, "01")
    auth = CommandAuth(read_command_secret(link, "01"), "01")
    gs = open_session(listen=["tls/127.0.0.1:0"], link=link, admin=True, role=GROUNDSTATION, blimps=["01"])
    bridge = None
    try:
        from firmware_bridge.shared.session import own_locators, wait_matching

        loc = own_locators(gs)
        bridge = subprocess.Popen(
            [sys.executable, "-m", "firmware_bridge.main", "--config", str(lab_pki.overlay), "--motor-port", g.motor_path,
             "--no-imu", "--connect", loc[0], "--listen", "tls/127.0.0.1:0", "--log-level", "WARNING"],
            cwd=REPO, stdout=subprocess.PIPE, text=True)
        Lines(bridge).wait_for("READY", 15)

        def fly(session, wrench, epoch) -> bool:
            nonce: list[int] = []
            sub = session.declare_subscriber(keys.status, lambda s: nonce.append(decode_status(s.payload.to_bytes()).session_nonce))
            tok = session.liveliness().declare_token(keys.alive_groundstation)
            pub = session.declare_publisher(keys.cmd)
            assert wait_matching(pub, 10.0)
            want = packet_for(wrench)
            deadline = time.monotonic() + 5
            seq = 0
            while time.monotonic() < deadline:
                if not nonce:
                    time.sleep(0.01)
                    continue
                seq += 1
                pub.put(encode_command(seq, *wrench, epoch=epoch, nonce=nonce[-1], auth=auth))
                if packets and packets[-1] == want:
                    tok.undeclare()
                    sub.undeclare()
                    return True
                time.sleep(0.01)
            return False

        assert fly(gs, (0.01, 0.0, -0.01, 0.0), new_epoch())
        gs.close()
        time.sleep(0.3)
        assert packets[-1] == ZERO  # the ground station went away: zeros
        gs = open_session(listen=loc, link=link, role=GROUNDSTATION, blimps=["01"])  # the same endpoint again
        assert fly(gs, (0.0, 0.01, -0.02, 0.0), new_epoch())
    finally:
        gs.close()
        if bridge is not None:
            bridge.terminate()
            assert bridge.wait(10) == 0
        g.close()
