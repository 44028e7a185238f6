"""The doctor's evidence, gathered once and shared by the checks: a short NatNet session (the project's own client)
and a short Zenoh session (the project's session rules), each bounded in time and closed on every path.

The checks (natnet_checks, link_checks, system_checks) are pure functions of this evidence, so each is tested with
made-up evidence as well as against the emulator.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from groundstation.natnet.messages import ServerInfo
from groundstation.natnet.modeldef import ModelDefinitions
from groundstation.natnet.samples import MocapSample

RATE_WINDOW_S = 1.0  # frames are counted over this long for the rate
REFUSED_GIVE_UP_S = 1.2  # nothing listens on the command port (ICMP port unreachable): no need to wait longer


@dataclass
class NatNetEvidence:
    """What a short NatNet session saw."""

    settings: Any  # the NatNetSettings probed
    duration_s: float = 0.0
    bind_error: str | None = None  # a socket could not be bound (start() raised)
    refused: bool = False  # the command port answered ICMP port unreachable: nothing listens there
    server_info: ServerInfo | None = None
    model_definitions: ModelDefinitions | None = None
    rigid_body_id: int | None = None
    rigid_body_name: str | None = None
    frames: int = 0  # frame datagrams received
    accepted: int = 0
    malformed: int = 0
    missing: int = 0
    rigid_body_absent: int = 0  # accepted frames without the selected body
    first_frame_after_s: float | None = None
    rate_hz: float = 0.0  # measured over the last RATE_WINDOW_S
    rate_window_s: float = 0.0  # how long frames were counted (shorter than RATE_WINDOW_S: less certain)
    server_frame_rate: float | None = None  # the server's own FrameRate answer
    system_latency_s: float = math.nan
    network_latency_s: float = math.nan
    total_latency_s: float = math.nan
    clock_converged: bool = False
    clock_rtt_min_s: float = math.inf
    clock_samples: int = 0
    sample: MocapSample | None = None  # the newest sample of the selected body
    raw_position: tuple[float, ...] | None = None  # that body on the wire (Motive frame), newest frame
    raw_orientation: tuple[float, ...] | None = None
    raw_tracked: bool = False
    last_error: str | None = None
    geofence: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # safety.geofence (min_ned, max_ned)

    @property
    def answered(self) -> bool:
        return self.server_info is not None


async def probe_natnet(settings: Any, budget_s: float = 3.0, *, want_rate: bool = True) -> NatNetEvidence:
    """Run the project's NatNet client for at most `budget_s`, returning early once everything needed is seen
    (server info, model definitions, a tracked sample on a converged clock, and a rate window if `want_rate`)."""
    return (await probe_natnet_bodies(settings, [settings.rigid_body], budget_s, want_rate=want_rate))[0]


async def probe_natnet_bodies(settings: Any, rigid_bodies: Sequence[str | int], budget_s: float = 3.0, *,
                              want_rate: bool = True) -> list[NatNetEvidence]:
    """`probe_natnet` for several rigid bodies of one Motive stream (a fleet): one client, one session, one evidence
    per body (the server's figures shared, the body's own: its id and name, its sample, its absent count). Returns
    early once every body is named and tracked; `settings.rigid_body` of each evidence is its body."""
    from groundstation.natnet.client import NatNetClient

    t0 = time.monotonic()
    client = NatNetClient(settings, rigid_bodies=list(rigid_bodies))
    try:
        await client.start()
    except OSError as exc:
        return [NatNetEvidence(dataclasses.replace(settings, rigid_body=rb), bind_error=f"{type(exc).__name__}: {exc}")
                for rb in rigid_bodies]
    ev = NatNetEvidence(settings)
    try:
        first_frame = await _watch(ev, client, t0, budget_s, want_rate)
        shared = _collect(ev, client, t0, first_frame)
    finally:
        ev.duration_s = time.monotonic() - t0
        await client.stop()
    return [_body_evidence(dataclasses.replace(shared, duration_s=ev.duration_s), client, body)
            for body in client.bodies]


async def _watch(ev: NatNetEvidence, client: Any, t0: float, budget_s: float, want_rate: bool) -> float | None:
    """Poll the running client until every body is named and tracked on a converged clock (and the rate window is
    full if `want_rate`), or the budget is spent; returns when the first frame came (None: none did)."""
    from groundstation.natnet.wire import NatNetError

    settings = ev.settings
    first_frame: float | None = None
    asked_rate = False
    last_port_probe = -math.inf
    while True:
        await asyncio.sleep(0.03)
        now = time.monotonic()
        if client.stats.frames and first_frame is None:
            first_frame = now
        if client.server_info is not None and not asked_rate:
            asked_rate = True
            try:
                ev.server_frame_rate = (await client.request("FrameRate", 0.5)).as_float
            except (NatNetError, TimeoutError, ConnectionError):
                ev.server_frame_rate = None
        if client.server_info is None and not ev.refused and now - last_port_probe >= 0.5:
            last_port_probe = now
            ev.refused = await _port_refused(settings)
        have_rate = not want_rate or (first_frame is not None and now - first_frame >= RATE_WINDOW_S)
        if client.server_info is not None and client.clock.converged and have_rate and all(
                _body_seen(client, i) for i in range(len(client.bodies))):
            return first_frame
        elapsed = now - t0
        if elapsed >= budget_s or (ev.refused and elapsed >= REFUSED_GIVE_UP_S):
            return first_frame


def _body_seen(client: Any, index: int) -> bool:
    """Body `index` is named (by the model definitions, unless given by id) and its newest sample is tracked."""
    body = client.bodies[index]
    named = body.id is not None and (client.model_definitions is not None or not _needs_definitions(body.selector))
    sample = client.latest(index)
    return named and sample is not None and sample.tracking_valid


async def _port_refused(settings: Any) -> bool:
    """Whether the command port answers ICMP port unreachable (nothing listens there). The client's own socket is
    not connected, so Linux does not report that to it; a connected socket does, on its next receive. What it sends
    is an echo request, which changes nothing on a real server."""
    import socket

    from groundstation.natnet.codec import encode
    from groundstation.natnet.messages import EchoRequest

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setblocking(False)
        try:
            s.bind((settings.local_address, 0))
            s.connect((settings.server_address, settings.command_port))
            s.send(encode(EchoRequest(1), None))
        except OSError as exc:
            return isinstance(exc, ConnectionRefusedError)
        await asyncio.sleep(0.05)
        try:
            s.recv(4096)
        except ConnectionRefusedError:
            return True
        except OSError:
            return False
    return False


def _needs_definitions(rigid_body: str) -> bool:
    return not str(rigid_body).strip().isdigit()


def _collect(ev: NatNetEvidence, client: Any, t0: float, first_frame: float | None) -> NatNetEvidence:
    """The server's and the stream's figures (every body's alike) into `ev`, which is returned."""
    st = client.stats
    now = time.monotonic()
    ev.server_info = client.server_info
    ev.model_definitions = client.model_definitions
    ev.frames, ev.accepted, ev.malformed, ev.missing = st.frames, st.accepted, st.malformed, st.missing
    ev.last_error = st.last_error or None
    if first_frame is not None:
        ev.first_frame_after_s = first_frame - t0
        ev.rate_window_s = min(RATE_WINDOW_S, now - first_frame)
        ev.rate_hz = st.rate_hz(now, max(ev.rate_window_s, 1e-3)) if ev.rate_window_s > 0 else 0.0
    ev.system_latency_s, ev.network_latency_s, ev.total_latency_s = (st.system_latency_s, st.network_latency_s,
                                                                     st.total_latency_s)
    ev.clock_converged = client.clock.converged
    ev.clock_rtt_min_s = client.clock.rtt_min
    ev.clock_samples = client.clock.samples
    return ev


def _body_evidence(shared: NatNetEvidence, client: Any, body: Any) -> NatNetEvidence:
    """One body's evidence: the shared figures, with its own id, name, sample and absent count (the client's
    `rigid_body_absent` counts every body's; one body's is its own)."""
    ev = dataclasses.replace(shared, settings=dataclasses.replace(shared.settings, rigid_body=body.selector))
    ev.rigid_body_id, ev.rigid_body_name = body.id, body.name
    ev.rigid_body_absent = body.absent
    ev.sample = client.latest(body.index)
    frame = client.latest_frame
    if frame is not None and body.id is not None:
        rb = frame.rigid_body(body.id)
        if rb is not None:
            ev.raw_position, ev.raw_orientation, ev.raw_tracked = tuple(rb.position), tuple(rb.orientation), rb.tracking_valid
    return ev


@dataclass
class ZenohEvidence:
    """What a short Zenoh session saw of the blimp's bridge."""

    connect: tuple[str, ...] = ()
    open_error: str | None = None
    bridge_alive: bool = False  # its liveliness token (blimp/<id>/alive/bridge) answered
    status: Any = None  # the newest firmware_bridge.shared.wire.BridgeStatus, or None
    status_count: int = 0
    status_errors: list[str] = field(default_factory=list)
    waited_s: float = 0.0
    imu_arrivals: list[float] = field(default_factory=list)  # monotonic s of each IMU sample heard (link probe)
    status_arrivals: list[float] = field(default_factory=list)


def _drain(ev: ZenohEvidence, status_sub: Any, imu_sub: Any, now: float) -> None:
    """What arrived since the last look: the newest status (and every arrival's time), each IMU sample's time."""
    from firmware_bridge.shared import wire

    while (sample := status_sub.try_recv()) is not None:
        try:
            ev.status = wire.decode_status(sample.payload.to_bytes())
            ev.status_count += 1
            ev.status_arrivals.append(now)
        except wire.WireError as exc:
            ev.status_errors.append(str(exc))
    while imu_sub.try_recv() is not None:
        ev.imu_arrivals.append(now)


GIVE_UP_AFTER_S = 2.0  # with `give_up` set (Motive is the problem already), look for the bridge at least this long


def probe_zenoh(config: Any, session: Any = None, budget_s: float = 2.0, *, connect: list[str] | None = None,
                imu_required: bool = True, give_up: threading.Event | None = None, listen_s: float = 0.0) -> ZenohEvidence:
    """Look for the bridge: its liveliness token and its status (blimp/<id>/bridge/status). Blocking: run it in a
    thread. With `session` (the flight's own), that session is used and left open; otherwise a session that only
    connects (it listens nowhere, so it cannot take the ground station's port) is opened and closed here. Returns
    early once the bridge is alive with a good status (after `listen_s` more of its IMU and status: the link probe,
    LinkProbeCheck), or GIVE_UP_AFTER_S after `give_up` is set. Declares no liveliness token and sends nothing to
    the bridge: it must never take the doctor for a ground station."""
    from zenoh.handlers import RingChannel

    from firmware_bridge.shared.keys import blimp_keys
    from firmware_bridge.shared.security import GROUNDSTATION
    from firmware_bridge.shared.session import open_session

    endpoints = list(config.link.groundstation.connect if connect is None else connect)
    ev = ZenohEvidence(connect=tuple(endpoints))
    own = session is None
    t0 = time.monotonic()
    if own:
        try:
            # As the station (its certificate on a secured link, and the only role the bridge's status and IMU
            # are for); no token and nothing sent, so a station already flying is not disturbed.
            session = open_session(listen=[], connect=endpoints, link=config.link, role=GROUNDSTATION,
                                   blimps=[config.blimp.id], wait_s=budget_s)
        except Exception as exc:  # zenoh.ZError: a malformed endpoint; TimeoutError: no router (link.topology: router)
            ev.open_error = f"{type(exc).__name__}: {exc}"
            return ev
    try:
        keys = blimp_keys(config.link, config.blimp.id)
        sub = session.declare_subscriber(keys.status, RingChannel(4))
        imu = session.declare_subscriber(keys.imu, RingChannel(512))
        found: float | None = None
        try:
            deadline = t0 + budget_s
            while True:
                if not ev.bridge_alive:
                    for reply in session.liveliness().get(keys.alive_bridge, timeout=min(0.3, budget_s)):
                        if reply.ok is not None:
                            ev.bridge_alive = True
                now = time.monotonic()
                _drain(ev, sub, imu, now)
                st = ev.status
                if ev.bridge_alive and st is not None and st.motor_open and (st.imu_ok or not imu_required):
                    found = now if found is None else found
                    if now - found >= listen_s:
                        break
                now = time.monotonic()
                if found is None and (now >= deadline or (give_up is not None and give_up.is_set()
                                                          and now - t0 >= GIVE_UP_AFTER_S)):
                    break
                time.sleep(0.05 if found is None else 0.005)  # listening: each arrival's time within 5 ms
        finally:
            sub.undeclare()
            imu.undeclare()
    finally:
        ev.waited_s = time.monotonic() - t0
        if own:
            session.close()
    return ev
