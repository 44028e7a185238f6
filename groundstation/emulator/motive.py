"""A Motive (NatNet server) emulator on 127.0.0.1: answers the command channel, streams frames at a fixed rate.

Use in-process, inside a running asyncio loop::

    server = MotiveEmulator.from_config(config, CirclePath(center=(0, 0, -1)))
    await server.start()          # binds; server.command_port is the bound port (0 in the config = pick one)
    ...
    await server.stop()           # idempotent

or standalone with `groundstation emulate mocap [--natnet 4.1] [--rate 120] [--unicast]` (`run_cli`).

The pose is pluggable: a `PoseSource` is any callable `(t_exposure) -> MocapPose | None` giving the true NED
position and body-to-NED quaternion (w, x, y, z) at that `time.monotonic()` instant (None: not visible). It is
called about the system latency after `t_exposure`; a source that cannot look back may return its newest
state. `HoverPath`, `CirclePath` and `ReplayPath` are provided; the lab emulator passes one reading its plant.

Per frame k: the camera's mid-exposure is `t0 + k / rate`; the server adds seeded position and attitude noise
(realism section), converts to Motive's Y-up frame with the exact inverse of the client's conversion (same
`MocapFrameSettings`), applies the scripted faults, stamps (mid-exposure, data received = transmit - software
latency, transmit = the real send time), encodes in the current bitstream version and sends it about
`mocap_latency_s` (+ jitter) after the exposure: multicast to group:data_port with IP_MULTICAST_IF pinned to
127.0.0.1, or unicast to each connected client's command endpoint (where the official clients listen).

HPC ticks are `time.monotonic()` scaled to `hpc_frequency` plus a fixed offset (`ticks_at`, `seconds_at`), so a
test on the same host can compare the client's clock-synced exposure times with `SentFrame.t_exposure`.

Faults (EmulatorSettings.faults, times from start): tracking_lost (bodies sent with params bit 0 clear and
their last solved pose, as Motive does; a fault naming a blimp hits only the body whose `blimp` that is),
drop_frames (frame numbers advance, nothing is sent), freeze (the last datagram is re-sent unchanged), garbage
(random datagrams to the clients' data endpoints, besides frames).

Every body of `bodies` is in every frame (one frame, N rigid bodies, as Motive streams a lab), in list order,
with its own marker set in the model definitions.
"""

from __future__ import annotations

import asyncio
import bisect
import csv
import logging
import math
import os
import random
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from firmware_bridge.shared.attitude import euler_to_quat, qmul, qnormalize, qrotate, yaw_quat
from groundstation.config import STATION_FAULTS
from groundstation.natnet import messages as msg
from groundstation.natnet.axes import MotiveFrame
from groundstation.natnet.codec import decode, encode, peek_header
from groundstation.natnet.frame_data import FrameOfData, LabeledMarker, MarkerSetData, RigidBodyData
from groundstation.natnet.modeldef import MarkerSetDescription, ModelDefinitions, RigidBodyDescription, RigidBodyMarker
from groundstation.natnet.wire import MessageId, NatNetError, Version, layout_for
from groundstation.realtime.timerfd import create_timer, read_expirations, set_timer, timerfd_supported

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
MAX_RATE_HZ = 360.0
MAX_BEHIND_S = 0.5  # further behind than this (a stalled loop), frames are skipped instead of burst
TIMER_LEAD_S = 0.0005  # epoll rounds timeouts up to whole milliseconds: aim half a millisecond early
TICK_OFFSET_S = 7 * 86400.0  # HPC clock = monotonic + a week, so nobody can get away without clock sync
APP_VERSIONS = {(3, 0): (2, 1, 0, 0), (3, 1): (2, 2, 0, 0), (4, 0): (3, 0, 0, 0), (4, 1): (3, 1, 0, 0),
                (4, 2): (3, 4, 0, 2)}  # Motive releases that stream each bitstream (reference section 8)
DEFAULT_MARKERS = ((0.20, 0.0, 0.05), (-0.15, 0.10, 0.0), (-0.15, -0.10, 0.0), (0.0, 0.0, 0.30))  # FRD, metres
_F1, _F3, _F4 = struct.Struct("<f"), struct.Struct("<3f"), struct.Struct("<4f")
_MARKER_SIZE = _F1.unpack(_F1.pack(0.014))[0]
_MARKER_RESIDUAL = _F1.unpack(_F1.pack(2e-4))[0]
BATCH_FROM = 3  # from this many visible bodies in a frame on, they are measured in one numpy pass


