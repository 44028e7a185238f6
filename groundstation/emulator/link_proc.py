"""The emulated Wi-Fi's own process, inside the bridges' namespace: the outage schedule and the delay relay.

Started (spawned) by `fly --emulator` or a test with the `LinkNetwork`'s namespace; it enters it first, then:

- **Outages** (bursts and blackouts): at each scheduled start it adds a drop-everything rule to both `outage`
  chains of the namespace's nftables table, at its end it flushes them, through libnftables (ctypes: a call takes
  ~0.1 ms where running `nft` takes 5-25 ms). The schedule starts when told ({"flight_start": t0} on its pipe, t0 on
  CLOCK_MONOTONIC, which every namespace of the host shares); each outage's real on and off times are kept.
- **Delay and jitter** (when the kernel has no netem): a relay listening on the namespace's 127.0.0.1, where the
  bridges connect, forwarding to the station across the veth: for tls (and tcp) this TCP relay, for quic the
  datagram relay of link_datagram.py (one upstream flow per client address, each datagram delayed, in order).
  TCP: each chunk read is written on after delay + U(-jitter, +jitter) (never before the previous chunk: a byte
  stream keeps its order), each way.
  The kernel's random loss and the outages act on the veth between the relay and the station, so TCP retransmits
  there, as on Wi-Fi; the relay terminates TCP, so the delay does not stretch TCP's own round trip (its
  retransmission timer keeps Linux's 200 ms floor, which a few ms of Wi-Fi delay would not move either).

Pipe protocol: it answers {"ready": {"relay_port": port or None}}; {"flight_start": t0} starts the schedule;
{"stop": true} -> {"stopped": {"outages": [(t_on, t_off), ...], "relay": {...}}} and it exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import random
import subprocess
import time
from dataclasses import dataclass, field
from typing import Any

from groundstation.emulator.link_datagram import DatagramRelay
from groundstation.emulator.link_net import TABLE, enter_namespace, libnftables_path, parse_counters
from groundstation.impairment.spec import Impairment

SCHEDULE_HORIZON_S = 3600.0  # outages drawn for the first hour of a flight
CHUNK = 65536


class Nft:
    """libnftables in this process (its netlink socket is opened in the namespace the process is in)."""

    def __init__(self) -> None:
        path = libnftables_path()
        if path is None:
            raise RuntimeError("libnftables not found (apt-get install nftables)")
        self.lib = lib = ctypes.CDLL(path)
        lib.nft_ctx_new.restype = ctypes.c_void_p
        lib.nft_ctx_new.argtypes = [ctypes.c_uint32]
        lib.nft_run_cmd_from_buffer.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        lib.nft_ctx_free.argtypes = [ctypes.c_void_p]
        self.ctx = lib.nft_ctx_new(0)

    def run(self, command: str) -> None:
        if self.lib.nft_run_cmd_from_buffer(self.ctx, command.encode()) != 0:
            raise RuntimeError(f"nft {command!r} failed")

    def outage(self, on: bool) -> None:
        for chain in ("outage_in", "outage_out"):
            self.run(f"add rule netdev {TABLE} {chain} meta protocol ip drop" if on else
                     f"flush chain netdev {TABLE} {chain}")

    def close(self) -> None:
        self.lib.nft_ctx_free(self.ctx)


@dataclass
class RelayStats:
    connections: int = 0
    chunks: int = 0
    bytes_up: int = 0  # bridge -> station
    bytes_down: int = 0
    max_backlog: int = 0  # chunks waiting for their time, the most at once
    delays_ms: list[float] = field(default_factory=list)  # each chunk's drawn delay (the first 10,000)


class Relay:
    """The delay-and-jitter relay (module docstring)."""

    def __init__(self, impairment: Impairment, upstream: tuple[str, int], seed: int) -> None:
        self.impairment = impairment
        self.upstream = upstream
        self.rng = random.Random(seed)
        self.stats = RelayStats()
        self.server: asyncio.Server | None = None
        self.tasks: set[asyncio.Task] = set()

    async def start(self) -> int:
        self.server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        return int(self.server.sockets[0].getsockname()[1])

    def _delay(self) -> float:
        imp = self.impairment
        d = max(0.0, imp.delay_s + self.rng.uniform(-imp.jitter_s, imp.jitter_s))
        if len(self.stats.delays_ms) < 10_000:
            self.stats.delays_ms.append(d * 1e3)
        return d

    async def _serve(self, down_reader: asyncio.StreamReader, down_writer: asyncio.StreamWriter) -> None:
        self.stats.connections += 1
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.upstream)
        except OSError:
            down_writer.close()
            return
        pumps = [asyncio.ensure_future(self._pump(down_reader, up_writer, up=True)),
                 asyncio.ensure_future(self._pump(up_reader, down_writer, up=False))]
        self.tasks.update(pumps)
        try:
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:  # the process is stopping: not an error of the connection
            pass
        finally:
            for task in pumps:
                task.cancel()
                self.tasks.discard(task)
            for w in (up_writer, down_writer):
                w.close()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, up: bool) -> None:
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()
        sender = asyncio.ensure_future(self._send(queue, writer))
        last = 0.0
        try:
            while data := await reader.read(CHUNK):
                last = max(last, time.monotonic() + self._delay())
                queue.put_nowait((last, data))
                s = self.stats
                s.chunks += 1
                s.max_backlog = max(s.max_backlog, queue.qsize())
                if up:
                    s.bytes_up += len(data)
                else:
                    s.bytes_down += len(data)
            await queue.join()
        finally:
            sender.cancel()

    @staticmethod
    async def _send(queue: asyncio.Queue, writer: asyncio.StreamWriter) -> None:
        while True:
            due, data = await queue.get()
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
            queue.task_done()

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
        for task in self.tasks:
            task.cancel()

    def summary(self) -> dict[str, Any]:
        s = self.stats
        d = sorted(s.delays_ms)
        return {"kind": "stream", "connections": s.connections, "chunks": s.chunks, "bytes_up": s.bytes_up, "bytes_down": s.bytes_down,
                "max_backlog": s.max_backlog,
                "delay_ms_p50": d[len(d) // 2] if d else None, "delay_ms_max": d[-1] if d else None}


class LinkProcess:
    """The process's one asyncio loop: the pipe, the outage schedule and the relay."""

    def __init__(self, impairment: Impairment, control: Any, upstream: tuple[str, int] | None, relay: str | None,
                 seed: int) -> None:
        self.impairment = impairment
        self.control = control
        self.seed = seed
        self.nft = Nft()
        self.relay: Relay | DatagramRelay | None = None
        if relay is not None and upstream is not None:
            self.relay = DatagramRelay(impairment, upstream, seed) if relay == "datagram" else Relay(impairment, upstream, seed)
        self.applied: list[list[float]] = []  # [t_on, t_off] of each outage, monotonic s
        self.handles: list[asyncio.TimerHandle] = []
        self.done = asyncio.Event()

    async def run(self) -> dict[str, Any]:
        port = await self.relay.start() if self.relay is not None else None
        self.control.send({"ready": {"relay_port": port}})
        loop = asyncio.get_running_loop()
        loop.add_reader(self.control.fileno(), self._on_message)
        await self.done.wait()
        loop.remove_reader(self.control.fileno())
        for h in self.handles:
            h.cancel()
        if self.applied and len(self.applied[-1]) == 1:  # stopped inside an outage: end it
            self._outage(False)
        if self.relay is not None:
            self.relay.close()
        self.nft.close()
        return {"outages": [tuple(a) for a in self.applied],
                "relay": self.relay.summary() if self.relay is not None else None}

    def _on_message(self) -> None:
        try:
            msg = self.control.recv()
        except (EOFError, OSError):
            self.done.set()
            return
        if "flight_start" in msg:
            self._schedule(float(msg["flight_start"]))
        if msg.get("stop"):
            self.done.set()

    def _schedule(self, t0: float) -> None:
        """Each outage at its time on the loop's clock (asyncio's is time.monotonic: the same as t0's)."""
        loop = asyncio.get_running_loop()
        for outage in self.impairment.outages(SCHEDULE_HORIZON_S, self.seed):
            self.handles.append(loop.call_at(t0 + outage.start_s, self._outage, True))
            self.handles.append(loop.call_at(t0 + outage.end_s, self._outage, False))

    def _outage(self, on: bool) -> None:
        self.nft.outage(on)
        t = time.monotonic()
        print(f"outage {'on' if on else 'off'} {t:.6f}", flush=True)  # monotonic s: the flight log's clock
        if on:
            self.applied.append([t])
        elif self.applied and len(self.applied[-1]) == 1:
            self.applied[-1].append(t)


