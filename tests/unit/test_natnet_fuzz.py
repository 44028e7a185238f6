"""Fuzz the decoder with >= 100,000 mutated, truncated, spliced and random datagrams: only NatNetError may come
out (never another exception, never a hang), and whatever decodes re-encodes to a stable fixed point."""

from __future__ import annotations

import random
import re
import struct
import time

from test_natnet_codec import CONTROL_MESSAGES, FIXTURES, SYNTHETIC_41, rich_frame, rich_modeldef

from groundstation.natnet import FrameOfData, NatNetError, RigidBodyData, Version, decode, encode
from groundstation.natnet.wire import SUPPORTED_VERSIONS

N_DATAGRAMS = 100_000
VERSIONS = [*SUPPORTED_VERSIONS, None, Version(2, 9), Version(4, 3)]
BOUNDARY_INT32 = [0, 1, 2, 5, 38, 255, 256, 0x7FFF, 0x8000, 0xFFFF, 0x10000, 2**31 - 1, -1, -2, -(2**31)]


def corpus() -> list[tuple[bytes, Version | None]]:
    seeds: list[tuple[bytes, Version | None]] = [(p.read_bytes(), SUPPORTED_VERSIONS[0]) for p in FIXTURES.glob("*.bin")]
    seeds.append((SYNTHETIC_41, SUPPORTED_VERSIONS[3]))
    for v in SUPPORTED_VERSIONS:
        seeds.append((encode(rich_frame(), v), v))
        seeds.append((encode(rich_modeldef(), v), v))
        seeds.append((encode(FrameOfData(7, rigid_bodies=(RigidBodyData(1),)), v), v))
    seeds.extend((encode(m), None) for m in CONTROL_MESSAGES)
    return seeds


def fix_length(data: bytearray) -> bytearray:
    """Make the header agree with the datagram, so the mutation reaches the payload decoder."""
    if len(data) >= 4:
        struct.pack_into("<H", data, 2, min(len(data) - 4, 0xFFFF))
    return data


def mutate(rng: random.Random, seeds) -> tuple[bytes, Version | None]:
    data, version = rng.choice(seeds)
    buf = bytearray(data)
    kind = rng.randrange(9)
    if kind == 0:  # bit flips
        for _ in range(rng.randint(1, 8)):
            if buf:
                i = rng.randrange(len(buf))
                buf[i] ^= 1 << rng.randrange(8)
    elif kind == 1:  # random bytes overwritten
        for _ in range(rng.randint(1, 6)):
            if buf:
                buf[rng.randrange(len(buf))] = rng.choice((0, 0xFF, 0x7F, 0x80, rng.randrange(256)))
    elif kind == 2:  # an int32 field (count, size, id) set to a boundary value
        if len(buf) >= 8:
            i = rng.randrange(4, len(buf) - 3)
            struct.pack_into("<i", buf, i, rng.choice(BOUNDARY_INT32))
    elif kind == 3:  # truncated (header kept honest half of the time)
        buf = buf[:rng.randrange(len(buf) + 1)]
    elif kind == 4:  # extended with junk
        buf += rng.randbytes(rng.randint(1, 64))
    elif kind == 5:  # a chunk deleted from the middle
        if len(buf) > 8:
            i = rng.randrange(4, len(buf))
            del buf[i:i + rng.randint(1, 16)]
    elif kind == 6:  # spliced with another packet
        other = rng.choice(seeds)[0]
        buf = buf[:rng.randrange(len(buf) + 1)] + other[rng.randrange(len(other) + 1):]
    elif kind == 7:  # random payload behind a valid header id
        buf = bytearray(struct.pack("<H", rng.choice((0, 1, 2, 3, 4, 5, 7, 12, 13, 14, 100))) + b"\0\0")
        buf += rng.randbytes(rng.randint(0, 400))
    else:  # entirely random
        buf = bytearray(rng.randbytes(rng.randint(0, 300)))
    if kind != 8 and rng.random() < 0.7:
        fix_length(buf)
    if rng.random() < 0.2:
        version = rng.choice(VERSIONS)  # decoding with the wrong version must fail cleanly too
    return bytes(buf), version


def test_decoder_survives_100k_mutated_datagrams():
    rng = random.Random(20240611)
    seeds = corpus()
    decoded = failed = 0
    kinds: dict[str, int] = {}
    worst = 0.0
    start = time.perf_counter()
    for i in range(N_DATAGRAMS):
        data, version = mutate(rng, seeds)
        t = time.perf_counter()
        try:
            message = decode(data, version)
        except NatNetError as exc:
            failed += 1
            # The codec's last-resort conversion of a stray exception must never be needed.
            assert "undecodable (" not in str(exc), f"decoder bug on {data.hex()} ({version}): {exc}"
            site = re.sub(r"\d+", "N", exc.reason.split(":")[0])
            kinds[site] = kinds.get(site, 0) + 1
        else:
            decoded += 1
            if i % 7 == 0:  # encode(decode(x)) is a fixed point of decode-then-encode
                again = encode(message, version)
                assert encode(decode(again, version), version) == again
        worst = max(worst, time.perf_counter() - t)
    elapsed = time.perf_counter() - start
    assert decoded + failed == N_DATAGRAMS
    assert failed > N_DATAGRAMS // 2 and decoded > 1000, (decoded, failed)  # both paths really exercised
    assert len(kinds) > 30, sorted(kinds)  # many distinct failure sites, not one early exit
    assert worst < 0.25, f"one datagram took {worst * 1e3:.1f} ms to decode"
    assert elapsed < 45
