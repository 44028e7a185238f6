"""The ground station's Zenoh link: commands up, IMU and bridge status down, liveliness, e-stops, telemetry.

No callbacks: every subscription uses a RingChannel polled by the control tick with `try_recv()`, so no Python
thread competes with the tick for the GIL, nothing can block Zenoh's receive task (a stalled FIFO would flap
the session), and no callback subscriber can hang the interpreter at exit. Rings keep the newest samples; IMU
and truth rings are sized to hold what arrives between ticks with room to spare (sequence numbers expose loss).

On a secured link (`link.security: tls`, docs/security.md) the session is mutual TLS as `groundstation` with the
station's ACL, and every command is signed with the blimp's command secret and carries the bridge's session nonce,
learnt from its status: until a status has told it (and again after the bridge's token went away) no command is
sent (`LinkCounters.commands_held`), since the bridge would refuse it.

A bridge refuses a new epoch while another one is commanding and burns it (docs/security.md section 4), so a
station that starts within `bridge.command_timeout_s` of another's last command would be refused for good. While it
is disarmed, the station therefore takes a fresh epoch when the bridge's status says its commands are refused by
epoch (`epoch_refused`); armed, it never changes epoch.

The bridge's clock is not ours: `OneWayClock` maps its timestamps onto the local monotonic clock with the minimum
observed (arrival - sent) over a sliding window (transport delay is then taken as that minimum, ~0.1-1 ms on
Wi-Fi; on one host the two clocks are the same and the offset is the pure transport delay).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import zenoh
from zenoh.handlers import RingChannel

from firmware_bridge.shared import wire
from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import GROUNDSTATION, operator_role, read_command_secret
from firmware_bridge.shared.session import open_session, own_locators
from firmware_bridge.shared.settings import operator_name_problem
from groundstation.config import SystemConfig
from groundstation.flight.interfaces import ImuSample, LinkInputs, OperatorCall
from groundstation.records import OperatorRequest, RecordError, TruthRecord


class OneWayClock:
    """Maps a remote monotonic clock to ours: local = remote + min over the window of (arrival - remote)."""

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, float]] = deque()  # (arrival, arrival - remote)
        self.offset = math.nan

    def observe(self, remote_s: float, arrival_s: float) -> None:
        d = arrival_s - remote_s
        samples = self._samples
        while samples and samples[-1][1] >= d:  # a monotonic deque: the front is the window's minimum
            samples.pop()
        samples.append((arrival_s, d))
        while samples[0][0] < arrival_s - self.window_s:
            samples.popleft()
        self.offset = samples[0][1]

    def to_local(self, remote_s: float) -> float:
        return remote_s + self.offset


@dataclass
class LinkCounters:
    imu: int = 0
    imu_lost: int = 0          # gaps in the IMU sequence numbers
    imu_bad: int = 0
    status: int = 0
    status_bad: int = 0
    operator_bad: int = 0
    operator_refused: int = 0  # requests on the key of a name not in link.operators (the ACL drops them before)
    estops: int = 0
    commands: int = 0
    commands_held: int = 0  # not sent: the bridge's session nonce is not known yet (a secured link)
    epoch_renewals: int = 0  # fresh epochs taken while disarmed because the bridge refused ours (`epoch_refused`)
    telemetry: int = 0
    truth: int = 0


_EPOCH_REFUSALS = (wire.RejectReason.EPOCH_BUSY, wire.RejectReason.EPOCH_REUSED)


def epoch_refused(before: wire.BridgeStatus, after: wire.BridgeStatus, sent_between: int) -> bool:
    """Whether a disarmed station's commands between two bridge statuses were all refused by epoch: it sent some,
    the bridge's epoch refusals rose, and nothing was taken (no accepted and no disarmed command). Anyone's replayed
    epochs also raise the refusals, but then the station's own disarmed commands are counted too and this is False."""
    if sent_between <= 0 or after.session_nonce != before.session_nonce:
        return False
    refused = sum(after.rejected_by(r) - before.rejected_by(r) for r in _EPOCH_REFUSALS)
    taken = (after.accepted - before.accepted) + (after.rejected_by(wire.RejectReason.DISARMED)
                                                  - before.rejected_by(wire.RejectReason.DISARMED))
    return refused > 0 and taken == 0


