"""Zenoh payloads: fixed sizes, little-endian layouts, round trips, typed errors."""

from __future__ import annotations

import math
import random
import struct

import pytest

from firmware_bridge.shared import wire
from firmware_bridge.shared.wire import (
    BridgeState,
    BridgeStatus,
    Command,
    EStopSource,
    ImuPacket,
    RejectReason,
    WireSizeError,
    WireValueError,
    WireVersionError,
    decode_command,
    decode_estop,
    decode_imu,
    decode_status,
    encode_command,
    encode_estop,
    encode_imu,
    encode_status,
)


def test_sizes():
    assert len(encode_command(1, 0, 0, 0, 0)) == 64
    assert len(encode_imu(ImuPacket(1, 2, 3, (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)))) == 64
    assert len(encode_status(BridgeStatus())) == 168
    assert len(encode_estop()) == 16


def test_command_layout_is_little_endian_at_documented_offsets():
    raw = encode_command(0x01020304, 0.5, -0.25, 1.0, 2e-3, armed=True, sender_time_ns=0x1122334455667788, epoch=0xA0B0C0D0,
                         nonce=0x0102030405060708)
    assert raw[0] == 3 and raw[1] == 0x01 and raw[2:4] == b"\0\0"  # an armed command has no stop reason
    assert raw[4:8] == bytes([0xD0, 0xC0, 0xB0, 0xA0])  # epoch
    assert raw[8:12] == bytes([4, 3, 2, 1])  # seq
    assert raw[12:16] == b"\0\0\0\0"
    assert raw[16:24] == (0x1122334455667788).to_bytes(8, "little")
    assert struct.unpack("<4f", raw[24:40]) == pytest.approx((0.5, -0.25, 1.0, 2e-3))
    assert raw[40:48] == (0x0102030405060708).to_bytes(8, "little")  # the bridge's session nonce
    assert raw[48:64] == bytes(16)  # no MAC without a secret


def test_command_mac_covers_every_byte_and_the_blimp():
    """HMAC-SHA256 (truncated to 16 bytes) over bytes 0..47 under the blimp's secret, with the blimp id bound in."""
    import hashlib
    import hmac

    secret = bytes(range(32))
    auth = wire.CommandAuth(secret, "01")
    raw = encode_command(5, 0.01, 0.0, -0.02, 0.0, epoch=7, nonce=99, auth=auth)
    expected = hmac.new(secret, b"GT-MAB command v2\x0001\x00" + raw[:48], hashlib.sha256).digest()[:16]
    assert raw[48:] == expected and auth.verify(raw)
    for i in range(64):  # any flipped bit, in the body or the MAC, fails
        bad = bytearray(raw)
        bad[i] ^= 0x01
        assert not auth.verify(bytes(bad)), i
    assert not wire.CommandAuth(secret, "02").verify(raw)  # another blimp, same secret
    assert not wire.CommandAuth(bytes(32), "01").verify(raw)  # another secret
    assert not auth.verify(encode_command(5, 0.01, 0.0, -0.02, 0.0, epoch=7, nonce=99))  # no MAC
    assert not auth.verify(raw[:-1])
    c = decode_command(raw)
    assert (c.nonce, c.mac) == (99, expected)


def test_command_round_trip():
    rng = random.Random(1)
    for _ in range(500):
        seq, t, ep = rng.getrandbits(32), rng.getrandbits(64), rng.getrandbits(32)
        w = [rng.uniform(-1, 1) for _ in range(4)]
        armed = rng.random() < 0.5
        c = decode_command(encode_command(seq, *w, armed=armed, sender_time_ns=t, epoch=ep))
        assert (c.seq, c.sender_time_ns, c.epoch, c.armed) == (seq, t, ep, armed)
        assert c.wrench == pytest.approx(w, rel=1e-6)
        assert isinstance(c, Command)


def test_command_errors():
    good = encode_command(1, 0, 0, 0, 0)
    with pytest.raises(WireSizeError):
        decode_command(good[:-1])
    with pytest.raises(WireVersionError):
        decode_command(bytes([1]) + good[1:])  # version 1 (no nonce, no MAC) is no longer spoken
    with pytest.raises(WireValueError):
        decode_command(good[:1] + bytes([0x80]) + good[2:])  # unknown flag
    with pytest.raises(WireValueError):
        encode_command(1, math.nan, 0, 0, 0)
    with pytest.raises(WireValueError):
        encode_command(-1, 0, 0, 0, 0)
    with pytest.raises(WireValueError):
        encode_command(1, 1e39, 0, 0, 0)
    c = decode_command(encode_command(1, math.nan, 0, math.inf, 0, allow_non_finite=True))
    assert not c.is_finite()


def test_imu_round_trip():
    p = ImuPacket(7, 10**12, 10**12 + 5000, (0.1, -0.2, 0.3), (0.9, 0.1, -0.3, 0.2), (1.0, 2.0, -3.0),
                  calib=0xFC, sys_status=5, flags=wire.IMU_FLAG_REINITIALISED)
    q = decode_imu(encode_imu(p))
    assert (q.seq, q.t_read_ns, q.t_pub_ns, q.calib, q.sys_status, q.flags) == (7, 10**12, 10**12 + 5000, 0xFC, 5, 1)
    assert q.gyro == pytest.approx(p.gyro) and q.quat == pytest.approx(p.quat) and q.accel == pytest.approx(p.accel)
    assert q.reinitialised and q.quat_valid and q.calib_gyro == 3 and q.calib_sys == 3 and q.calib_accel == 3
    raw = encode_imu(p)
    assert struct.unpack_from("<3f", raw, 24) == pytest.approx(p.gyro)
    assert struct.unpack_from("<4f", raw, 36) == pytest.approx(p.quat)
    with pytest.raises(WireSizeError):
        decode_imu(raw + b"\0")
    with pytest.raises(WireValueError):
        decode_imu(raw[:1] + bytes([0x40]) + raw[2:])