def _qmul_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise quaternion products a_i b_i of (k, 4) arrays (w, x, y, z): attitude.qmul for k at once."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.column_stack((aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw))


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    """(k, 3, 3) rotation matrices of unit quaternions (k, 4): attitude.qrotate's matrix, for k at once."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack((np.column_stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y))),
                     np.column_stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x))),
                     np.column_stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))), axis=1)


# ------------------------------------------------------------------------------------------ pose sources
@dataclass(frozen=True, slots=True)
class MocapPose:
    """A true pose: NED position (m) and body-FRD-to-NED quaternion (w, x, y, z)."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


PoseSource = Callable[[float], "MocapPose | None"]


class HoverPath:
    """Holds a fixed NED position and yaw (degrees)."""

    def __init__(self, position: Sequence[float] = (0.0, 0.0, -1.0), yaw_deg: float = 0.0) -> None:
        x, y, z = (float(v) for v in position)
        self.pose = MocapPose((x, y, z), yaw_quat(math.radians(yaw_deg)))

    def __call__(self, t: float) -> MocapPose:
        return self.pose


class CirclePath:
    """Flies a horizontal circle around `center` (NED), nose along the path, one turn per `period_s`.

    The clock starts at the first call (or at `t0`), at the circle's north point heading east.
    """

    def __init__(self, center: Sequence[float] = (0.0, 0.0, -1.0), radius_m: float = 0.75, period_s: float = 40.0,
                 t0: float | None = None) -> None:
        self.center = tuple(float(v) for v in center)
        self.radius = float(radius_m)
        self.omega = 2 * math.pi / float(period_s)
        self.t0 = t0

    def __call__(self, t: float) -> MocapPose:
        if self.t0 is None:
            self.t0 = t
        a = self.omega * (t - self.t0)
        n, e, d = self.center
        return MocapPose((n + self.radius * math.cos(a), e + self.radius * math.sin(a), d),
                         yaw_quat(a + math.pi / 2))


class ReplayPath:
    """Replays recorded poses (times in seconds from the start of the log), linearly interpolated in position
    and normalised-linearly (nlerp) in attitude; loops by default. The clock starts at the first call."""

    def __init__(self, times: Sequence[float], positions: Sequence[Sequence[float]],
                 quaternions: Sequence[Sequence[float]], loop: bool = True) -> None:
        if not len(times) == len(positions) == len(quaternions) or len(times) < 2:
            raise ValueError("a replay needs at least two samples, with as many positions and quaternions as times")
        self.times = [float(t) - float(times[0]) for t in times]
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError("replay times must increase")
        self.positions = [tuple(float(v) for v in p) for p in positions]
        self.quaternions = [tuple(float(v) for v in q) for q in quaternions]
        self.loop = loop
        self.t0: float | None = None

    @classmethod
    def from_csv(cls, path: str, loop: bool = True) -> ReplayPath:
        """A flight log in the paper's CSV layout: columns time, x, y, z (NED, m), phi, theta, psi (rad)."""
        times, positions, quats = [], [], []
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                times.append(float(row["time"]))
                positions.append((float(row["x"]), float(row["y"]), float(row["z"])))
                quats.append(euler_to_quat(float(row["phi"]), float(row["theta"]), float(row["psi"])))
        return cls(times, positions, quats, loop)

    def __call__(self, t: float) -> MocapPose:
        if self.t0 is None:
            self.t0 = t
        s = t - self.t0
        span = self.times[-1]
        s = s % span if self.loop else min(max(s, 0.0), span)
        i = max(1, min(len(self.times) - 1, bisect.bisect_right(self.times, s)))
        t_a, t_b = self.times[i - 1], self.times[i]
        w = (s - t_a) / (t_b - t_a)
        pa, pb = self.positions[i - 1], self.positions[i]
        qa, qb = self.quaternions[i - 1], self.quaternions[i]
        if sum(x * y for x, y in zip(qa, qb)) < 0:
            qb = tuple(-v for v in qb)
        q = [a + w * (b - a) for a, b in zip(qa, qb)]
        n = math.sqrt(sum(v * v for v in q))
        x, y, z = (a + w * (b - a) for a, b in zip(pa, pb))
        q0, q1, q2, q3 = (v / n for v in q)
        return MocapPose((x, y, z), (q0, q1, q2, q3))


