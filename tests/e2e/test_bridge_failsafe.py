"""The bridge in process (its own Zenoh session, no sockets) against the emulated gondola on real ptys:
command checks by reason, failsafe timings, e-stop latch, serial replug, IMU stream and an IMU that falls silent."""

from __future__ import annotations

import itertools
import math
import time

import pytest
from recording_gondola import RecordingGondola, poll

from firmware_bridge.bridge import Bridge
from firmware_bridge.config import load_bridge_config
from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder
from firmware_bridge.shared.wire import (
    BridgeState,
    RejectReason,
    decode_imu,
    decode_status,
    encode_command,
    encode_estop,
)
from groundstation.emulator.bno055 import ImuTruth
from groundstation.rotations import euler_to_quat

pytestmark = pytest.mark.e2e  # real ptys and Zenoh sessions: not a unit test

ZERO = (0, 0, 0, 0, 0, 0)


class Rig(RecordingGondola):
    """The emulated gondola (its packets kept) and an insecure bridge on its ptys."""

    def __init__(self, tmp_path, bridge_overrides=None, truth=None) -> None:
        super().__init__(tmp_path / "dev", truth=truth, imu_reset_time_s=0.02)
        # insecure: these tests are about the failsafe; the secured command path is tested in test_bridge_security.py
        # epoch_hold_s 0: these tests hand the bridge an armed first command (the hold: tests/unit/test_command_gate.py)
        overrides = {"bridge": {"imu_enabled": False, "imu_reset_gpio": None, "epoch_hold_s": 0.0,
                                **(bridge_overrides or {})},
                     "link": {"security": "insecure"}}
        self.bridge = Bridge(load_bridge_config([], overrides), motor_port=self.gondola.motor_path,
                             imu_port=self.gondola.imu_path, listen=[], connect=[])

    wait_for = staticmethod(poll)
    packets_since = RecordingGondola.since

    def fly(self, seq: int, wrench) -> None:
        """Hand the bridge command `seq` for `wrench` and see its packet reach the board."""
        self.bridge.handle_command(encode_command(seq, *wrench))
        assert self.wait_for(lambda: self.last_packet() == expected_packet(wrench))


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    try:
        r.bridge.start()
        yield r
    finally:
        r.bridge.close()
        r.gondola.close()


def gs_token(rig: Rig):
    tok = rig.bridge.session.liveliness().declare_token(rig.bridge.keys.alive_groundstation)
    assert rig.wait_for(lambda: rig.bridge.gs_alive)
    return tok


def flying(rig: Rig, wrench):
    """The station's token declared and command 1 for `wrench` on the board; the token, to undeclare."""
    tok = gs_token(rig)
    rig.fly(1, wrench)
    return tok


def expected_packet(wrench):
    m, e = Mixer(), PacketEncoder()
    return e.packet(m.duties(wrench))


def test_each_rejection_reason_is_counted(rig):
    b = rig.bridge
    w = (0.01, 0.0, -0.02, 0.0)
    assert b.handle_command(encode_command(1, *w)) is RejectReason.NO_GROUNDSTATION
    tok = gs_token(rig)
    assert b.handle_command(encode_command(2, *w)) is None
    assert rig.wait_for(lambda: rig.last_packet() == expected_packet(w))
    assert b.handle_command(encode_command(2, *w)) is RejectReason.STALE
    assert b.handle_command(encode_command(1, *w)) is RejectReason.STALE
    assert b.handle_command(encode_command(3, math.nan, 0, 0, 0, allow_non_finite=True)) is RejectReason.NOT_FINITE
    assert b.handle_command(encode_command(4, 0, 0, -0.6, 0)) is RejectReason.OVER_LIMIT
    assert b.handle_command(encode_command(5, 0, 0, 0, 0.02)) is RejectReason.OVER_LIMIT
    assert b.handle_command(b"\x01\x02\x03") is RejectReason.MALFORMED
    # rejected commands never changed what the fans do
    time.sleep(0.05)
    assert rig.last_packet() == expected_packet(w)
    assert b.handle_command(encode_command(6, *w, armed=False)) is RejectReason.DISARMED
    assert rig.wait_for(lambda: rig.last_packet().throttles == ZERO, 0.1)
    assert b.state == BridgeState.DISARMED
    assert b.handle_command(encode_command(7, *w)) is None
    # a new ground-station epoch restarts the sequence
    assert b.handle_command(encode_command(1, *w, epoch=99)) is None
    s = b.snapshot()
    assert s.epoch_changes == 1
    assert s.rejected_by(RejectReason.STALE) == 2 and s.rejected_by(RejectReason.NOT_FINITE) == 1
    assert s.rejected_by(RejectReason.OVER_LIMIT) == 2 and s.rejected_by(RejectReason.MALFORMED) == 1
    assert s.rejected_by(RejectReason.DISARMED) == 1 and s.rejected_by(RejectReason.NO_GROUNDSTATION) == 1
    assert s.received == 11 and s.accepted == 3
    assert s.trips == (0, 0, 1, 0)
    tok.undeclare()


