"""The emulated motor board: stream parsing, fan lag, and the round trip wrench -> bytes -> wrench."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import MotorPacket, PacketEncoder, encode
from firmware_bridge.shared.settings import ActuatorSettings
from groundstation.emulator.motor_board import MotorBoard

S = math.sqrt(2) / 2


def max_slope(table) -> float:
    return max((t1 - t0) / (d1 - d0) for d0, d1, t0, t1 in zip(table.duties, table.duties[1:], table.thrusts, table.thrusts[1:]))


def quantization_bound(mixer: Mixer, steps: int):
    """Worst-case wrench error of half a throttle step on every fan."""
    eh = 0.5 / steps * max_slope(mixer.horizontal) + 1e-12
    ev = 0.5 / steps * max_slope(mixer.vertical) + 1e-12
    return (S * 4 * eh, S * 4 * eh, 2 * ev, 0.25 * mixer.fan_spacing_m * 4 * eh)


@pytest.mark.parametrize("packet_id", [None, 3])
def test_round_trip_inside_and_outside_the_envelope(packet_id):
    act = ActuatorSettings(packet_id=packet_id)
    mixer, enc = Mixer(act), PacketEncoder(act)
    board = MotorBoard(act, fan_time_constant_s=0.0)
    bound = quantization_bound(mixer, act.throttle_steps)
    rng = random.Random(11)
    n_out = 0
    for i in range(3000):
        scale = 1.0 if i % 2 else 20.0
        w = (rng.uniform(-0.08, 0.08) * scale, rng.uniform(-0.08, 0.08) * scale,
             rng.uniform(-0.09, 0.035) * scale, rng.uniform(-1.5e-3, 1.5e-3) * scale)
        r = mixer.mix(w)
        assert board.feed(enc.encode(r.duties)) == 1
        got = board.wrench()
        for g, a, e in zip(got, r.applied, bound):
            assert abs(g - a) <= e, (w, got, r.applied)
        for f, table in zip(board.fan_thrusts(), board.tables):
            assert table.min_thrust <= f <= table.max_thrust
        if r.saturated:
            n_out += 1
            # the direction of the request survives saturation (up to quantization)
            norm_w = math.sqrt(sum(c * c for c in w))
            cos = sum(a * c for a, c in zip(r.applied, w)) / (math.sqrt(sum(a * a for a in r.applied)) * norm_w)
            assert cos > 1 - 1e-12
        else:
            for g, c, e in zip(got, w, bound):
                assert abs(g - c) <= e
    assert n_out > 1000
    assert board.counters.good == 3000 and board.counters.bad == 0


def test_byte_by_byte_and_garbage_between_packets():
    board = MotorBoard(ActuatorSettings())
    a = encode((10, 20, 30, 40, 50, 60), 0b000100)
    b = encode((1, 2, 3, 4, 5, 6), 0)
    stream = b"\x00\x13" + a + b"\x7f\x80" + b
    for byte in stream:
        board.feed(bytes([byte]))
    assert board.last_packet == MotorPacket((1, 2, 3, 4, 5, 6), 0)
    assert board.counters.good == 2 and board.counters.skipped_bytes == 4 and board.counters.bad == 0


def test_bad_packets_are_counted_and_the_last_good_one_stays():
    board = MotorBoard(ActuatorSettings())
    good = encode((0, 0, 100, 100, 0, 0), 0)
    board.feed(good)
    steady = board.wrench()
    bad_chk = bytearray(encode((0, 0, 200, 200, 0, 0), 0))
    bad_chk[-1] = 251 + (bad_chk[-1] - 251 + 1) % 4
    board.feed(bytes(bad_chk))
    board.feed(bytes([255, 0, 0, 251, 0, 0, 0, 0, 251]))  # throttle > 250
    board.feed(bytes([255, 0, 0, 0, 0, 0, 0, 99, 251]))  # dir > 63
    board.feed(bytes([255, 0, 0, 200, 255]))  # cut short by a new sync...
    board.feed(bytes([255, 0, 0, 0, 0, 0, 0, 0, 8, 251]))  # ...then a 10-byte packet on a 9-byte board
    c = board.counters
    assert (c.bad_checksum, c.bad_range, c.truncated, c.wrong_format) == (1, 2, 1, 1)
    assert board.last_packet == MotorPacket((0, 0, 100, 100, 0, 0), 0)
    assert board.wrench() == steady
    assert c.good == 1


def test_board_with_id_takes_only_its_own_packets():
    board = MotorBoard(ActuatorSettings(packet_id=5))
    board.feed(encode((9,) * 6, 0, 4))
    board.feed(encode((9,) * 6, 0, None))
    assert board.counters.wrong_id == 1 and board.counters.wrong_format == 1 and board.last_packet is None
    board.feed(encode((9,) * 6, 0, 5))
    assert board.last_packet == MotorPacket((9,) * 6, 0, 5)


def test_reverse_bit_on_one_way_fan_gives_no_thrust():
    board = MotorBoard(ActuatorSettings())
    board.feed(encode((250, 0, 0, 0, 0, 0), 0b000001))  # channel 1 = motor 4, horizontal
    assert board.counters.reversed_one_way == 1
    assert board.fan_thrusts()[3] == 0.0


@pytest.mark.parametrize("packet_id", [None, 9])
def test_any_single_injected_byte_never_commands_a_new_wrench(packet_id):
    """Exhaustive: one byte (any value) inserted anywhere into a packet stream never yields an uncommanded packet."""
    act = ActuatorSettings(packet_id=packet_id)
    enc, mixer = PacketEncoder(act), Mixer(act)
    rng = random.Random(7)
    packets = [enc.encode(mixer.duties((rng.uniform(-.05, .05), rng.uniform(-.05, .05), rng.uniform(-.05, .03),
                                        rng.uniform(-1e-3, 1e-3)))) for _ in range(6)]
    packets.append(enc.zero_packet)
    for prev, cur in itertools.pairwise(packets):
        for pos in range(len(cur) + 1):
            for value in range(256):
                board = MotorBoard(act)
                seen: list = []
                board.on_packet = lambda p, seen=seen: seen.append(p.to_bytes())
                board.feed(prev + cur[:pos] + bytes([value]) + cur[pos:] + prev)
                assert set(seen) <= {prev, cur}, (prev.hex(), cur.hex(), pos, value)
                assert seen[0] == prev and seen[-1] == prev


def valid_frames_inside(garbage: bytes, length: int, packet_id) -> set:
    """Independent brute force: every valid packet that lies entirely inside `garbage`."""
    from firmware_bridge.shared.motor_packet import PacketError, decode

    found = set()
    for i in range(len(garbage) - length + 1):
        chunk = garbage[i:i + length]
        try:
            p = decode(chunk)
        except PacketError:
            continue
        if p.packet_id == packet_id:
            found.add(chunk)
    return found


def test_random_bursts_between_packets():
    """Random bytes between whole packets (how a second writer on a tty interleaves) can only add a packet the
    burst itself spells out; they never combine with real packet bytes into a new command."""
    act = ActuatorSettings()
    enc = PacketEncoder(act)
    rng = random.Random(12)
    board = MotorBoard(act)
    seen: list = []
    board.on_packet = lambda p: seen.append(p.to_bytes())
    sent, spelled = set(), set()
    for _ in range(3000):
        p = enc.packet((rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1),
                        rng.uniform(-1, 1), rng.uniform(-1, 1))).to_bytes()
        sent.add(p)
        burst = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 40)))
        spelled |= valid_frames_inside(burst, 9, None)
        board.feed(burst + p)
        assert seen[-1] == p  # the real packet right after a burst is always taken
    assert set(seen) <= sent | spelled
    assert board.counters.good == len(seen) >= 3000
    assert board.counters.bad + board.counters.skipped_bytes > 1000


def test_first_order_lag():
    act = ActuatorSettings()
    tau = 0.05
    board = MotorBoard(act, fan_time_constant_s=tau)
    enc, mixer = PacketEncoder(act), Mixer(act)
    board.feed(enc.encode(mixer.duties((0.0, 0.0, -0.05, 0.0))))
    target = board.commanded_wrench()[2]
    assert board.wrench()[2] == 0.0
    for _ in range(50):
        board.advance(tau / 50)
    assert board.wrench()[2] == pytest.approx(target * (1 - math.exp(-1)), rel=1e-9)
    board.advance(10 * tau)
    assert board.wrench()[2] == pytest.approx(target, rel=1e-4)
    board.feed(enc.zero_packet)
    board.advance(tau)
    assert board.wrench()[2] == pytest.approx(target * math.exp(-1), rel=1e-3)
    board.advance(1.0)
    assert board.fans_off
    with pytest.raises(ValueError):
        board.advance(-1.0)


def test_generalized_force_has_the_lever_arm_torques():
    act = ActuatorSettings()
    board = MotorBoard(act)
    board.feed(PacketEncoder(act).encode(Mixer(act).duties((0.01, -0.02, 0.0, 0.0))))
    fx, fy, fz, tz = board.wrench()
    gf = board.generalized_force(0.245)
    assert gf == pytest.approx((fx, fy, fz, -0.245 * fy, 0.245 * fx, tz))
    assert gf[3] > 0 and gf[4] > 0