# ------------------------------------------------------------------------------------------ the server
@dataclass(slots=True)
class EmulatedBody:
    """A streamed rigid body: its Motive id and name, its pose source, its markers (FRD body offsets, m), and the
    blimp it is on (its id: a fault that names a blimp hits only that blimp's body)."""

    id: int
    name: str
    source: PoseSource
    markers: tuple[tuple[float, float, float], ...] = DEFAULT_MARKERS
    blimp: str | None = None


@dataclass(frozen=True, slots=True)
class SentFrame:
    """What the emulator did with frame `frame_number`: the truth it sampled and the frame it encoded."""

    frame_number: int
    t_exposure: float  # true mid-exposure, local monotonic seconds
    t_transmit: float | None  # when it was sent (None: dropped)
    truth: dict[int, MocapPose | None]  # rigid-body id -> true pose (before noise)
    frame: FrameOfData | None  # as encoded (None: dropped, or frozen: the previous datagram was re-sent)
    faults: frozenset[str] = frozenset()


@dataclass(slots=True)
class EmulatorStats:
    frames: int = 0  # frame periods elapsed
    sent: int = 0  # frame datagrams sent (each destination counts once per frame)
    dropped: int = 0
    frozen: int = 0
    garbage: int = 0
    late_skipped: int = 0
    requests: int = 0
    bad_requests: int = 0
    send_errors: int = 0


