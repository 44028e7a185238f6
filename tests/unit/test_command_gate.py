"""The bridge's command rules without ports, threads or Zenoh: `CommandGate` judged one sample at a time, with
arrival times given in milliseconds of a made-up bridge clock. Every `RejectReason` has a scenario here; the
bridge's own tests keep the timings, the replug, the IMU and the real process."""

from __future__ import annotations

import math
import struct

from firmware_bridge.command_gate import CommandGate, GateLimits, SampleRateCap
from firmware_bridge.shared.wire import CommandAuth, RejectReason, encode_command

SECRET = bytes(range(32))
AUTH = CommandAuth(SECRET, "01")
NONCE = 0x1122334455667788
W = (0.01, 0.0, -0.02, 0.0)
MS = 1_000_000
LIMITS = GateLimits(max_force_n=0.5, max_torque_nm=0.01, command_timeout_s=0.25, max_command_delay_s=0.1)
E1, E2 = 0x0E1, 0x0E2
T0_MS = 1000.0  # the station's clock at the tests' "0 ms" (sender times are unsigned; `opened` sends 100 ms before)


def secured() -> CommandGate:
    return CommandGate(LIMITS, auth=AUTH, session_nonce=NONCE)


def cmd(seq: int, sent_ms: float, *, epoch: int = E1, wrench=W, armed: bool = True, nonce: int = NONCE,
        auth: CommandAuth | None = AUTH, **kw) -> bytes:
    return encode_command(seq, *wrench, armed=armed, sender_time_ns=int((T0_MS + sent_ms) * MS), epoch=epoch, nonce=nonce,
                          auth=auth, **kw)


def at(gate: CommandGate, raw: bytes, rx_ms: float, gs: bool = True):
    return gate.decide(raw, int(rx_ms * MS), gs)


def opened(gate: CommandGate, sent_ms: float, rx_ms: float, *, epoch: int = E1, **kw) -> CommandGate:
    """Start `epoch` as the station does, with a disarmed command (seq 0) 100 ms (the delay bound) before the
    moment given: the epoch's armed commands fly from then on (its first 100 ms of arrivals only teach the offset)."""
    assert at(gate, cmd(0, sent_ms - 100.0, epoch=epoch, armed=False, **kw), rx_ms - 100.0).cut_fans
    return gate


def flying(epoch: int = E1) -> CommandGate:
    """A secured gate whose epoch flies: seq 1 sent at 0 ms arrived at 1000 ms (offset 1000 ms)."""
    g = opened(secured(), 0.0, 1000.0, epoch=epoch)
    assert at(g, cmd(1, 0.0, epoch=epoch), 1000.0).accepted
    return g


# --------------------------------------------------------------------------------------------- one per reason
def test_malformed_size_version_flags_and_reserved_bytes():
    """Size and version before the MAC; flags and reserved bytes after it (signed here, so only they are wrong)."""
    g = secured()
    good = cmd(1, 0.0)
    wrong_version = AUTH.sign(bytes([1]) + good[1:])
    unknown_flag = AUTH.sign(good[:1] + bytes([0x81]) + good[2:])
    reserved = AUTH.sign(good[:12] + struct.pack("<I", 1) + good[16:])
    for raw in (b"", b"\x02\x01", good + b"\x00", wrong_version, unknown_flag, reserved):
        assert at(g, raw, 1.0).reason is RejectReason.MALFORMED
    assert at(g, good[:1] + bytes([0x81]) + good[2:], 1.0).reason is RejectReason.BAD_MAC  # changed after signing
    assert g.epoch is None and at(opened(g, 0.0, 1.0), good, 1.0).accepted


def test_bad_mac_missing_foreign_or_tampered():
    g = secured()
    tampered = bytearray(cmd(1, 0.0))
    tampered[32] ^= 0x40  # fz changed after signing
    for raw in (cmd(1, 0.0, auth=None), cmd(1, 0.0, auth=CommandAuth(bytes(32), "01")),
                cmd(1, 0.0, auth=CommandAuth(SECRET, "02")), bytes(tampered)):
        assert at(g, raw, 1.0).reason is RejectReason.BAD_MAC
    assert g.epoch is None  # nothing unauthenticated takes an epoch


def test_bad_nonce_a_stream_for_another_bridge_session():
    g = secured()
    assert at(g, cmd(1, 0.0, nonce=NONCE ^ 1), 1.0).reason is RejectReason.BAD_NONCE
    assert at(g, cmd(1, 0.0, nonce=0), 1.0).reason is RejectReason.BAD_NONCE
    assert g.epoch is None


