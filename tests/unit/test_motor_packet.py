"""The motor packet: the worked examples of gt-mab.md section 3 byte for byte, strict decoding."""

from __future__ import annotations

import random

import pytest

from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import (
    MotorPacket,
    PacketChecksumError,
    PacketEncoder,
    PacketLengthError,
    PacketRangeError,
    PacketSyncError,
    checksum,
    decode,
    encode,
    round_half_up,
)
from firmware_bridge.shared.settings import ActuatorSettings


@pytest.mark.parametrize(
    "wrench, expected",
    [
        ((0.0, 0.0, 0.0, 0.0), bytes.fromhex("FF 00 00 00 00 00 00 00 FB")),
        ((0.01, 0.0, -0.02, 0.0), bytes([255, 0, 0, 95, 95, 72, 72, 0, 253])),
        ((0.02, -0.01, 0.01, 5e-4), bytes([255, 72, 119, 95, 95, 100, 189, 12, 253])),
    ],
)
def test_worked_examples_byte_for_byte(wrench, expected):
    mixer = Mixer(ActuatorSettings())
    enc = PacketEncoder(ActuatorSettings())
    r = mixer.mix(wrench)
    assert not r.saturated
    assert enc.encode(r.duties) == expected


def test_worked_example_with_id():
    act = ActuatorSettings(packet_id=7)
    pkt = PacketEncoder(act).encode(Mixer(act).duties((0.02, -0.01, 0.01, 5e-4)))
    body = [72, 119, 95, 95, 100, 189, 12, 7]
    assert pkt == bytes([255, *body, (sum(body) % 4) + 251])
    assert decode(pkt).packet_id == 7


def test_round_half_up():
    assert [round_half_up(x) for x in (0.0, 0.49, 0.5, 1.5, 2.5, 249.5)] == [0, 0, 1, 2, 3, 250]


def test_direction_bits_follow_channels():
    enc = PacketEncoder(ActuatorSettings())
    # motor 5 is on channel 3, motor 6 on channel 4 (channel_motors [4, 1, 5, 6, 2, 3])
    p = enc.packet((0, 0, 0, 0, -0.5, 0.2))
    assert p.throttles == (0, 0, 125, 50, 0, 0) and p.direction == 0b000100
    # a reversed duty that rounds to throttle 0 sets no bit
    assert enc.packet((0, 0, 0, 0, -0.001, 0)).direction == 0
    assert enc.duties(p) == (0, 0, 0, 0, -0.5, 0.2)


def test_encode_decode_round_trip():
    rng = random.Random(5)
    for _ in range(2000):
        t = tuple(rng.randint(0, 250) for _ in range(6))
        d = rng.randint(0, 63)
        pid = rng.choice([None, rng.randint(0, 250)])
        raw = encode(t, d, pid)
        assert len(raw) == (9 if pid is None else 10)
        assert raw[0] == 0xFF and 0xFF not in raw[1:]
        assert raw[-1] == checksum(t, d, pid)
        assert decode(raw) == MotorPacket(t, d, pid)


@pytest.mark.parametrize(
    "raw, error",
    [
        (b"", PacketLengthError),
        (bytes([255, 0, 0, 0, 0, 0, 0, 0]), PacketLengthError),
        (bytes([254, 0, 0, 0, 0, 0, 0, 0, 251]), PacketSyncError),
        (bytes([255, 0, 255, 0, 0, 0, 0, 0, 251]), PacketSyncError),
        (bytes([255, 251, 0, 0, 0, 0, 0, 0, 254]), PacketRangeError),
        (bytes([255, 0, 0, 0, 0, 0, 0, 64, 251]), PacketRangeError),
        (bytes([255, 0, 0, 0, 0, 0, 0, 0, 250]), PacketRangeError),
        (bytes([255, 0, 0, 0, 0, 0, 0, 0, 252]), PacketChecksumError),
        (bytes([255, 1, 0, 0, 0, 0, 0, 0, 2, 251]), PacketChecksumError),
    ],
)
def test_strict_decode_errors(raw, error):
    with pytest.raises(error):
        decode(raw)


def test_encode_validates():
    with pytest.raises(PacketRangeError):
        encode((0, 0, 0, 0, 0, 251))
    with pytest.raises(PacketRangeError):
        encode((0,) * 6, 64)
    with pytest.raises(PacketRangeError):
        encode((0,) * 5)
    with pytest.raises(ValueError):
        PacketEncoder().encode((0, 0, 0, 0, float("nan"), 0))


def test_fast_encode_equals_the_packet_path():
    rng = random.Random(9)
    for pid in (None, 17):
        enc = PacketEncoder(ActuatorSettings(packet_id=pid))
        for _ in range(3000):
            d = [rng.uniform(-1.2, 1.2) for _ in range(6)]
            d[rng.randrange(6)] = rng.choice([0.0, -0.0, 1.0, -1.0, 0.002, -0.002])
            assert enc.encode(d) == enc.packet(d).to_bytes()