class MotiveEmulator:
    """The NatNet server. See the module docstring; create with `from_config` or directly."""

    def __init__(self, settings, bodies: Sequence[EmulatedBody] | PoseSource, *, realism=None, frame=None,
                 faults: Sequence = (), seed: int = 1, rate_hz: float | None = None, ideal: bool = False,
                 history: int = 2048, on_frame: Callable[[SentFrame], None] | None = None) -> None:
        from groundstation.config import MocapFrameSettings, RealismSettings

        self.settings = settings
        self.realism = realism if realism is not None else RealismSettings()
        self.frame_settings = frame if frame is not None else MocapFrameSettings()
        self.motive_frame = MotiveFrame(self.frame_settings, getattr(settings, "up_axis", None))  # None: natnet.frame's
        if callable(bodies):
            bodies = [EmulatedBody(settings.rigid_body_id, settings.rigid_body_name, bodies)]
        self.bodies = list(bodies)
        self.rate_hz = float(rate_hz if rate_hz is not None else self.realism.mocap_rate_hz)
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"frame rate {self.rate_hz} Hz is outside (0, {MAX_RATE_HZ:g}]")
        self.version = layout_for(Version.parse(settings.natnet_version)).version
        self.multicast = settings.transport == "multicast"
        self.faults = tuple(faults)
        self.ideal = ideal
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)  # the batched measurement's noise (_measure_batch)
        # MotiveFrame's conversions are linear (position: affine) maps: their matrices, for the batched measurement,
        # read off its own functions on the unit vectors.
        mf = self.motive_frame
        origin = np.array(mf.position_to_ned((0.0, 0.0, 0.0)))
        eye = np.eye(4)
        self._origin = origin
        self._to_motive = np.array([mf.position_to_motive(origin + e) for e in eye[:3, :3]])  # p_m = (p - o) @ this
        self._to_wire = np.array([mf.quaternion_to_motive(e.tolist()) for e in eye])  # wire (qx, qy, qz, qw) = q @ this
        self.hpc_frequency = int(settings.hpc_frequency)
        self.history: deque[SentFrame] = deque(maxlen=history)
        self.on_frame = on_frame
        self.stats = EmulatorStats()
        self.clients: dict[tuple[str, int], float] = {}  # unicast endpoint -> last heard (monotonic)
        self.command_port = settings.command_port
        self.data_port = settings.data_port
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._frame_fd = -1  # one-shot timerfd re-armed for every frame (asyncio's call_later rounds to ms)
        self._t0 = 0.0
        self._next_k = 0
        self._next_send = 0.0
        self._last_datagram: bytes | None = None
        self._last_wire: dict[int, RigidBodyData] = {}
        self._flags_once = 0
        self._expired_at = 0.0
        self._period = 1.0 / self.rate_hz

    @classmethod
    def from_config(cls, config, source: PoseSource | Sequence[EmulatedBody], **overrides) -> MotiveEmulator:
        """An emulator for a SystemConfig: emulator.motive, realism, natnet.frame, emulator.faults/seed/realism.

        `overrides` may replace any MotiveEmulatorSettings field (natnet_version, transport, command_port, ...)
        and the keyword arguments `rate_hz`, `faults`, `history`, `on_frame`.
        """
        kwargs = {k: overrides.pop(k) for k in ("rate_hz", "faults", "history", "on_frame") if k in overrides}
        settings = replace(config.emulator.motive, **overrides)
        kwargs.setdefault("faults", [f for f in config.emulator.faults if f.kind not in ("imu_silent", *STATION_FAULTS)])
        return cls(settings, source, realism=config.realism, frame=config.natnet.frame, seed=config.emulator.seed,
                   ideal=config.emulator.realism == "ideal", **kwargs)

    # ------------------------------------------------------------------ clock
    def ticks_at(self, t_monotonic: float) -> int:
        """HPC ticks of a local monotonic time."""
        return round((t_monotonic + TICK_OFFSET_S) * self.hpc_frequency)

    def seconds_at(self, ticks: int) -> float:
        """The local monotonic time of HPC ticks (inverse of ticks_at)."""
        return ticks / self.hpc_frequency - TICK_OFFSET_S

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Bind the command socket (127.0.0.1:command_port; 0 picks a port) and start streaming."""
        if self._cmd is not None:
            return
        self._loop = asyncio.get_running_loop()
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            cmd.setblocking(False)
            host = self.settings.address
            cmd.bind((host, self.settings.command_port))
            self.command_port = cmd.getsockname()[1]
            data.setblocking(False)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(HOST))  # never leave the host
            # (unicast frames go where each client's commands came from, from `address`)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
            data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            data.bind((host, 0))
        except OSError:
            cmd.close()
            data.close()
            raise
        self._cmd, self._data = cmd, data
        self._loop.add_reader(cmd.fileno(), self._on_command)
        if timerfd_supported():
            self._frame_fd = create_timer()
            self._loop.add_reader(self._frame_fd, self._on_frame_fd)
        self._t0 = time.monotonic() + 0.01
        self._next_k = 0
        self._schedule()

    async def stop(self) -> None:
        """Stop streaming and close the sockets (safe to call more than once)."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._frame_fd >= 0:
            fd, self._frame_fd = self._frame_fd, -1
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(fd)
            os.close(fd)
        if self._cmd is not None:
            try:
                if self._loop is not None and not self._loop.is_closed():
                    self._loop.remove_reader(self._cmd.fileno())
            finally:
                self._cmd.close()
                self._cmd = None
        if self._data is not None:
            self._data.close()
            self._data = None

    async def __aenter__(self) -> MotiveEmulator:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    @property
    def t0(self) -> float:
        """Monotonic time of frame 0's mid-exposure (fault times count from here)."""
        return self._t0

    def server_info(self) -> msg.ServerInfo:
        """The NAT_SERVERINFO this server answers with."""
        v = self.version
        return msg.ServerInfo("Motive", APP_VERSIONS.get((v.major, v.minor), (3, 1, 0, 0)), (v.major, v.minor, 0, 0),
                          self.hpc_frequency, self.data_port, self.multicast, self.settings.multicast_group)

    def model_definitions(self) -> ModelDefinitions:
        """One marker set per body, an 'all' marker set, and the rigid-body descriptions."""
        descriptions: list = []
        all_names: list[str] = []
        for body in self.bodies:
            names = tuple(f"Marker{i + 1}" for i in range(len(body.markers)))
            descriptions.append(MarkerSetDescription(body.name, names))
            all_names.extend(f"{body.name}_{i + 1}" for i in range(len(body.markers)))
        descriptions.append(MarkerSetDescription("all", tuple(all_names)))
        for body in self.bodies:
            markers = tuple(RigidBodyMarker(self.motive_frame.body_offset_to_rigid_body(m), i + 1, f"Marker{i + 1}")
                            for i, m in enumerate(body.markers))
            descriptions.append(RigidBodyDescription(body.name, body.id, -1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                                                     markers))
        return ModelDefinitions(tuple(descriptions))

    # ------------------------------------------------------------------ command channel
    def _send(self, sock: socket.socket | None, datagram: bytes, addr) -> bool:
        if sock is None:
            return False
        try:
            sock.sendto(datagram, addr)
            return True
        except OSError:
            self.stats.send_errors += 1
            return False

    def _on_command(self) -> None:
        for _ in range(256):  # drain, but never starve the frame timer
            sock = self._cmd
            if sock is None:
                return
            try:
                datagram, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            t_received = time.monotonic()
            self.stats.requests += 1
            try:
                self._handle(datagram, addr, t_received)
            except NatNetError as exc:
                self.stats.bad_requests += 1
                log.debug("ignored a bad request from %s: %s", addr, exc)
            except Exception:  # a bug answering one request must not stop the command channel
                self.stats.bad_requests += 1
                log.exception("request from %s failed", addr)

    def _handle(self, datagram: bytes, addr, t_received: float) -> None:
        message_id, size = peek_header(datagram)
        if len(datagram) > 4 + size and not any(datagram[4 + size:]):
            datagram = datagram[:4 + size]  # the official Python SDK appends a stray NUL after empty requests
        if message_id in (MessageId.CONNECT, MessageId.DISCOVERY):
            try:
                message = decode(datagram)
            except NatNetError:
                message = None  # connect and discovery are answered whatever their length or content
            if message_id == MessageId.CONNECT:
                requested = getattr(message, "requested_version", None)
                if requested is not None:
                    self._switch_version(requested)
                self._register(addr, t_received)
            self._send(self._cmd, encode(self.server_info()), addr)
            return
        message = decode(datagram, self.version)
        if addr in self.clients:
            self.clients[addr] = t_received
        if isinstance(message, msg.EchoRequest):
            reply = msg.EchoResponse(message.stamp, self.ticks_at(t_received))
            self._send(self._cmd, encode(reply), addr)
        elif isinstance(message, msg.RequestModelDef):
            self._send(self._cmd, encode(self.model_definitions(), self.version), addr)
        elif isinstance(message, msg.RequestFrameOfData):
            if self._last_datagram is not None:
                self._send(self._cmd, self._last_datagram, addr)
        elif isinstance(message, msg.Request):
            self._send(self._cmd, encode(self._answer(message.command)), addr)
        elif isinstance(message, msg.KeepAlive):
            self._register(addr, t_received)
        elif isinstance(message, msg.Disconnect):
            self.clients.pop(addr, None)
        else:
            self.stats.bad_requests += 1  # a server-to-client message sent to the server

    def _register(self, addr, t: float) -> None:
        if not self.multicast:
            self.clients[addr] = t

    def _answer(self, command: str) -> msg.Response | msg.UnrecognizedRequest:
        name, _, argument = command.partition(",")
        if name == "FrameRate":
            return msg.Response.of_float(self.rate_hz)
        if name == "UnitsToMillimeters":
            return msg.Response.of_float(1000.0)
        if name == "CurrentMode":
            return msg.Response.of_int(0)
        if name == "Bitstream":
            if not argument:
                return msg.Response.of_text(f"Bitstream,{self.version.major}.{self.version.minor}.0")
            try:
                wanted = Version.parse(argument)
            except ValueError:
                return msg.Response.of_int(-1)
            # Motive changes the bitstream only in unicast (PacketClient: "Requires ... Unicast").
            return msg.Response.of_int(0 if not self.multicast and self._switch_version(wanted) else -1)
        return msg.UnrecognizedRequest(msg.Connect("Motive", self.server_info().app_version, (self.version.major,
                                                                                      self.version.minor, 0, 0)).payload())

    def _switch_version(self, wanted: Version) -> bool:
        if self.version < (4, 0):
            return False  # bitstream switching arrived with NatNet 4.0
        try:
            v = layout_for(wanted).version
        except NatNetError:
            return False
        if v != self.version:
            self.version = v
            self._flags_once |= 0x08  # frame params bit 3: bitstream version changed
        return True

    # ------------------------------------------------------------------ frames
    def _draw_latency(self) -> float:
        lat = self.realism.mocap_latency_s
        if not self.ideal and self.realism.mocap_latency_jitter_s > 0:
            lat += self.rng.gauss(0.0, self.realism.mocap_latency_jitter_s)
        return max(lat, self.settings.software_latency_s + 0.0002)

    def _schedule(self) -> None:
        if self._loop is None or self._cmd is None:
            return
        t_exp = self._t0 + self._next_k * self._period
        self._next_send = t_exp + self._draw_latency()
        if self._frame_fd >= 0:  # wakes within tens of microseconds of the drawn send time
            set_timer(self._frame_fd, max(int(self._next_send * 1e9), time.monotonic_ns() + 1000))
            return
        delay = self._next_send - TIMER_LEAD_S - time.monotonic()
        self._timer = self._loop.call_later(max(0.0, delay), self._on_timer)

    def _on_frame_fd(self) -> None:
        if read_expirations(self._frame_fd):
            self._on_timer()

    def _on_timer(self) -> None:
        self._timer = None
        if self._cmd is None:
            return
        now = time.monotonic()
        if now - self._next_send > MAX_BEHIND_S:
            skip = int((now - self._next_send) / self._period)
            self._next_k += skip
            self.stats.late_skipped += skip
            self.stats.frames += skip
        try:
            self._emit(self._next_k, self._t0 + self._next_k * self._period)
        except Exception:  # a failing pose source must not stop the stream
            log.exception("frame %d failed", self._next_k)
        self._next_k += 1
        if now - self._expired_at > 1.0:
            self._expire_clients(now)
        self._schedule()

    def _expire_clients(self, now: float) -> None:
        self._expired_at = now
        timeout = self.settings.unicast_timeout_s
        for addr, seen in list(self.clients.items()):
            if now - seen > timeout:
                del self.clients[addr]

    def _active_faults(self, t_exp: float) -> tuple[frozenset[str], frozenset[str]]:
        """At exposure t_exp: the kinds of the faults that hit every body (no blimp named), and the blimps whose
        bodies a fault naming them has made lose tracking."""
        s = t_exp - self._t0
        kinds: set[str] = set()
        lost: set[str] = set()
        for f in self.faults:
            if f.start_s <= s < f.start_s + f.duration_s:
                blimp = getattr(f, "blimp", None)
                if blimp is None:
                    kinds.add(f.kind)
                elif f.kind == "tracking_lost":
                    lost.add(blimp)
        return frozenset(kinds), frozenset(lost)

    def _destinations(self) -> list:
        if self.multicast:
            return [(self.settings.multicast_group, self.data_port)]
        return list(self.clients)

    def _emit(self, k: int, t_exp: float) -> None:
        self.stats.frames += 1
        faults, lost_blimps = self._active_faults(t_exp)
        if lost_blimps:  # recorded as "tracking_lost:<blimp>"
            faults = faults | {f"tracking_lost:{b}" for b in lost_blimps}
        if "garbage" in faults:
            self._send_garbage()
        if "drop_frames" in faults:
            self.stats.dropped += 1
            self._record(SentFrame(k, t_exp, None, {}, None, faults))
            return
        if "freeze" in faults and self._last_datagram is not None:
            self.stats.frozen += 1
            self._transmit(self._last_datagram)
            self._record(SentFrame(k, t_exp, time.monotonic(), {}, None, faults))
            return
        truth = {}
        poses, lost = [], []
        for body in self.bodies:
            try:
                pose = body.source(t_exp)
            except Exception:
                log.exception("pose source of rigid body %d failed", body.id)
                pose = None
            truth[body.id] = pose
            poses.append(pose)
            lost.append("tracking_lost" in faults or (body.blimp is not None and body.blimp in lost_blimps))
        measured = self._measure_all(poses, lost)
        bodies, labeled, sets = [], [], []
        for body, (rb, markers) in zip(self.bodies, measured):
            bodies.append(rb)
            labeled.extend(markers)
            sets.append(MarkerSetData(body.name, tuple(m.position for m in markers)))
        sets.append(MarkerSetData("all", tuple(m for s in sets for m in s.markers)))
        t_transmit = time.monotonic()
        # Cameras' data reached Motive a software latency before the planned send (never before the exposure).
        t_data = max(t_exp + 1e-4, min(self._next_send, t_transmit) - self.settings.software_latency_s)
        params, self._flags_once = self._flags_once, 0
        frame = FrameOfData(
            frame_number=k, marker_sets=tuple(sets), rigid_bodies=tuple(bodies), labeled_markers=tuple(labeled),
            timestamp=k / self.rate_hz, mid_exposure=self.ticks_at(t_exp), data_received=self.ticks_at(t_data),
            transmit=self.ticks_at(t_transmit), params=params)
        datagram = encode(frame, self.version)
        self._last_datagram = datagram
        self._transmit(datagram)
        self._record(SentFrame(k, t_exp, t_transmit, truth, frame, faults))

    def _transmit(self, datagram: bytes) -> None:
        sock = self._data if self.multicast else self._cmd
        for addr in self._destinations():
            if self._send(sock, datagram, addr):
                self.stats.sent += 1

    def _record(self, sent: SentFrame) -> None:
        self.history.append(sent)
        if self.on_frame is not None:
            try:
                self.on_frame(sent)
            except Exception:
                log.exception("on_frame callback failed")

    def _measure_all(self, poses: list[MocapPose | None], lost: list[bool]) -> list[tuple[RigidBodyData, list[LabeledMarker]]]:
        """Every body as Motive reports it (`_measure`), the visible ones in one numpy pass from BATCH_FROM bodies on."""
        visible = [i for i, (pose, gone) in enumerate(zip(poses, lost)) if pose is not None and not gone]
        if len(visible) < BATCH_FROM:
            return [self._measure(body, pose, gone) for body, pose, gone in zip(self.bodies, poses, lost)]
        out: list = [None] * len(poses)
        batched = set(visible)
        for i, (pose, gone) in enumerate(zip(poses, lost)):
            if i not in batched:
                out[i] = self._measure(self.bodies[i], pose, gone)
        batch = self._measure_batch([self.bodies[i] for i in visible], [poses[i] for i in visible])  # type: ignore[misc]
        for i, measured in zip(visible, batch):
            out[i] = measured
        return out

    def _measure_batch(self, bodies: list[EmulatedBody], poses: list[MocapPose]) -> list[tuple[RigidBodyData, list[LabeledMarker]]]:
        """`_measure` of k visible bodies at once: the same noise model (its draws from a numpy generator of the same
        seed), the same conversion to Motive's frame (`MotiveFrame`'s maps as matrices), markers from each body's
        rotation, float32 rounding. Tests hold it equal to `_measure` (ideal realism) to float32 rounding."""
        k = len(bodies)
        position = np.array([p.position for p in poses], dtype=float)
        q = np.array([p.quaternion for p in poses], dtype=float)
        rng = self.np_rng
        if not self.ideal:
            noise = rng.standard_normal((k, 6))
            position = position + noise[:, :3] * self.realism.position_noise_m
            half = noise[:, 3:] * (math.radians(self.realism.attitude_noise_deg) / 2)
            q = _qmul_rows(q, np.column_stack((np.ones(k), half)))  # a small body-frame rotation (first-order)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
        origin, to_motive = self._origin, self._to_motive
        p_motive = (position - origin) @ to_motive
        wire_q = q @ self._to_wire
        error = np.zeros(k) if self.ideal else np.abs(rng.normal(3e-4, 5e-5, k))
        # Markers: each body's rotation applied to its marker offsets (bodies share the default set mostly).
        markers_motive = []
        rot = _quat_matrices(q)
        for j, body in enumerate(bodies):
            offsets = np.asarray(body.markers, dtype=float).reshape(-1, 3)
            world = offsets @ rot[j].T + position[j]
            markers_motive.append(((world - origin) @ to_motive).astype(np.float32).astype(float).tolist())
        p32 = p_motive.astype(np.float32).astype(float).tolist()
        q32 = wire_q.astype(np.float32).astype(float).tolist()
        e32 = error.astype(np.float32).astype(float).tolist()
        out = []
        for j, body in enumerate(bodies):
            wire = RigidBodyData(body.id, tuple(p32[j]), tuple(q32[j]), e32[j], 1)
            self._last_wire[body.id] = wire
            markers = [LabeledMarker((body.id << 16) | (i + 1), tuple(mp), _MARKER_SIZE, 0x0A, _MARKER_RESIDUAL)
                       for i, mp in enumerate(markers_motive[j])]
            out.append((wire, markers))
        return out

    def _measure(self, body: EmulatedBody, pose: MocapPose | None, lost: bool):
        """The body as Motive would report it: noisy, in Motive's frame; the last solved pose if lost."""
        if pose is None or lost:
            last = self._last_wire.get(body.id) or RigidBodyData(body.id)
            return RigidBodyData(body.id, last.position, last.orientation, 0.0, 0), []
        position, q = pose.position, pose.quaternion
        if not self.ideal:
            sp = self.realism.position_noise_m
            sa = math.radians(self.realism.attitude_noise_deg)
            g = self.rng.gauss
            px, py, pz = position
            position = (px + g(0.0, sp), py + g(0.0, sp), pz + g(0.0, sp))
            dx, dy, dz = g(0.0, sa) / 2, g(0.0, sa) / 2, g(0.0, sa) / 2
            q = qnormalize(qmul(q, (1.0, dx, dy, dz)))  # a small body-frame rotation (first-order exp map)
        mf = self.motive_frame
        # Rounded to float32 here so that `history` holds exactly what the wire carries.
        wire = RigidBodyData(body.id, _F3.unpack(_F3.pack(*mf.position_to_motive(position))),
                             _F4.unpack(_F4.pack(*mf.quaternion_to_motive(q))),
                             _F1.unpack(_F1.pack(0.0 if self.ideal else abs(self.rng.gauss(3e-4, 5e-5))))[0], 1)
        self._last_wire[body.id] = wire
        markers = []
        for i, offset in enumerate(body.markers):
            world = qrotate(q, offset)
            p_ned = (position[0] + world[0], position[1] + world[1], position[2] + world[2])
            markers.append(LabeledMarker((body.id << 16) | (i + 1), _F3.unpack(_F3.pack(*mf.position_to_motive(p_ned))),
                                         _MARKER_SIZE, 0x0A, _MARKER_RESIDUAL))
        return wire, markers

    def _send_garbage(self) -> None:
        rng = self.rng
        n = rng.randrange(0, 400)
        datagram = rng.randbytes(n)
        sock = self._data if self.multicast else self._cmd
        for addr in self._destinations():
            if self._send(sock, datagram, addr):
                self.stats.garbage += 1


