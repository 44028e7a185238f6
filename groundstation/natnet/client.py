"""The asyncio NatNet client: multicast or unicast, version from the server info, rigid bodies by name or id,
echo clock sync, newest-frame-only decoding, NED samples.

Usage (inside a running loop)::

    client = NatNetClient(config.natnet, rigid_bodies=[config.natnet.rigid_body], on_sample=log.write)
    await client.start()           # binds and starts talking; does not wait for the server
    sample = client.latest(0)      # O(1): the newest MocapSample of the first body followed, or None
    client.bodies[0].tracking_valid, client.bodies[0].id, client.stats, client.clock.converged
    await client.stop()            # idempotent; closes the sockets on every path

One blimp or a fleet, the same: `rigid_bodies` names every body to follow (a name, or an id: int or digits; an
empty list follows none, and frames are still decoded: `latest_frame`). Each frame delivers one sample per
tracked body, in that order, each with `body` = its index in the list (what a fleet routes by: ids are only known
once the model definitions arrive), then `on_frame_end` once.

Sockets: the command socket is bound to (local_address, 0) and talks to server:command_port. In multicast
the data socket is bound to ('', data_port) with SO_REUSEADDR, IP_MULTICAST_ALL off (only our group) and
joins the group on local_address (reference section 2.2). In unicast there is no data socket: Motive sends
frames to the command endpoint, which sends NAT_KEEPALIVE every keepalive_s.

Receive path: `loop.add_reader` callbacks drain a socket without blocking; of the frames found waiting only
the newest (by frame number) is decoded, the older ones are counted as superseded. A malformed datagram is
counted and dropped, never raised. The version is learned from NAT_SERVERINFO (or forced by
`settings.version`); NAT_CONNECT is resent every connect_retry_s until the server answers, after a run of
malformed frames (the bitstream may have changed), when the frame params say the bitstream changed, and
while the server has been silent for three retry periods (it may have restarted).
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import struct
import time
from collections.abc import Callable, Sequence

from firmware_bridge.shared.attitude import quat_to_euler
from groundstation.natnet.axes import MotiveFrame
from groundstation.natnet.clock import ClockSync
from groundstation.natnet.codec import decode, decode_frame, encode
from groundstation.natnet.frame_data import FrameOfData
from groundstation.natnet.messages import (
    Connect,
    ConnectionOptions,
    Disconnect,
    EchoRequest,
    EchoResponse,
    KeepAlive,
    MessageString,
    Request,
    RequestModelDef,
    Response,
    ServerInfo,
    UnrecognizedRequest,
)
from groundstation.natnet.modeldef import ModelDefinitions
from groundstation.natnet.samples import MocapSample, NatNetStats
from groundstation.natnet.wire import I32, NatNetError, Version, layout_for
from groundstation.rotations import unwrap

log = logging.getLogger(__name__)

MAX_DRAIN = 512  # datagrams per readiness callback: bounded so the loop's other work (the control tick) runs
RESTART_GAP = 1000  # a frame number this far back is a server restart, not reordering
RESTART_STREAK = 10  # ... and so are this many older frames in a row
RELEARN_S = 0.2  # least time between two re-reads of the server info forced by malformed frames
MALFORMED_STREAK = 5
ECHO_BURST_S = 0.02  # echo period until the clock sync has converged
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux; absent from Python's socket module
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux: the kernel stamps each datagram on arrival
_TIMESPEC = struct.Struct("@qq")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)


class TrackedBody:
    """One followed rigid body: its selector (a name or an id), the id and name it resolved to, its newest sample
    and its own counters."""

    __slots__ = ("absent", "id", "index", "latest", "name", "psi", "samples", "selector", "tracking_valid")

    def __init__(self, index: int, selector: str | int) -> None:
        self.index = index
        self.selector = selector
        self.id: int | None = None
        self.name: str | None = None
        if isinstance(selector, int) or (isinstance(selector, str) and selector.strip().isdigit()):
            self.id = int(selector)  # an id needs no model definitions
        self.latest: MocapSample | None = None
        self.tracking_valid = False
        self.psi: float | None = None  # the last valid yaw, for unwrapping
        self.samples = 0
        self.absent = 0  # accepted frames without this body


class NatNetClient:
    """See the module docstring. `rigid_bodies`: the bodies to follow, each a name or an id (int, or digits)."""

    def __init__(self, settings, *, rigid_bodies: Sequence[str | int],
                 on_sample: Callable[[MocapSample], None] | None = None,
                 on_frame: Callable[[FrameOfData, float], None] | None = None) -> None:
        if isinstance(rigid_bodies, (str, int)):  # a lone name would otherwise be followed letter by letter
            raise TypeError(f"rigid_bodies is a list of names or ids, got {rigid_bodies!r}")
        self.settings = settings
        self.multicast = settings.transport == "multicast"
        self.bodies = [TrackedBody(i, selector) for i, selector in enumerate(rigid_bodies)]
        self.on_sample = on_sample
        self.on_frame = on_frame
        self.on_frame_end: Callable[[int, float, int], None] | None = None
        """Called once per accepted frame after its samples were delivered: (frame number, kernel arrival time,
        frames superseded unread in the same read). What releases frame-triggered ticks."""
        self.frame = MotiveFrame(settings.frame)
        self.clock = ClockSync(window_s=settings.clock_window_s)
        self.stats = NatNetStats()
        self.forced_version = layout_for(Version.parse(settings.version)).version if settings.version else None
        self.version: Version | None = self.forced_version
        self.server_info: ServerInfo | None = None
        self.model_definitions: ModelDefinitions | None = None
        self._last_datagram: bytes | None = None
        self._latest_frame: FrameOfData | None = None
        self._latest_frame_arrival = math.nan
        self._last_frame_number: int | None = None
        self._malformed_streak = 0
        self._backward_streak = 0
        self._relearn_at = -math.inf
        self._want_server_info = False
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self._readers: list[int] = []
        self._server_addr = (settings.server_address, settings.command_port)
        self._last_heard = -math.inf
        self._next_connect = 0.0
        self._next_modeldef = math.inf
        self._next_echo = math.inf
        self._next_keepalive = 0.0
        self._request_lock: asyncio.Lock | None = None
        self._pending_request: asyncio.Future | None = None
        self._sample_event: asyncio.Event | None = None
        self._started = False

    # ------------------------------------------------------------------ public
    def latest(self, body: int = 0) -> MocapSample | None:
        """The newest sample of body `body` (its index in `rigid_bodies`), O(1); None before one, or with no bodies."""
        return self.bodies[body].latest if self.bodies else None

    @property
    def latest_frame(self) -> FrameOfData | None:
        """The newest accepted frame, as decoded (Motive frame, wire order)."""
        return self._latest_frame

    @property
    def latest_frame_arrival(self) -> float:
        return self._latest_frame_arrival

    async def start(self) -> None:
        """Open the sockets and start the connect / echo / keep-alive task; raises OSError if binding fails."""
        if self._started:
            return
        self._loop = asyncio.get_running_loop()
        self._request_lock = asyncio.Lock()
        self._sample_event = asyncio.Event()
        try:
            self._cmd = self._command_socket()
            self._add_reader(self._cmd)
            if self.multicast:
                self._data = self._data_socket()
                self._add_reader(self._data)
        except BaseException:
            self._close_sockets()
            raise
        self._started = True
        self._task = self._loop.create_task(self._housekeeping(), name="natnet-client")

    def poll(self) -> None:
        """Read whatever waits on the frame socket now, without waiting for the event loop to get round to it.

        The control tick calls this first. When the loop wakes after a stall with both the release timer and the
        socket ready, asyncio may run the tick before the reader: measured in 10-minute emulator flights, 1.2 % of
        the ticks then used the previous frame although the new one had arrived up to 2 ms before the release.
        """
        sock = self._data if self.multicast else self._cmd
        if sock is not None:
            self._drain(sock)

    def warm(self) -> None:
        """Run the receive path's decode and frame conversion on the last frame again, changing nothing: called just
        before the next frame is expected, it leaves that code warm in the caches (frame_loop.py says why)."""
        data, version = self._last_datagram, self.version
        if data is None or version is None:
            return
        frame = decode_frame(data, version)
        for body in self.bodies:
            rb = frame.rigid_body(body.id) if body.id is not None else None
            if rb is not None:
                self.frame.position_to_ned(rb.position)
                q = self.frame.quaternion_to_ned(rb.orientation)
                if q is not None:
                    quat_to_euler(q)

    async def stop(self) -> None:
        """Stop and close everything (idempotent). In unicast, tells the server with NAT_DISCONNECT."""
        if not self._started:
            self._close_sockets()
            return
        self._started = False
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass
        if not self.multicast and self.server_info is not None:
            self._send(Disconnect())
        if self._pending_request is not None and not self._pending_request.done():
            self._pending_request.set_exception(ConnectionError("NatNet client stopped"))
        self._close_sockets()
        if self._sample_event is not None:
            self._sample_event.set()

    async def __aenter__(self) -> NatNetClient:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    async def wait_for_sample(self, timeout: float = 5.0, *, synced: bool = False,  # noqa: ASYNC109 -- public API
                              predicate: Callable[[MocapSample], bool] | None = None, body: int = 0) -> MocapSample:
        """The first sample of body `body` newer than its current one (clock-synced if `synced`, and satisfying
        `predicate`); TimeoutError after `timeout` s."""
        assert self._sample_event is not None, "start() the client first"
        first = self.latest(body)
        after = first.frame_number if first is not None else None
        deadline = time.monotonic() + timeout
        while True:
            s = self.latest(body)
            if (s is not None and s.frame_number != after and (not synced or s.clock_synced)
                    and (predicate is None or predicate(s))):
                return s
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._started:
                raise TimeoutError(f"no {'synced ' if synced else ''}mocap sample within {timeout:g} s")
            self._sample_event.clear()
            try:
                await asyncio.wait_for(self._sample_event.wait(), remaining)
            except TimeoutError:
                pass

    async def request(self, command: str, timeout: float = 1.0) -> Response:  # noqa: ASYNC109 -- public API
        """Send a NAT_REQUEST (e.g. 'FrameRate') and wait for its NAT_RESPONSE. Raises NatNetError if the
        server did not recognise it, TimeoutError if it did not answer."""
        assert self._request_lock is not None and self._loop is not None, "start() the client first"
        async with self._request_lock:  # responses are not tagged: one request in flight at a time
            future = self._loop.create_future()
            self._pending_request = future
            try:
                self._send(Request(command))
                return await asyncio.wait_for(future, timeout)
            finally:
                self._pending_request = None

    # ------------------------------------------------------------------ sockets
    def _command_socket(self) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setblocking(False)
            self._set_rcvbuf(s)
            s.bind((self.settings.local_address, 0))
        except BaseException:
            s.close()
            raise
        return s

    def _data_socket(self) -> socket.socket:
        st = self.settings
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # several listeners may share Motive's port
            self._set_rcvbuf(s)
            try:
                s.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)  # only the groups this socket joined
            except OSError:
                pass
            s.bind(("", st.data_port))  # not the NIC address: Linux drops group-addressed datagrams then
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(st.multicast_group) + socket.inet_aton(st.local_address))
        except BaseException:
            s.close()
            raise
        return s

    def _set_rcvbuf(self, s: socket.socket) -> None:
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.settings.receive_buffer_bytes)
        except OSError:
            pass  # keep the kernel default
        try:
            # Arrival = when the kernel received the datagram, not when the loop got round to reading it: a
            # datagram that waited behind a control tick is then stamped honestly (and latencies include the wait).
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            pass

    def _add_reader(self, s: socket.socket) -> None:
        assert self._loop is not None
        self._loop.add_reader(s.fileno(), self._drain, s)
        self._readers.append(s.fileno())

    def _close_sockets(self) -> None:
        loop = self._loop
        for fd in self._readers:
            if loop is not None and not loop.is_closed():
                try:
                    loop.remove_reader(fd)
                except (ValueError, OSError):
                    pass
        self._readers.clear()
        for name in ("_cmd", "_data"):
            s = getattr(self, name)
            if s is not None:
                s.close()
                setattr(self, name, None)

    def _send(self, message) -> None:
        if self._cmd is None:
            return
        try:
            self._cmd.sendto(encode(message, self.version), self._server_addr)
        except (OSError, NatNetError) as exc:
            self.stats.send_errors += 1
            self.stats.last_error = f"send {type(message).__name__}: {exc}"

    # ------------------------------------------------------------------ periodic work
    def _connect_message(self) -> Connect:
        wanted = self.forced_version if (self.forced_version and not self.multicast) else None
        bitstream = (wanted.major, wanted.minor, 0, 0) if wanted else (0, 0, 0, 0)
        return Connect("groundstation", (0, 1, 0, 0), (4, 2, 0, 0), ConnectionOptions(False, bitstream))

    async def _housekeeping(self) -> None:
        while True:
            try:
                delay = self._housekeeping_step()
            except Exception:  # never let a bug end connect/echo/keep-alive silently
                log.exception("NatNet client housekeeping failed")
                delay = 0.05
            await asyncio.sleep(delay)

    def _housekeeping_step(self) -> float:
        """Send what is due (connect, model-definition request, echo, keep-alive); returns the sleep until
        the next thing is due (at most 50 ms, so that deadlines set meanwhile by the receive path are met)."""
        st = self.settings
        now = time.monotonic()
        silent = now - self._last_heard > 3 * st.connect_retry_s
        if (self.server_info is None or self._want_server_info or silent) and now >= self._next_connect:
            self._send(self._connect_message())
            self._next_connect = now + st.connect_retry_s
        if now >= self._next_modeldef:
            self._send(RequestModelDef())
            self._next_modeldef = now + st.connect_retry_s
        if now >= self._next_echo:
            self._send(EchoRequest(self.clock.request_stamp(time.monotonic_ns())))
            self._next_echo = now + (st.echo_interval_s if self.clock.converged else ECHO_BURST_S)
        if not self.multicast and self.server_info is not None and now >= self._next_keepalive:
            self._send(KeepAlive())
            self._next_keepalive = now + st.keepalive_s
        wake = min(self._next_connect if self.server_info is None else math.inf, self._next_modeldef,
                   self._next_echo, self._next_keepalive if not self.multicast else math.inf)
        return min(max(wake - time.monotonic(), 0.001), 0.05)

    # ------------------------------------------------------------------ receive path
    def _drain(self, sock: socket.socket) -> None:
        stats = self.stats
        frames: list[tuple[int, bytes, float]] = []
        # Kernel stamps are CLOCK_REALTIME: map them onto the monotonic clock with the offset read now.
        realtime_to_monotonic = time.monotonic() - time.time()
        for _ in range(MAX_DRAIN):
            try:
                data, ancdata, _flags, _addr = sock.recvmsg(65536, _ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED from an ICMP error: nothing to read
                stats.last_error = f"recv: {exc}"
                break
            t = time.monotonic()
            for level, kind, value in ancdata:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(value) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(value)
                    t = min(t, sec + nsec * 1e-9 + realtime_to_monotonic)
            stats.received += 1
            if len(data) >= 8 and data[0] == 7 and data[1] == 0:  # NAT_FRAMEOFDATA: only peek for now
                stats.frames += 1
                stats.note_arrival(t)
                frames.append((I32.unpack_from(data, 4)[0], data, t))
            else:
                self._control(data, t)
        if frames:
            if len(frames) > stats.max_batch:
                stats.max_batch = len(frames)
            self._frames(frames)

    def _control(self, data: bytes, t: float) -> None:
        try:
            message = decode(data, self.version)
        except NatNetError as exc:
            self.stats.malformed += 1
            self.stats.last_error = str(exc)
            return
        self._last_heard = t
        if isinstance(message, EchoResponse):
            self.clock.on_response(message.request_stamp, message.server_ticks, t)
        elif isinstance(message, ServerInfo):
            self._on_server_info(message)
        elif isinstance(message, ModelDefinitions):
            self._on_model_definitions(message)
        elif isinstance(message, (Response, UnrecognizedRequest)):
            future = self._pending_request
            if future is not None and not future.done():
                if isinstance(message, Response):
                    future.set_result(message)
                else:
                    future.set_exception(NatNetError("the server did not recognise the request",
                                                     message_id=message.message_id))
        elif isinstance(message, MessageString):
            log.info("Motive says: %s", message.text)

    def _on_server_info(self, info: ServerInfo) -> None:
        old = self.server_info
        self.server_info = info
        self._want_server_info = False
        if self.forced_version is None:
            try:
                self.version = layout_for(info.version).version
            except NatNetError as exc:
                self.version = None
                self.stats.last_error = str(exc)
                log.error("%s", exc)
        self.clock.set_frequency(info.hpc_frequency)
        if old is None or old != info:
            log.info("NatNet server %r %s, NatNet %s, %s", info.name, ".".join(map(str, info.app_version)),
                     info.version, "multicast" if info.is_multicast else "unicast")
            self._next_modeldef = time.monotonic()
            self._next_echo = time.monotonic()
            if info.is_multicast != self.multicast:
                log.warning("the server streams %s but the client is configured for %s",
                            "multicast" if info.is_multicast else "unicast", self.settings.transport)
            if self.multicast and info.data_port != self.settings.data_port:
                log.warning("the server streams to data port %d, the client listens on %d", info.data_port,
                            self.settings.data_port)

    def _on_model_definitions(self, defs: ModelDefinitions) -> None:
        self.model_definitions = defs
        self._next_modeldef = math.inf
        for body in self.bodies:
            found = defs.find_rigid_body(body.selector)
            if found is None:
                if body.id is None:
                    log.warning("rigid body %r is not among %s", body.selector, [rb.name for rb in defs.rigid_bodies])
                continue
            if found.id != body.id:
                body.psi = None
            body.id, body.name = found.id, found.name

    def _frames(self, batch: list[tuple[int, bytes, float]]) -> None:
        """The frames of one read: the newest that decodes is used (if it is newer than the last one), the others
        counted."""
        stats = self.stats
        version = self.version
        if version is None:
            stats.waiting_version += len(batch)
            return
        if len(batch) > 1:
            batch.sort(key=lambda item: item[0], reverse=True)  # newest frame number first
        decoded = self._decode_newest(batch, version)
        if decoded is None:
            return
        frame, t_arrival, rest = decoded
        self._malformed_streak = 0
        self._last_heard = t_arrival
        n = frame.frame_number
        coalesced = self._place(n, rest)
        if coalesced is None:
            return
        stats.accepted += 1
        if frame.params & 0x08:  # bitstream version changed: re-read the server info
            self._relearn_version()
        if frame.params & 0x02:  # the tracked-model list changed
            self._next_modeldef = time.monotonic()
        self._use(frame, t_arrival)
        if self.on_frame_end is not None:
            try:
                self.on_frame_end(n, t_arrival, coalesced)
            except Exception:
                self.stats.callback_errors += 1
                log.exception("on_frame_end callback failed")

    def _decode_newest(self, batch: list[tuple[int, bytes, float]],
                       version: Version) -> tuple[FrameOfData, float, list[tuple[int, bytes, float]]] | None:
        """The newest frame of `batch` (newest first) that decodes, its arrival time and the older ones left
        unread; None if none decodes (each malformed one counted, and a run of them re-reads the version)."""
        stats = self.stats
        for i, (_, data, t) in enumerate(batch):
            try:
                frame = decode_frame(data, version)
            except NatNetError as exc:
                stats.malformed += 1
                stats.last_error = str(exc)
                self._malformed_streak += 1
                # The frame params are the last 6 bytes in every version (PacketClient's trick): a frame in a
                # new bitstream says so even when it no longer decodes in the old one.
                changed = len(data) >= 10 and data[-6] & 0x08
                if changed or self._malformed_streak >= MALFORMED_STREAK:
                    self._relearn_version()
                continue
            self._last_datagram = data
            return frame, t, batch[i + 1:]
        return None

    def _place(self, n: int, rest: list[tuple[int, bytes, float]]) -> int | None:
        """Frame number `n` against the last accepted one: None for a duplicate or an older frame (counted),
        else it becomes the last one, the frames lost before it are counted, and the result is how many newer
        frames than the last one the same read skipped (what on_frame_end reports)."""
        stats = self.stats
        last = self._last_frame_number
        if last is not None and n <= last:
            if n < last:
                self._backward_streak += 1
            if n == last or (last - n <= RESTART_GAP and self._backward_streak < RESTART_STREAK):
                if n == last:
                    stats.duplicates += 1
                else:
                    stats.out_of_order += 1
                self._classify_skipped(rest, last, n)
                return None
            stats.restarts += 1  # far back, or back for a while: the server restarted its frame counter
            last = None
        self._backward_streak = 0
        superseded_before = stats.superseded
        seen_between = self._classify_skipped(rest, last, n)
        if last is not None:
            stats.missing += max(0, n - last - 1 - seen_between)
        self._last_frame_number = n
        return stats.superseded - superseded_before

    def _relearn_version(self) -> None:
        """Ask for the server info now (its NatNet version may have changed), at most every RELEARN_S."""
        self._malformed_streak = 0
        now = time.monotonic()
        if self.forced_version is None and now - self._relearn_at >= RELEARN_S:
            self._relearn_at = now
            self._want_server_info = True  # housekeeping retries until a server info arrives
            self._send(self._connect_message())
            self._next_connect = now + self.settings.connect_retry_s

    def _classify_skipped(self, rest: list[tuple[int, bytes, float]], last: int | None, newest: int) -> int:
        """Count the frames skipped unread in a batch; returns how many lay between `last` and `newest`."""
        stats = self.stats
        between = 0
        for fn, _, _ in rest:
            if last is None or fn > last:
                stats.superseded += 1
                if fn < newest:
                    between += 1
            elif fn == last:
                stats.duplicates += 1
            else:
                stats.out_of_order += 1
        return between

    def _use(self, frame: FrameOfData, t_arrival: float) -> None:
        self._latest_frame = frame
        self._latest_frame_arrival = t_arrival
        if self.on_frame is not None:
            try:
                self.on_frame(frame, t_arrival)
            except Exception:
                self.stats.callback_errors += 1
                log.exception("on_frame callback failed")
        info = self.server_info
        freq = self.clock.hpc_frequency or (info.hpc_frequency if info else 0)
        system = (frame.transmit - frame.mid_exposure) / freq if freq else 0.0
        synced = self.clock.converged
        if synced:
            t_exposure = self.clock.local_time(frame.mid_exposure)
            t_transmit = self.clock.local_time(frame.transmit)
            self.stats.note_latency(system, t_arrival - t_transmit, t_arrival - t_exposure)
        else:
            t_exposure, t_transmit = t_arrival - system, t_arrival
            self.stats.note_latency(system, None, system)
        for body in self.bodies:
            self._sample(body, frame, t_exposure, t_arrival, t_transmit, synced)

    def _sample(self, body: TrackedBody, frame: FrameOfData, t_exposure: float, t_arrival: float, t_transmit: float,
                synced: bool) -> None:
        """One tracked body of an accepted frame: its NED sample, delivered."""
        if body.id is None:
            return
        rb = frame.rigid_body(body.id)
        if rb is None:
            self.stats.rigid_body_absent += 1
            body.absent += 1
            body.tracking_valid = False
            return
        q = self.frame.quaternion_to_ned(rb.orientation)
        valid = rb.tracking_valid and q is not None
        if q is None:
            q = body.latest.quaternion if body.latest is not None else (1.0, 0.0, 0.0, 0.0)
        phi, theta, psi = quat_to_euler(q)
        if body.psi is not None:
            psi = unwrap(body.psi, psi)
        if valid:
            body.psi = psi
        sample = MocapSample(frame.frame_number, body.id, t_exposure, t_arrival, t_transmit,
                             self.frame.position_to_ned(rb.position), q, (phi, theta, psi), valid, rb.mean_error,
                             synced, frame.timestamp, body.index)
        body.latest = sample
        body.tracking_valid = valid
        body.samples += 1
        self.stats.samples += 1
        if self.on_sample is not None:
            try:
                self.on_sample(sample)
            except Exception:
                self.stats.callback_errors += 1
                log.exception("on_sample callback failed")
        if self._sample_event is not None:
            self._sample_event.set()

__all__ = ["MocapSample", "NatNetClient", "NatNetStats", "TrackedBody"]