def test_stale_not_newer_than_the_newest_of_its_epoch():
    g = flying()
    assert at(g, cmd(1, 5.0), 1005.0).reason is RejectReason.STALE
    assert at(g, cmd(3, 20.0), 1020.0).accepted
    assert at(g, cmd(2, 10.0), 1021.0).reason is RejectReason.STALE


def test_delayed_past_the_learnt_offset_plus_the_allowed_delay():
    g = flying()  # offset 1000 ms (the station's clock is 1 s behind the bridge's, plus transit)
    assert at(g, cmd(2, 10.0), 1010.0 + 99.0).accepted  # 99 ms late: within 100 ms
    v = at(g, cmd(3, 20.0), 1020.0 + 101.0)
    assert v.reason is RejectReason.DELAYED and g.newest_seq == 2  # refused, and not remembered as the newest
    assert at(g, cmd(4, 30.0), 1030.0 - 2.0).accepted  # arrived faster: the offset shrinks to 998 ms
    assert at(g, cmd(5, 40.0), 1038.0 + 100.5).reason is RejectReason.DELAYED  # judged against the new offset
    assert g.offset_ns == (998 - T0_MS) * MS


def test_epoch_busy_and_every_authenticated_epoch_is_burnt_when_first_seen():
    """Issue 17 item 1: a stream refused as busy never flies later, even after the flying station falls silent."""
    g = flying(E1)
    assert at(g, cmd(1, 0.0, epoch=E2), 1100.0).reason is RejectReason.EPOCH_BUSY
    assert at(g, cmd(2, 10.0, epoch=E2), 1110.0).reason is RejectReason.EPOCH_BUSY  # still busy while E1 flies
    assert at(g, cmd(2, 150.0, epoch=E1), 1150.0).accepted
    # E1 falls silent for longer than command_timeout_s: E2's stream, replayed, is refused as burnt
    assert at(g, cmd(3, 500.0, epoch=E2), 1500.0).reason is RejectReason.EPOCH_REUSED
    assert g.epoch == E1 and g.epoch_changes == 0


def test_epoch_reused_an_earlier_stations_stream():
    g = flying(E1)
    opened(g, 100.0, 1400.0, epoch=E2)  # E1 silent for 300 ms: E2 (a restarted station) takes over
    assert at(g, cmd(1, 100.0, epoch=E2), 1400.0).accepted
    assert g.epoch == E2 and g.epoch_changes == 1
    assert at(g, cmd(100, 700.0, epoch=E1), 1700.0).reason is RejectReason.EPOCH_REUSED  # newer seq, valid MAC


def test_not_finite_and_over_limit():
    g = flying()
    assert at(g, cmd(2, 10.0, wrench=(math.nan, 0, 0, 0), allow_non_finite=True), 1010.0).reason is RejectReason.NOT_FINITE
    assert at(g, cmd(3, 20.0, wrench=(0, 0, math.inf, 0), allow_non_finite=True), 1020.0).reason is RejectReason.NOT_FINITE
    for i, wrench in enumerate([(0.51, 0, 0, 0), (0, -0.51, 0, 0), (0, 0, -0.6, 0), (0, 0, 0, 0.02)]):
        assert at(g, cmd(4 + i, 30.0 + i, wrench=wrench), 1030.0 + i).reason is RejectReason.OVER_LIMIT
    assert at(g, cmd(10, 40.0, wrench=(0.5, -0.5, 0.5, -0.01)), 1040.0).accepted  # the limits themselves fly


def test_disarmed_cuts_the_fans_and_releases_the_estop():
    g = flying()
    g.latch_estop()
    v = at(g, cmd(2, 10.0), 1010.0)
    assert v.reason is RejectReason.ESTOP and not v.cut_fans
    v = at(g, cmd(3, 20.0, armed=False), 1020.0)
    assert v.reason is RejectReason.DISARMED and v.cut_fans and v.estop_released and not g.estop_latched
    assert at(g, cmd(4, 30.0), 1030.0).accepted
    v = at(g, cmd(5, 40.0, armed=False), 1040.0)
    assert v.cut_fans and not v.estop_released


def test_estop_latched_and_an_unauthenticated_disarm_does_not_release_it():
    g = flying()
    g.latch_estop()
    assert at(g, cmd(2, 10.0, armed=False, auth=None), 1010.0).reason is RejectReason.BAD_MAC
    assert g.estop_latched
    assert at(g, cmd(3, 20.0), 1020.0).reason is RejectReason.ESTOP