# ------------------------------------------------------------------------------------------ command line
def run_cli(args, config) -> int:
    """`groundstation emulate mocap`: stream a scripted path until --duration or Ctrl-C."""
    overrides = {}
    if getattr(args, "natnet", None):
        overrides["natnet_version"] = args.natnet
    if getattr(args, "unicast", False):
        overrides["transport"] = "unicast"
    if getattr(args, "command_port", None) is not None:
        overrides["command_port"] = args.command_port
    if getattr(args, "data_port", None) is not None:
        overrides["data_port"] = args.data_port
    rate = args.rate if getattr(args, "rate", None) is not None else config.realism.mocap_rate_hz
    if not 0 < rate <= MAX_RATE_HZ:
        print(f"groundstation emulate mocap: --rate must be in (0, {MAX_RATE_HZ:g}] Hz, got {rate:g}")
        return 2
    start = tuple(config.emulator.start_ned)
    if getattr(args, "path", "circle") == "hover":
        source: PoseSource = HoverPath(start, config.emulator.start_yaw_deg)
    else:
        source = CirclePath((start[0] - 0.75, start[1], start[2]), 0.75, 40.0)
    server = MotiveEmulator.from_config(config, source, rate_hz=rate, **overrides)
    try:
        return asyncio.run(_serve(server, getattr(args, "duration", None)))
    except KeyboardInterrupt:
        return 0