class GroundLink:
    """Open with `open()` (or `with`), poll every tick, publish commands; `close()` on every path."""

    def __init__(self, config: SystemConfig, listen: list[str] | None = None, connect: list[str] | None = None,
                 admin: bool = False, *, session: zenoh.Session | None = None, fleet: list[str] | None = None) -> None:
        """`session`: a station session shared by a fleet's links (`open_station_session`); this link then declares
        its keys on it and undeclares them on close, leaving the session to its owner. `fleet`: the blimps a
        session of this link's own covers (its ACL), by default this blimp alone."""
        self.config = config
        self._shared = session
        self.fleet = list(fleet or [config.blimp.id])
        self.blimp = config.blimp.id
        self.keys = blimp_keys(config.link, self.blimp)
        self.listen, self.connect = station_endpoints(config, listen, connect)
        self.admin = admin
        self.session: zenoh.Session | None = None
        self.counters = LinkCounters()
        self.bridge_clock = OneWayClock()
        self.bridge_alive = False
        self._last_imu_seq: int | None = None
        self._seq = 0
        self.epoch = wire.new_epoch()
        self.auth: wire.CommandAuth | None = None  # signs every command on a secured link
        self.bridge_nonce: int | None = None  # the bridge session's nonce, from its status (None: not known)
        self._armed = False  # the last command's armed flag
        self._status_seen: tuple[wire.BridgeStatus, int] | None = None  # the last status and commands sent by then

    @staticmethod
    def check(config: SystemConfig, listen: list[str] | None = None, connect: list[str] | None = None,
              blimps: Sequence[str] = ()) -> None:
        """What `open` checks first, without opening anything: on a secured link, the endpoints, the station's
        certificate and key, and the command secret of every blimp of `blimps` (default: config.blimp.id), a key
        or secret readable by others included unless link.tls.allow_readable_keys (`SecurityError` naming the file
        and what to do)."""
        from firmware_bridge.shared.session import session_security

        blimps = list(blimps) or [config.blimp.id]
        endpoints = [e for side in station_endpoints(config, listen, connect) for e in side]
        session_security(config.link, GROUNDSTATION, endpoints, blimps)
        if config.link.security == "tls":
            for blimp_id in blimps:
                read_command_secret(config.link, blimp_id)

    def open(self) -> GroundLink:
        """Open the session (raises `firmware_bridge.shared.security.SecurityError` for missing or bad keys)."""
        if self.config.link.security == "tls":
            self.auth = wire.CommandAuth(read_command_secret(self.config.link, self.blimp), self.blimp)
        if self._shared is not None:
            self.session = s = self._shared
        else:
            self.session = s = open_station_session(self.config, self.fleet, self.listen, self.connect, self.admin)
        try:
            k = self.keys
            qos = self.config.link.command_qos
            self._cmd = s.declare_publisher(k.cmd, priority=getattr(zenoh.Priority, qos.priority.upper()),
                                            express=qos.express,
                                            congestion_control=getattr(zenoh.CongestionControl,
                                                                       qos.congestion_control.upper()))
            self._estop_pub = s.declare_publisher(k.estop, priority=zenoh.Priority.REAL_TIME, express=True)
            self._telemetry = s.declare_publisher(k.telemetry, priority=zenoh.Priority.DATA_LOW,
                                                  congestion_control=zenoh.CongestionControl.DROP)
            self._imu = s.declare_subscriber(k.imu, RingChannel(64))
            self._status = s.declare_subscriber(k.status, RingChannel(4))
            self._timing = s.declare_subscriber(k.timing, RingChannel(64))
            self._estop = s.declare_subscriber(k.estop, RingChannel(16))
            self._operator = s.declare_subscriber(k.operators, RingChannel(16))
            self._truth = s.declare_subscriber(k.truth, RingChannel(256))
            self._alive = s.liveliness().declare_subscriber(k.alive_bridge, RingChannel(16), history=True)
            self._token = s.liveliness().declare_token(k.alive_groundstation)
        except Exception:
            self.close()
            raise
        return self

    def locators(self) -> list[str]:
        """The endpoints this session really listens on (needs admin=True)."""
        assert self.session is not None
        return own_locators(self.session)

    def close(self) -> None:
        """Undeclare and close (idempotent); the bridge sees the liveliness token vanish at once. A shared session
        stays open (its owner closes it): this link's declarations are undeclared."""
        if self.session is None:
            return
        session, self.session = self.session, None
        if self._shared is None:
            session.close()
            return
        for name in ("_token", "_alive", "_truth", "_operator", "_estop", "_timing", "_status", "_imu", "_telemetry",
                     "_estop_pub", "_cmd"):
            entity = self.__dict__.pop(name, None)
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:  # the owner may have closed the session already: nothing left to undeclare
                    pass

    def __enter__(self) -> GroundLink:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------- tick side
    def poll(self, now: float) -> LinkInputs:
        """Everything that arrived since the last poll (non-blocking)."""
        out = LinkInputs()
        c = self.counters
        while (sample := self._imu.try_recv()) is not None:
            try:
                p = wire.decode_imu(sample.payload.to_bytes())
            except wire.WireError:
                c.imu_bad += 1
                continue
            self.bridge_clock.observe(p.t_pub_ns * 1e-9, now)
            if self._last_imu_seq is not None and p.seq > self._last_imu_seq + 1:
                c.imu_lost += p.seq - self._last_imu_seq - 1
            self._last_imu_seq = p.seq
            c.imu += 1
            out.imu.append(ImuSample(p.seq, self.bridge_clock.to_local(p.t_read_ns * 1e-9), now, p))
        latest = None
        while (sample := self._status.try_recv()) is not None:
            latest = sample
        if latest is not None:
            try:
                out.status = wire.decode_status(latest.payload.to_bytes())
                out.status_arrival = now
                self.bridge_nonce = out.status.session_nonce
                c.status += 1
                self._renew_refused_epoch(out.status)
            except wire.WireError:
                c.status_bad += 1
        while (sample := self._alive.try_recv()) is not None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self.bridge_alive = alive
            if not alive:
                self.bridge_nonce = None  # a restarted bridge has a new one: wait for its status
            out.bridge_events.append(alive)
        while (sample := self._estop.try_recv()) is not None:
            if sample.kind != zenoh.SampleKind.PUT:  # a DELETE carries no e-stop (the bridge ignores it too)
                continue
            c.estops += 1
            try:  # any put on the key is an e-stop, even one that does not decode (as on the bridge)
                out.estops.append(wire.decode_estop(sample.payload.to_bytes()).source.name.lower())
            except wire.WireError:
                out.estops.append("undecodable message")
        while (sample := self._operator.try_recv()) is not None:
            call = self._operator_call(str(sample.key_expr), sample.payload.to_bytes())
            if call is not None:
                out.operator.append(call)
        while (sample := self._timing.try_recv()) is not None:
            try:
                out.timing.append(wire.decode_cmd_timing(sample.payload.to_bytes()))
            except wire.WireError:
                c.status_bad += 1
        while (sample := self._truth.try_recv()) is not None:
            try:
                out.truth.append(TruthRecord.from_wire(sample.payload.to_bytes()))
                c.truth += 1
            except RecordError:
                pass
        return out

    def _renew_refused_epoch(self, status: wire.BridgeStatus) -> None:
        """Take a fresh epoch while disarmed if the bridge refused every command of ours since its last status."""
        seen, self._status_seen = self._status_seen, (status, self.counters.commands)
        if seen is None or self._armed:
            return
        if epoch_refused(seen[0], status, self.counters.commands - seen[1]):
            self.epoch = wire.new_epoch()
            self.counters.epoch_renewals += 1

    def _operator_call(self, key: str, payload: bytes) -> OperatorCall | None:
        """A request on blimp/<id>/operator/<name>, with who asked: the key's <name>. On a secured link only the
        certificate operator-<name> may put that key (the station's ACL, and the router's), so the name is the
        certificate's; the request's self-declared `source` is never used. None (counted) for a name that is not one
        of link.operators or a payload that is not a request."""
        name = key.rsplit("/", 1)[-1]
        secured = self.config.link.security == "tls"
        if operator_name_problem(name) is not None or (secured and name not in self.config.link.operators):
            self.counters.operator_refused += 1
            return None
        try:
            action = OperatorRequest.from_wire(payload).action
        except RecordError:
            self.counters.operator_bad += 1
            return None
        asker = operator_role(name) if secured else f"{operator_role(name)} (not authenticated: link.security insecure)"
        return OperatorCall(action, asker)

    def send_command(self, u, armed: bool, t_send: float, stop: wire.StopReason = wire.StopReason.NONE) -> int:
        """Publish one command (signed, on a secured link); returns its sequence number. `stop`: why a disarmed
        command stops the fans (the bridge keeps and reports it: a deliberate stop is not a lost link).

        On a secured link a command is held back (counted, not sent) while the bridge's session nonce is unknown.
        """
        self._seq += 1
        self._armed = armed
        if self.auth is not None and self.bridge_nonce is None:
            self.counters.commands_held += 1
            return self._seq
        fx, fy, fz, tau_z = u.tolist() if isinstance(u, np.ndarray) else map(float, u)  # plain floats in one call
        payload = wire.encode_command(self._seq, fx, fy, fz, tau_z, armed=armed,
                                      sender_time_ns=int(t_send * 1e9), epoch=self.epoch, nonce=self.bridge_nonce or 0,
                                      auth=self.auth, stop=wire.StopReason.NONE if armed else stop)
        self._cmd.put(payload)
        self.counters.commands += 1
        return self._seq

    def send_estop(self, reason: int = 0) -> None:
        """Tell the bridge directly (it cuts the fans itself, latched)."""
        self._estop_pub.put(wire.encode_estop(wire.EStopSource.GROUNDSTATION, reason))

    def publish_telemetry(self, payload: bytes) -> None:
        self._telemetry.put(payload)
        self.counters.telemetry += 1


def station_endpoints(config: SystemConfig, listen: Sequence[str] | None = None,
                      connect: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """(listen, connect) of the station's session: the given ones, else `link.groundstation`'s."""
    ep = config.link.groundstation
    return list(ep.listen if listen is None else listen), list(ep.connect if connect is None else connect)


def open_station_session(config: SystemConfig, blimps: list[str], listen: list[str] | None = None,
                         connect: list[str] | None = None, admin: bool = False,
                         neighbours: list[str] | None = None) -> zenoh.Session:
    """The station's one Zenoh session for the blimps it flies (its ACL covers exactly those, and the states of
    `neighbours`, the blimps other stations fly); the caller closes it.
    Raises `firmware_bridge.shared.security.SecurityError` for missing or bad keys."""
    return open_session(*station_endpoints(config, listen, connect),
                        config.link, admin=admin, role=GROUNDSTATION, blimps=blimps, neighbours=neighbours or ())
