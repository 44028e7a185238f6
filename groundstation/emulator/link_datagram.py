"""The emulated Wi-Fi's delay and jitter for datagrams (QUIC): a UDP relay in the link process, beside the TCP one.

It listens on the bridges' namespace's 127.0.0.1, where the bridges' QUIC clients send; for each client address it
opens one upstream socket towards the station's listener across the veth, so each client is one UDP flow to the
station and QUIC's connection (keyed by addresses and connection ids) works through it. Each datagram, either way, is
sent on after delay + U(-jitter, +jitter) (never below 0), **in order** within its direction of its flow: a datagram
is never sent before the one that came in ahead of it, so a long draw delays the ones behind it. Why in order,
where netem with jitter reorders: a Wi-Fi link keeps a flow's order (802.11 delivers a traffic class's frames in
sequence, its block-ack reorder buffer re-sequences retries), its jitter is queueing and retries, which hold the
frames behind them; and the TCP relay keeps order too (a byte stream must), so tls and quic meet the same jitter.
The kernel's random loss and the outages act on the veth between the relay and the station, as for TCP.

A datagram the kernel will not take (the socket's send buffer full) is dropped and counted, as a full Wi-Fi queue
drops. A flow lives until the relay closes (a flight's few bridges are a few flows).
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from groundstation.impairment.spec import Impairment

MAX_DATAGRAM = 65536
KEPT_DELAYS = 10_000  # the drawn delays kept for the summary


@dataclass
class DatagramStats:
    flows: int = 0
    datagrams_up: int = 0  # bridge -> station
    datagrams_down: int = 0
    bytes_up: int = 0
    bytes_down: int = 0
    dropped: int = 0  # not taken by the kernel (send buffer full)
    max_backlog: int = 0  # datagrams waiting for their time in one direction of one flow, the most at once
    delays_ms: list[float] = field(default_factory=list)  # each datagram's drawn delay (the first KEPT_DELAYS)


class DelayLine:
    """One direction of one flow: each datagram sent at its due time, none before the one ahead of it."""

    def __init__(self, send: Callable[[bytes], object], draw: Callable[[], float], stats: DatagramStats) -> None:
        self.send = send
        self.draw = draw
        self.stats = stats
        self.queue: deque[tuple[float, bytes]] = deque()
        self.last_due = 0.0
        self.timer: asyncio.TimerHandle | None = None

    def put(self, data: bytes) -> None:
        self.last_due = max(self.last_due, time.monotonic() + self.draw())
        self.queue.append((self.last_due, data))
        self.stats.max_backlog = max(self.stats.max_backlog, len(self.queue))
        if self.timer is None:
            self.timer = asyncio.get_running_loop().call_at(self.last_due, self._flush)

    def _flush(self) -> None:
        # asyncio's loop.time() is time.monotonic(): the due times are on the loop's clock.
        self.timer = None
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            _, data = self.queue.popleft()
            try:
                self.send(data)
            except OSError:  # the send buffer full (BlockingIOError), or the peer's port closed (ECONNREFUSED)
                self.stats.dropped += 1
        if self.queue:
            self.timer = asyncio.get_running_loop().call_at(self.queue[0][0], self._flush)

    def close(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
        self.queue.clear()


class Flow:
    """One client address: its upstream socket and a delay line each way."""

    def __init__(self, relay: DatagramRelay, client: tuple[str, int]) -> None:
        self.relay = relay
        self.client = client
        self.upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.upstream.setblocking(False)
        self.upstream.connect(relay.upstream)
        listener = relay.listener
        assert listener is not None
        self.up = DelayLine(self.upstream.send, relay.draw, relay.stats)
        self.down = DelayLine(lambda data: listener.sendto(data, client), relay.draw, relay.stats)
        asyncio.get_running_loop().add_reader(self.upstream.fileno(), self._from_station)

    def _from_station(self) -> None:
        for data in _drain(self.upstream):
            self.relay.stats.datagrams_down += 1
            self.relay.stats.bytes_down += len(data)
            self.down.put(data)

    def close(self) -> None:
        with contextlib.suppress(RuntimeError):  # the loop may be closed already
            asyncio.get_running_loop().remove_reader(self.upstream.fileno())
        self.up.close()
        self.down.close()
        self.upstream.close()


def _drain(sock: socket.socket) -> list[bytes]:
    """Every datagram waiting on a connected socket (none lost to an ICMP error: that only ends this read)."""
    out = []
    while True:
        try:
            out.append(sock.recv(MAX_DATAGRAM))
        except OSError:  # nothing more waiting; or ECONNREFUSED (an earlier datagram found the port closed)
            return out


class DatagramRelay:
    """The UDP delay-and-jitter relay (module docstring). `start()` in the running loop, then `close()`."""

    def __init__(self, impairment: Impairment, upstream: tuple[str, int], seed: int,
                 listen_host: str = "127.0.0.1") -> None:
        self.impairment = impairment
        self.upstream = upstream
        self.listen_host = listen_host
        self.rng = random.Random(seed)
        self.stats = DatagramStats()
        self.listener: socket.socket | None = None
        self.flows: dict[tuple[str, int], Flow] = {}

    async def start(self) -> int:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.listener.setblocking(False)
        self.listener.bind((self.listen_host, 0))
        asyncio.get_running_loop().add_reader(self.listener.fileno(), self._from_clients)
        return int(self.listener.getsockname()[1])

    def draw(self) -> float:
        imp = self.impairment
        d = max(0.0, imp.delay_s + self.rng.uniform(-imp.jitter_s, imp.jitter_s))
        if len(self.stats.delays_ms) < KEPT_DELAYS:
            self.stats.delays_ms.append(d * 1e3)
        return d

    def _from_clients(self) -> None:
        assert self.listener is not None
        while True:
            try:
                data, client = self.listener.recvfrom(MAX_DATAGRAM)
            except OSError:  # nothing more waiting
                return
            flow = self.flows.get(client)
            if flow is None:
                flow = self.flows[client] = Flow(self, client)
                self.stats.flows += 1
            self.stats.datagrams_up += 1
            self.stats.bytes_up += len(data)
            flow.up.put(data)

    def close(self) -> None:
        for flow in self.flows.values():
            flow.close()
        self.flows.clear()
        if self.listener is not None:
            with contextlib.suppress(RuntimeError):
                asyncio.get_running_loop().remove_reader(self.listener.fileno())
            self.listener.close()
            self.listener = None

    def summary(self) -> dict[str, Any]:
        s = self.stats
        d = sorted(s.delays_ms)
        return {"kind": "datagram", "flows": s.flows, "datagrams_up": s.datagrams_up,
                "datagrams_down": s.datagrams_down, "bytes_up": s.bytes_up, "bytes_down": s.bytes_down,
                "dropped": s.dropped, "max_backlog": s.max_backlog,
                "delay_ms_p50": d[len(d) // 2] if d else None, "delay_ms_max": d[-1] if d else None}