async def _serve(server: MotiveEmulator, duration: float | None) -> int:
    import signal

    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, done.set)
        except (NotImplementedError, RuntimeError):
            pass
    try:
        await server.start()
    except OSError as exc:
        print(f"groundstation emulate mocap: cannot bind 127.0.0.1:{server.settings.command_port}: {exc}")
        return 1
    s = server.settings
    where = (f"multicast {s.multicast_group}:{server.data_port}" if server.multicast
             else "unicast to connected clients")
    names = ", ".join(f"{b.id} '{b.name}'" for b in server.bodies)
    print(f"Motive emulator: NatNet {server.version} {where}, commands on {HOST}:{server.command_port}, "
          f"{server.rate_hz:g} Hz, rigid body {names}", flush=True)
    try:
        await asyncio.wait_for(done.wait(), duration)
    except TimeoutError:
        pass
    finally:
        await server.stop()
    st = server.stats
    print(f"sent {st.sent} frames ({st.dropped} dropped, {st.frozen} frozen, {st.late_skipped} skipped late), "
          f"{st.requests} requests", flush=True)
    return 0


__all__ = ["CirclePath", "EmulatedBody", "HoverPath", "MocapPose", "MotiveEmulator", "PoseSource", "ReplayPath",
           "SentFrame", "run_cli"]