def test_commands_over_zenoh_and_the_estop_latch(rig):
    b = rig.bridge
    tok = gs_token(rig)
    pub = b.session.declare_publisher(b.keys.cmd)
    w = (0.0, 0.02, -0.03, 2e-4)
    pub.put(encode_command(1, *w))
    assert rig.wait_for(lambda: rig.last_packet() == expected_packet(w))
    t = time.monotonic()
    b.session.put(b.keys.estop, encode_estop())
    assert rig.wait_for(lambda: rig.last_packet().throttles == ZERO, 0.1)
    assert rig.packets_since(t)[0][0] - t < 0.05
    pub.put(encode_command(2, *w))
    time.sleep(0.05)
    assert rig.last_packet().throttles == ZERO and b.state == BridgeState.ESTOP
    b.session.put(b.keys.estop, b"garbage also stops")  # any sample on the e-stop key
    # (each key has its own callback thread: wait for the e-stop before sending the reset)
    assert rig.wait_for(lambda: b.snapshot().estops == 2)
    pub.put(encode_command(3, *w, armed=False))  # the reset: a disarmed command
    assert rig.wait_for(lambda: not b.estop_latched)
    assert b.state == BridgeState.DISARMED
    pub.put(encode_command(4, *w))
    assert rig.wait_for(lambda: rig.last_packet() == expected_packet(w))
    s = b.snapshot()
    assert s.estops == 2 and s.rejected_by(RejectReason.ESTOP) == 1 and s.trips[3] == 1
    tok.undeclare()


def test_watchdog_zeros_within_the_timeout_and_keeps_sending_zeros(rig):
    b = rig.bridge
    w = (0.01, 0.01, -0.01, 0.0)
    tok = flying(rig, w)
    t_cmd = rig.packets_since(0)[-1][0]
    assert rig.wait_for(lambda: rig.last_packet().throttles == ZERO, 1.0)
    first_zero = next(ts for ts, p in rig.packets_since(t_cmd) if p.throttles == ZERO)
    dt = first_zero - t_cmd
    # spec: 250 ms (the watchdog fires at 245 ms; measured 245-250 ms on an idle machine). The upper bound is
    # generous for a loaded 2-core VM where the bridge, the emulated board and this test share one GIL.
    assert 0.2 <= dt <= 0.5, dt
    time.sleep(0.3)
    zeros = [p for ts, p in rig.packets_since(first_zero + 0.01) if p.throttles == ZERO]
    assert len(zeros) >= 8  # re-sent at 50 Hz
    assert b.state == BridgeState.TIMEOUT and b.snapshot().trips[0] == 1
    # valid commands resume
    rig.fly(2, w)
    tok.undeclare()


def test_groundstation_token_loss_zeros_at_once(rig):
    b = rig.bridge
    w = (0.0, 0.0, -0.05, 0.0)
    tok = flying(rig, w)
    t = time.monotonic()
    tok.undeclare()
    assert rig.wait_for(lambda: rig.last_packet().throttles == ZERO, 0.2)
    assert rig.packets_since(t)[0][0] - t < 0.05
    assert b.state == BridgeState.GROUNDSTATION_LOST and b.snapshot().trips[1] == 1
    assert b.handle_command(encode_command(2, *w)) is RejectReason.NO_GROUNDSTATION