def test_no_groundstation_token_and_the_setting_that_waives_it():
    g = flying()
    assert at(g, cmd(2, 10.0), 1010.0, gs=False).reason is RejectReason.NO_GROUNDSTATION
    lax = CommandGate(GateLimits(0.5, 0.01, 0.25, 0.1, require_groundstation=False), auth=None, session_nonce=1)
    assert at(opened(lax, 0.0, 1.0, auth=None, nonce=0), cmd(1, 0.0, auth=None, nonce=0), 1.0, gs=False).accepted


def test_shutting_down_refuses_everything_as_disarmed_without_cutting_twice():
    g = flying()
    g.stop()
    v = at(g, cmd(2, 10.0), 1010.0)
    assert v.reason is RejectReason.DISARMED and not v.cut_fans


def test_rate_limited_a_token_bucket_over_samples():
    """The cap in front of the gate (the bridge counts what it drops as RejectReason.RATE_LIMITED)."""
    cap = SampleRateCap(rate_hz=1000.0, burst=10)
    t = 5 * 10**9
    assert [cap.admit(t) for _ in range(12)] == [True] * 10 + [False] * 2  # a burst, then dropped
    assert not cap.admit(t + MS // 2) and cap.admit(t + MS)  # one more per millisecond
    admitted = sum(cap.admit(t + 2 * MS + i * 10_000) for i in range(20_000))  # 100 kHz for 0.2 s
    assert 200 <= admitted <= 211  # the rate plus at most the burst
    assert cap.admit(t + 10 * 10**9) and sum(cap.admit(t + 10 * 10**9) for _ in range(20)) == 9  # refilled to the burst


def test_looks_current_only_the_shape_of_the_flying_epochs_next_command():
    """What the bridge lets past its sample cap: no MAC is checked here (screen does that next)."""
    g = secured()
    assert not g.looks_current(cmd(1, 0.0))  # no epoch flies yet: a new epoch's first command meets the cap
    assert at(opened(g, 0.0, 1.0), cmd(1, 0.0), 1.0).accepted
    assert g.looks_current(cmd(2, 10.0)) and g.looks_current(cmd(2, 10.0, auth=None))  # shape only
    for raw in (cmd(1, 10.0), cmd(2, 10.0, epoch=E2), cmd(2, 10.0, nonce=NONCE + 1), cmd(2, 10.0)[:63], b"\x02" * 64,
                bytes([2]) + cmd(2, 10.0)[1:]):  # version 2: before the stop reason
        assert not g.looks_current(raw)
    insecure = opened(CommandGate(LIMITS, auth=None, session_nonce=NONCE), 0.0, 1.0, auth=None, nonce=0)
    assert at(insecure, cmd(1, 0.0, auth=None, nonce=0), 1.0).accepted and insecure.looks_current(cmd(2, 1.0, nonce=0))


# --------------------------------------------------------------------------------------------- the rules around them
def test_an_epochs_armed_commands_wait_out_the_delay_bound():
    """An epoch's first 100 ms of arrivals have nothing faster to be judged against: its armed commands teach the
    offset, take the sequence and hold the epoch, but fly only from 100 ms after the epoch's first arrival."""
    g = secured()
    v = at(g, cmd(1, 0.0), 1000.0)
    assert v.reason is RejectReason.DELAYED and v.settling and v.epoch_taken and not v.cut_fans
    assert at(g, cmd(1, 0.0), 1001.0).reason is RejectReason.STALE  # the sequence was taken
    assert at(g, cmd(1, 0.0, epoch=E2), 1050.0).reason is RejectReason.EPOCH_BUSY  # and the epoch is held
    assert at(g, cmd(2, 99.0), 1099.9).settling  # 99.9 ms after the epoch's first arrival
    v = at(g, cmd(3, 100.0), 1100.0)
    assert v.accepted and not v.settling
    assert at(g, cmd(4, 200.0), 1200.0 + 100.5).reason is RejectReason.DELAYED  # the bound itself, as before


def test_disarmed_commands_cut_the_fans_while_the_epoch_settles():
    """The station's normal start: disarmed commands from its first tick, so it arms past the hold at no cost."""
    g = secured()
    for i in range(10):
        v = at(g, cmd(i + 1, 10.0 * i, armed=False), 5.0 + 10.0 * i)
        assert v.reason is RejectReason.DISARMED and v.cut_fans and not v.settling
    assert at(g, cmd(11, 100.0), 105.0).accepted  # armed on the next tick: flies at once


def test_a_late_first_burst_of_an_epoch_is_not_applied():
    """Issue 19's measured gap (20 % loss over TCP): the station's first 15 commands, sent every 8.2 ms, arrive
    within a millisecond after a stall, the oldest 212 ms late and the newest 97 ms. Before the hold, the oldest set
    the offset and all 15 flew back to back. Now none flies; the live stream behind the backlog (2 ms transit)
    teaches the true offset, and the first command that flies 100 ms on is judged against it."""
    g = secured()
    sent = [8.2 * i for i in range(15)]  # 0 .. 114.8 ms
    for i, t in enumerate(sent):
        v = at(g, cmd(i + 1, t), 212.0 + i / 15)
        assert v.reason is RejectReason.DELAYED and v.settling
    seq = 16
    for t_sent in (120.0, 130.0, 140.0, 150.0, 160.0, 170.0, 180.0, 190.0, 200.0, 210.0):
        assert at(g, cmd(seq, t_sent), t_sent + 2.0).settling  # the live stream, still within the hold
        seq += 1
    assert g.offset_ns == 2 * MS - int(T0_MS * MS)
    assert at(g, cmd(seq, 220.0), 222.0 + 99.0).accepted  # 99 ms late against the live offset: within the bound
    assert at(g, cmd(seq + 1, 230.0), 232.0 + 101.0).reason is RejectReason.DELAYED


def test_what_the_hold_leaves_open_a_start_held_back_throughout():
    """What bounds the first commands of an epoch (docs/security.md section 4). Held back alone, the first arrives
    after the stream took the epoch: stale. A whole start held back by 2 s for longer than the hold (an insider
    delaying everything): nothing on the bridge tells it from a station whose clock is 2 s behind, so it flies
    after the hold; the first fresh command teaches the true offset, and nothing held back as long flies after it.
    Held back past a bridge restart, it carries another session's nonce."""
    alone = opened(secured(), 10.0, 15.0)
    assert at(alone, cmd(2, 10.0), 15.0).accepted and at(alone, cmd(3, 20.0), 25.0).accepted
    assert at(alone, cmd(1, 0.0), 2000.0).reason is RejectReason.STALE
    start = secured()
    assert at(start, cmd(1, 0.0), 2000.0).settling
    assert at(start, cmd(2, 100.0), 2100.0).accepted  # every command 2 s late from the start: flies after the hold
    assert at(start, cmd(3, 2110.0), 2115.0).accepted  # the first fresh one: offset 5 ms
    assert at(start, cmd(4, 2120.0), 2300.0).reason is RejectReason.DELAYED
    restarted = CommandGate(LIMITS, auth=AUTH, session_nonce=NONCE + 1)
    assert at(restarted, cmd(1, 0.0), 2000.0).reason is RejectReason.BAD_NONCE


def test_the_clocks_need_not_agree():
    g = opened(secured(), 3_600_000.0, 101.0)  # the station's clock is an hour ahead: arrival - sender time < 0
    hour = 3_600_000.0
    assert at(g, cmd(1, hour), 101.0).accepted
    assert at(g, cmd(2, hour + 10.0), 111.0 + 50.0).accepted
    assert at(g, cmd(3, hour + 20.0), 121.0 + 101.0).reason is RejectReason.DELAYED


def test_an_insecure_gate_keeps_the_old_rules():
    g = CommandGate(LIMITS, auth=None, session_nonce=NONCE)
    plain = {"auth": None, "nonce": 0, "armed": False}
    v = at(g, cmd(1, 0.0, epoch=5, **plain), 1.0)  # no MAC, no nonce
    assert v.cut_fans and v.epoch_taken
    v = at(g, cmd(1, 0.0, epoch=6, **plain), 2.0)  # a new epoch at once restarts the sequence
    assert v.cut_fans and v.epoch_taken
    v = at(g, cmd(1, 0.0, epoch=5, **plain), 3.0)  # and nothing is burnt
    assert v.cut_fans and v.epoch_taken
    assert at(g, cmd(2, 100.0, epoch=5, auth=None, nonce=0), 103.0).accepted  # the hold is the same on either link
    assert g.epoch_changes == 2 and not g.epochs_seen


def test_refused_commands_leave_the_flying_state_alone():
    g = flying()
    state = (g.epoch, g.newest_seq, g.epoch_active_ns)
    for raw, rx in ((b"junk", 1010.0), (cmd(9, 10.0, auth=None), 1010.0), (cmd(9, 10.0, nonce=1), 1010.0),
                    (cmd(1, 10.0), 1010.0), (cmd(9, 10.0), 1500.0)):
        assert not at(g, raw, rx).accepted
    assert (g.epoch, g.newest_seq, g.epoch_active_ns) == state
