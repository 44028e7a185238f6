"""The emulated Wi-Fi's datagram relay (groundstation/emulator/link_datagram.py) on real UDP sockets on 127.0.0.1:
each datagram delayed by delay +- jitter each way, in order within a flow, one upstream flow per client address.

Bounds are generous (a shared 2-core machine: asyncio's timer is ~1 ms late at best, more under load), but each
fails if the relay did not delay, did not jitter, delayed one direction only, reordered, or mixed up two clients.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import statistics
import struct
import time

from groundstation.emulator.link_datagram import DatagramRelay
from groundstation.impairment.spec import parse_impairment

PACKET = struct.Struct("!Idd")  # sequence, client's send time, station's send time (monotonic s)


def udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


class Station:
    """Echoes each datagram at once to where it came from (the relay's upstream flow), stamping its send time;
    keeps each datagram's one-way delay up and the source addresses it saw."""

    def __init__(self) -> None:
        self.sock = udp_socket()
        self.up_ms: list[float] = []
        self.sources: set[tuple[str, int]] = set()
        asyncio.get_running_loop().add_reader(self.sock.fileno(), self._echo)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _echo(self) -> None:
        while True:
            try:
                data, source = self.sock.recvfrom(2048)
            except BlockingIOError:
                return
            seq, sent, _ = PACKET.unpack(data[:PACKET.size])
            now = time.monotonic()
            self.up_ms.append((now - sent) * 1e3)
            self.sources.add(source)
            self.sock.sendto(PACKET.pack(seq, sent, now) + data[PACKET.size:], source)

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.sock.fileno())
        self.sock.close()


async def exchange(relay_port: int, count: int, spacing_s: float, tag: bytes) -> list[tuple[int, float, bytes]]:
    """Send `count` datagrams through the relay; (sequence, downlink delay ms, tag) of each reply, in arrival order."""
    loop = asyncio.get_running_loop()
    sock = udp_socket()
    replies: list[tuple[int, float, bytes]] = []
    all_back = asyncio.Event()

    def receive() -> None:
        while True:
            try:
                data = sock.recv(2048)
            except BlockingIOError:
                return
            seq, _, station_sent = PACKET.unpack(data[:PACKET.size])
            replies.append((seq, (time.monotonic() - station_sent) * 1e3, data[PACKET.size:]))
            if len(replies) == count:
                all_back.set()

    loop.add_reader(sock.fileno(), receive)
    try:
        for seq in range(count):
            sock.sendto(PACKET.pack(seq, time.monotonic(), 0.0) + tag, ("127.0.0.1", relay_port))
            await asyncio.sleep(spacing_s)
        with contextlib.suppress(TimeoutError):  # a lost reply: the test's count says so
            await asyncio.wait_for(all_back.wait(), 2.0)
    finally:
        loop.remove_reader(sock.fileno())
        sock.close()
    return replies


async def through_relay(spec: str, clients: int, count: int = 150, spacing_s: float = 0.002):
    station = Station()
    relay = DatagramRelay(parse_impairment(spec), station.address, seed=7)
    port = await relay.start()
    try:
        replies = await asyncio.gather(*(exchange(port, count, spacing_s, b"client%d" % i) for i in range(clients)))
    finally:
        relay.close()
        station.close()
    return station, relay, replies


def test_each_datagram_is_delayed_by_delay_plus_minus_jitter_both_ways_in_order():
    station, relay, (replies,) = asyncio.run(through_relay("delay=20ms,jitter=10ms", clients=1))
    assert len(replies) == 150  # nothing lost on loopback
    assert [seq for seq, _, _ in replies] == list(range(150))  # in order (a reordering relay fails this often)
    down_ms = [d for _, d, _ in replies]
    for one_way in (station.up_ms, down_ms):  # both directions delayed
        assert min(one_way) >= 10.0 - 0.5  # never under delay - jitter (the timer is never early by more than this)
        assert 15.0 <= statistics.median(one_way) <= 40.0
        deciles = statistics.quantiles(one_way, n=10)
        assert deciles[-1] - deciles[0] >= 4.0  # the jitter shows: a fixed delay would give ~0
        assert max(one_way) <= 30.0 + 60.0  # delay + jitter, plus a generous allowance for a busy machine
    summary = relay.summary()
    assert summary["flows"] == 1 and summary["datagrams_up"] == 150 and summary["datagrams_down"] == 150
    assert summary["dropped"] == 0
    assert 10.0 <= summary["delay_ms_p50"] <= 30.0


def test_no_delay_spec_passes_at_once_and_each_client_is_its_own_flow():
    """Two clients at once: each is one upstream flow (the station sees two source addresses) and gets only its own
    replies back; with jitter alone (delay = jitter, 0-2 ms) datagrams pass within a few ms."""
    station, relay, (first, second) = asyncio.run(through_relay("jitter=1ms", clients=2, count=60))
    assert len(station.sources) == 2
    assert relay.summary()["flows"] == 2
    assert {tag for _, _, tag in first} == {b"client0"} and len(first) == 60
    assert {tag for _, _, tag in second} == {b"client1"} and len(second) == 60
    assert statistics.median(station.up_ms) < 10.0