def test_saturated_command_keeps_its_direction(rig):
    b = rig.bridge
    tok = gs_token(rig)
    w = (0.2, -0.1, -0.3, 0.004)
    assert b.handle_command(encode_command(1, *w)) is None
    assert rig.wait_for(lambda: rig.last_packet() is not None and rig.last_packet().throttles != ZERO)
    got = rig.gondola.wrench()
    norm = math.sqrt(sum(c * c for c in w)) * math.sqrt(sum(c * c for c in got))
    assert sum(a * c for a, c in zip(w, got)) / norm > 0.999
    assert b.snapshot().saturation_scale < 0.3
    tok.undeclare()


def test_resend_rate_and_status(rig):
    b = rig.bridge
    tok = gs_token(rig)
    statuses = []
    sub = b.session.declare_subscriber(b.keys.status, lambda s: statuses.append(decode_status(s.payload.to_bytes())))
    b.handle_command(encode_command(1, 0.01, 0, 0, 0))
    t = time.monotonic()
    deadline = t + 0.2
    seq = 1
    while time.monotonic() < t + 1.0:  # keep it alive with commands at 4 Hz: resends fill in at 50 Hz
        if time.monotonic() > deadline:
            seq += 1
            b.handle_command(encode_command(seq, 0.01, 0, 0, 0))
            deadline += 0.2
        time.sleep(0.005)
    n = len(rig.packets_since(t))
    assert 35 <= n <= 75, n
    assert 3 <= len(statuses) <= 8
    last = statuses[-1]
    assert last.state == BridgeState.ACTIVE and last.motor_open and last.groundstation_alive
    assert last.last_cmd_seq >= 4 and last.last_cmd_age_s is not None and last.last_cmd_age_s < 0.25
    assert last.last_cmd_latency_us < 50_000
    sub.undeclare()
    tok.undeclare()


def test_commands_faster_than_the_resend_rate_are_not_resent_and_the_board_is_never_left_a_period(rig):
    """At 100 Hz each command is a fresh packet within the re-send period (50 Hz): re-sending the last one as well
    would be 50 redundant packets a second, on the Pi's UART and on the board. The board must still never go a
    re-send period without one (an e2e bound: 3 periods, for a preempted thread on a shared machine)."""
    b = rig.bridge
    tok = gs_token(rig)
    rig.fly(1, (0.01, 0.0, 0.0, 0.0))
    t = time.monotonic()
    seq, next_t = 1, t
    while time.monotonic() < t + 1.0:  # 100 commands in a second
        now = time.monotonic()
        if now >= next_t:
            seq += 1
            b.handle_command(encode_command(seq, 0.01 + 1e-4 * seq, 0, 0, 0))
            next_t += 0.01
        time.sleep(max(0.0, next_t - time.monotonic()))
    commands = seq - 1
    times = [ts for ts, _ in rig.packets_since(t)]
    assert commands >= 95, commands
    assert commands <= len(times) <= commands + 5, (len(times), commands)  # re-sending as well: ~150
    # and without commands, re-sends at 50 Hz again
    t_quiet = time.monotonic()
    time.sleep(0.2)
    quiet = [ts for ts, _ in rig.packets_since(t_quiet)]
    assert 5 <= len(quiet) <= 13, len(quiet)
    written = [*times, *quiet]
    longest = max(later - earlier for earlier, later in itertools.pairwise(written))
    assert longest < 3 * b.resend_period_s, longest
    tok.undeclare()


def test_motor_line_replug_is_survived(rig):
    b = rig.bridge
    w = (0.0, 0.0, -0.02, 0.0)
    tok = flying(rig, w)
    rig.gondola.replug_motor()
    n_before = len(rig.packets)
    seq = 1
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and (b.snapshot().serial_reopens < 1 or len(rig.packets) <= n_before + 3):
        seq += 1
        b.handle_command(encode_command(seq, *w))
        time.sleep(0.05)
    s = b.snapshot()
    assert s.serial_errors >= 1 and s.serial_reopens >= 1 and s.motor_open
    assert rig.last_packet() == expected_packet(w)
    tok.undeclare()