def link_process_main(netns_path: str, spec: str, control: Any, upstream: tuple[str, int] | None, relay: str | None,
                      seed: int) -> None:
    """The spawned process's entry: into the namespace, then the loop until {"stop": true} (or the pipe closes).
    `relay`: "stream" (TCP), "datagram" (UDP, for quic) or None (no delay to play, or netem plays it)."""
    from groundstation.impairment.spec import parse_impairment

    enter_namespace(netns_path)
    proc = LinkProcess(parse_impairment(spec), control, upstream, relay, seed)
    stats: dict[str, Any] = {}
    with contextlib.suppress(KeyboardInterrupt):
        stats = asyncio.run(proc.run())
    listing = subprocess.run(["nft", "list", "table", "netdev", TABLE], capture_output=True, text=True, timeout=10,
                             check=False)
    stats["dropped"] = parse_counters(listing.stdout)  # the kernel's random drops, each way
    print("stopped " + json.dumps(stats), flush=True)  # the flight's <stem>.link.log
    with contextlib.suppress(OSError, EOFError):
        control.send({"stopped": stats})


class EmulatedLink:
    """The parent's handle: the namespace (`LinkNetwork`) and its link process, started, told and stopped.

        link = EmulatedLink(impairment, seed).create()      # the namespace; LinkUnavailable says what is missing
        endpoint = link.start("tls", station_port)         # what the bridges (in link.network.path) connect to
        link.flight_started(t0); ...; stats = link.stop(); link.close()
    """

    def __init__(self, impairment: Impairment, seed: int = 0) -> None:
        from groundstation.emulator.link_net import LinkNetwork

        self.impairment = impairment
        self.seed = seed
        self.network = LinkNetwork(impairment)
        self.process: Any = None
        self.control: Any = None
        self.stats: dict[str, Any] = {}

    def create(self) -> EmulatedLink:
        """The namespace; LinkUnavailable (naming what is missing) when it cannot be made."""
        self.network.create()
        return self

    def start(self, scheme: str, station_port: int, output: str | None = None, timeout_s: float = 15.0) -> str:
        """Start the link process (its relay towards the station's listener on the veth, when the relay plays the
        delay: a datagram relay for quic, a TCP one otherwise); returns the endpoint the bridges connect to."""
        import multiprocessing

        net = self.network
        relay = None
        if self.impairment.needs_relay and not net.netem:
            relay = "datagram" if scheme == "quic" else "stream"
        spawn = multiprocessing.get_context("spawn")
        parent_end, child_end = spawn.Pipe(duplex=True)
        self.process = spawn.Process(target=_link_entry, name="link-emulator", daemon=False,
                                     args=(net.path, self.impairment.spec, child_end, (net.host_address, station_port),
                                           relay, self.seed, output))
        self.process.start()
        child_end.close()
        self.control = parent_end
        if not parent_end.poll(timeout_s):
            raise RuntimeError("the link emulator did not start" + (f" (see {output})" if output else ""))
        port = parent_end.recv()["ready"]["relay_port"]
        return f"{scheme}/127.0.0.1:{port}" if port is not None else f"{scheme}/{net.host_address}:{station_port}"

    def flight_started(self, t0: float) -> None:
        if self.control is not None:
            with contextlib.suppress(OSError, EOFError):
                self.control.send({"flight_start": t0})

    def stop(self, timeout_s: float = 5.0) -> dict[str, Any]:
        """Stop the link process (after the bridges); its stats, with the kernel's random drops, are kept."""
        if self.process is not None:
            try:
                self.control.send({"stop": True})
                if self.control.poll(timeout_s):
                    self.stats = self.control.recv().get("stopped", {})
            except (OSError, EOFError):
                pass
            self.process.join(timeout_s)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(2.0)
            self.control.close()
            self.process = self.control = None
        return self.stats

    def close(self) -> None:
        self.stop()
        self.network.close()


def _link_entry(netns_path: str, spec: str, control: Any, upstream: tuple[str, int], relay: str | None, seed: int,
                output: str | None) -> None:
    from groundstation.realtime.child_output import redirect_output

    redirect_output(output)
    link_process_main(netns_path, spec, control, upstream, relay, seed)