def test_status_round_trip_and_saturation():
    s = BridgeStatus(seq=9, t_pub_ns=123, state=BridgeState.TIMEOUT, flags=wire.STATUS_FLAG_MOTOR_OPEN | wire.STATUS_FLAG_IMU_OK,
                     received=100, accepted=90, rejected=(1, 2, 3, 4, 0, 0, 0, 5, 6, 7, 8, 9, 10), trips=(2, 1, 0, 0), serial_errors=3,
                     serial_reopens=1, imu_errors=4, imu_reinits=1, imu_samples=1000, packets_written=500, epoch_changes=1,
                     estops=0, last_cmd_seq=77, last_cmd_age_us=250_000, last_cmd_latency_us=150,
                     last_cmd_sender_time_ns=987654321, saturation_scale=0.75, uptime_ms=60000,
                     session_nonce=0xFEDCBA9876543210, links=(1, 2, 300, 1))
    d = decode_status(encode_status(s))
    assert d == BridgeStatus(**{**{f: getattr(s, f) for f in s.__dataclass_fields__}, "links": (1, 2, 255, 1)})  # saturates
    assert s.rejected_by(RejectReason.STALE) == 4 and s.trips_total == 3 and s.failsafe
    assert s.rejected_by(RejectReason.BAD_MAC) == 5 and s.rejected_by(RejectReason.EPOCH_BUSY) == 8 and s.rejected_auth == 26
    assert s.rejected_by(RejectReason.DELAYED) == 9 and s.rejected_by(RejectReason.RATE_LIMITED) == 10
    assert not s.insecure and not s.unexpected_peer
    raw = encode_status(s)
    assert raw[0] == 4 and raw[3] == 0 and raw[152:160] == (0xFEDCBA9876543210).to_bytes(8, "little")
    assert raw[160:164] == bytes([1, 2, 255, 1])
    assert struct.unpack_from("<13I", raw, 24) == s.rejected
    flagged = BridgeStatus(flags=wire.STATUS_FLAG_INSECURE | wire.STATUS_FLAG_UNEXPECTED_PEER)
    assert decode_status(encode_status(flagged)).insecure and flagged.unexpected_peer
    assert s.motor_open and s.imu_ok and not s.groundstation_alive
    assert s.last_cmd_age_s == pytest.approx(0.25)
    big = BridgeStatus(received=2**40)
    assert decode_status(encode_status(big)).received == 2**32 - 1
    raw = bytearray(encode_status(s))
    raw[1] = 99
    with pytest.raises(WireValueError):
        decode_status(bytes(raw))


def test_estop_round_trip():
    e = decode_estop(encode_estop(EStopSource.DASHBOARD, reason=3, seq=5, sender_time_ns=42))
    assert (e.source, e.reason, e.seq, e.sender_time_ns) == (EStopSource.DASHBOARD, 3, 5, 42)
    with pytest.raises(WireSizeError):
        decode_estop(b"\x01")


def test_docs_match_the_struct_layouts(repo_root):
    """docs/wire-formats.md states the same sizes as the code."""
    text = (repo_root / "docs" / "wire-formats.md").read_text()
    for name, st in (("command", wire.COMMAND), ("IMU", wire.IMU), ("status", wire.STATUS), ("e-stop", wire.ESTOP),
                     ("command timing", wire.CMD_TIMING)):
        assert f"{st.size} bytes" in text, name
        assert f"`{st.format}`" in text, name


def test_new_epoch_is_random_and_non_zero():
    epochs = {wire.new_epoch() for _ in range(50)}
    assert len(epochs) > 45 and 0 not in epochs and all(0 < e < 2**32 for e in epochs)


def test_command_timing_round_trips_and_rejects_bad_payloads():
    t = wire.CommandTiming(seq=7, sender_time_ns=123, received_ns=456, written_ns=789)
    data = wire.encode_cmd_timing(t)
    assert len(data) == 32 and wire.decode_cmd_timing(data) == t
    with pytest.raises(wire.WireSizeError):
        wire.decode_cmd_timing(data[:-1])
    with pytest.raises(wire.WireValueError):
        wire.decode_cmd_timing(data[:1] + b"\x01" + data[2:])


def test_a_disarmed_command_says_why_it_stops_and_the_status_keeps_it():
    """Command version 3: the u16 at offset 2 is the StopReason of a disarmed command (a deliberate stop, told apart
    from a lost link); status version 4: the u8 at offset 3 is the last one the bridge took."""
    raw = encode_command(9, 0.0, 0.0, 0.0, 0.0, armed=False, stop=wire.StopReason.LANDED)
    assert raw[2:4] == bytes([2, 0])
    decoded = wire.decode_command(raw)
    assert decoded.stop == wire.StopReason.LANDED and not decoded.armed
    with pytest.raises(wire.WireValueError, match="armed command has no stop reason"):
        encode_command(9, 0.0, 0.0, 0.0, 0.0, armed=True, stop=wire.StopReason.LANDED)
    for bad in (bytes([3, 1, 2, 0]) + raw[4:], raw[:2] + bytes([99, 0]) + raw[4:]):  # armed with a reason; unknown
        with pytest.raises(wire.WireValueError, match="stop reason"):
            wire.decode_command(bad)
    status = encode_status(BridgeStatus(stop_reason=wire.StopReason.ABORTED))
    assert status[3] == 4 and decode_status(status).stop_reason == wire.StopReason.ABORTED
    with pytest.raises(wire.WireValueError, match="stop reason"):
        decode_status(status[:3] + bytes([77]) + status[4:])