def test_imu_stream_and_an_imu_that_falls_silent(tmp_path):
    q = euler_to_quat(0.1, -0.05, 1.0)
    truth = ImuTruth(tuple(q), (0.05, -0.1, 0.2), (0.0, 0.3, 0.0))
    r = Rig(tmp_path, {"imu_enabled": True, "imu_retry_s": 0.2, "imu_max_failures": 3,
                            "imu_boot_timeout_s": 1.0}, truth=lambda t: truth)
    try:
        r.bridge.start()
        samples = []
        sub = r.bridge.session.declare_subscriber(r.bridge.keys.imu, lambda s: samples.append(decode_imu(s.payload.to_bytes())))
        assert r.wait_for(lambda: len(samples) >= 60, 6.0)
        t0, n0 = time.monotonic(), len(samples)
        time.sleep(0.5)
        rate = (len(samples) - n0) / (time.monotonic() - t0)
        assert 50 <= rate <= 115, rate  # 100 Hz nominal; generous for a loaded VM
        p = samples[-1]
        assert p.gyro == pytest.approx(truth.omega_b, abs=0.01)
        assert p.accel == pytest.approx(truth.accel_b, abs=0.02)
        assert abs(abs(sum(a * b for a, b in zip(p.quat, q))) - 1) < 1e-4
        assert p.t_read_ns <= p.t_pub_ns and p.quat_valid
        seqs = [s.seq for s in samples]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert samples[0].reinitialised and not samples[-1].reinitialised
        # the chip stops answering for 1 s: errors counted, re-initialised, stream resumes
        now = r.gondola.now()
        r.gondola.set_imu_silent([(now, now + 1.0)])
        n_silent = len(samples)
        assert r.wait_for(lambda: r.bridge.snapshot().imu_errors >= 3, 3.0)
        assert not r.bridge.snapshot().imu_ok
        assert r.wait_for(lambda: r.bridge.snapshot().imu_reinits >= 1, 4.0)
        assert r.wait_for(lambda: len(samples) >= n_silent + 20, 2.0)
        resumed = [s for s in samples[n_silent:] if s.reinitialised]
        assert len(resumed) == 1
        gap = [b.t_read_ns - a.t_read_ns for a, b in zip(samples[n_silent - 1:], samples[n_silent:])]
        assert max(gap) > 0.9e9  # the stream paused for the silence, then resumed
        assert r.bridge.snapshot().imu_ok
        sub.undeclare()
    finally:
        r.bridge.close()
        r.gondola.close()


def test_a_deliberate_stop_is_kept_and_said_apart_from_a_timeout(rig, caplog):
    """The station's disarmed command says why (landed): the bridge keeps it in its status and logs it as a stop on
    purpose; a later silence while flying is a timeout trip, with no stop reason of its own."""
    import logging

    from firmware_bridge.shared.wire import StopReason

    b = rig.bridge
    w = (0.01, 0.0, -0.02, 0.0)
    tok = gs_token(rig)
    with caplog.at_level(logging.INFO, logger="firmware_bridge.bridge"):
        assert b.handle_command(encode_command(1, *w)) is None
        assert b.handle_command(encode_command(2, *w, armed=False, stop=StopReason.LANDED)) is RejectReason.DISARMED
    assert rig.wait_for(lambda: rig.last_packet().throttles == ZERO, 0.1)
    s = b.snapshot()
    assert s.state == BridgeState.DISARMED and s.stop_reason == StopReason.LANDED and s.trips == (0, 0, 1, 0)
    assert "fans stopped on purpose by the station: landed" in caplog.text
    assert b.handle_command(encode_command(3, *w)) is None  # flying again: no stop to report; then silence
    assert b.snapshot().stop_reason == StopReason.NONE
    assert rig.wait_for(lambda: b.snapshot().state == BridgeState.TIMEOUT, 2.0)
    assert b.snapshot().trips == (1, 0, 1, 0) and b.snapshot().stop_reason == StopReason.NONE
    tok.undeclare()
