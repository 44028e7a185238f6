"""The bridge process on the Pi: Zenoh commands -> motor-board packets, BNO055 -> Zenoh, with its own failsafe.

Threads (a Pi Zero 2 W has four cores; the work per thread is tens of microseconds):
- Zenoh's callback threads: the command callback (the sample cap and the gate's stateless checks, then, under the
  motor lock, the gate's judgement and the packet mixed, encoded and written at once), the ground-station
  liveliness callback and the e-stop callback (both cut the fans at once);
- `motor`: the steady re-send of the current packet (last valid command, or zeros), the command watchdog, reopening
  a failed motor port, and the status publisher;
- `imu`: the BNO055 (initialise, 100 Hz burst reads, retries, re-initialisation) and blimp/<id>/imu;
- the main thread waits for SIGINT/SIGTERM and then closes everything (`close()`, zeros first, the Zenoh session
  last, on every path).

The command rules are the `CommandGate`'s (firmware_bridge/command_gate.py: decode, MAC, nonce, epoch, sequence,
delay, limits, armed, e-stop, ground-station token; each refusal has its own counter in the status); this class
keeps the ports, the threads and Zenoh. A flood is shed before the motor lock: samples not shaped as the flying
epoch's next command are capped at `max_command_rate_hz` (the rest dropped unread), and size, version and MAC are
checked outside the lock.

Failsafe (what goes to the motor board):
- zeros are written: at the latest `command_timeout_s` after the last valid command (the watchdog is scheduled
  `WATCHDOG_GUARD_S` early to absorb scheduling jitter); at once when the ground station's token disappears; at
  once on a disarmed command; at once on an e-stop; at shutdown. Zeros are then re-sent at `resend_rate_hz` until
  a valid command arrives.
- the board gets a packet at least every 1 / `resend_rate_hz`: the current one is re-sent when nothing was written
  for that long (commands faster than that need no re-send: each is a fresh packet that overwrites a garbled one as
  soon as a re-send would).
- e-stop: any sample on blimp/<id>/estop latches it (even one that does not decode). It is released by a
  disarmed command (the ground station acknowledges by disarming); armed commands after that fly again.

Security (docs/security.md): on a secured link (`link.security: tls`) the session is mutual TLS with the ACL of
`firmware_bridge.shared.session.bridge_acl` (only the ground station's certificate may put commands or declare its
token), and the gate checks every command's MAC under the blimp's command secret and this process's session nonce
(published in the status). The status also counts the session's links by the peer's role and flags a peer that is
neither a ground station nor a dashboard (nor, with `link.topology: router`, the router: then the bridge is a Zenoh
client whose one link is to the router, and the router's ACL is what decides per sender; the MAC and the nonce
still authenticate every command end to end). On an insecure link none of this applies (any peer can command),
which is flagged in every status.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import serial
import zenoh

from firmware_bridge.bno055 import Bno055, Bno055Error, GpioReset
from firmware_bridge.command_gate import CommandGate, GateLimits, SampleRateCap
from firmware_bridge.config import BridgeConfig
from firmware_bridge.imu import ImuFrames
from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder
from firmware_bridge.shared.security import DASHBOARD, GROUNDSTATION, ROUTER, bridge_role, read_command_secret
from firmware_bridge.shared.session import link_roles, open_zenoh, session_config, session_mode, session_security
from firmware_bridge.shared.wire import (
    IMU_FLAG_QUAT_INVALID,
    IMU_FLAG_REINITIALISED,
    NEVER_US,
    STATUS_FLAG_ESTOP_LATCHED,
    STATUS_FLAG_GROUNDSTATION_ALIVE,
    STATUS_FLAG_IMU_OK,
    STATUS_FLAG_INSECURE,
    STATUS_FLAG_MOTOR_OPEN,
    STATUS_FLAG_SATURATED,
    STATUS_FLAG_UNEXPECTED_PEER,
    BridgeState,
    BridgeStatus,
    Command,
    CommandAuth,
    CommandTiming,
    ImuPacket,
    RejectReason,
    StopReason,
    encode_cmd_timing,
    encode_imu,
    encode_status,
    new_session_nonce,
)

log = logging.getLogger("firmware_bridge")

WATCHDOG_GUARD_S = 0.005
# What the log says, once and then at most every few seconds per reason, for the refusals worth an operator's look.
_REFUSAL_LOG = {
    RejectReason.MALFORMED: "malformed command ({size} bytes): wrong size, version, flags or reserved bytes",
    RejectReason.BAD_MAC: "command refused: bad or missing MAC (not signed with blimp {blimp}'s command secret)",
    RejectReason.BAD_NONCE: "command refused: its nonce is not this session's (a replay from before a restart?)",
    RejectReason.EPOCH_REUSED: "command refused: epoch {epoch:08x} was seen earlier in this session (a replay?)",
    RejectReason.EPOCH_BUSY: "command refused: epoch {epoch:08x} while epoch {current:08x} is commanding (a second station?)",
    RejectReason.DELAYED: "command refused: epoch {epoch:08x} seq {seq} arrived over {delay} s later than the fastest of its "
                          "epoch (held back on the way?)",
    RejectReason.RATE_LIMITED: "command samples over bridge.max_command_rate_hz: dropped unread (a flood?)",
}
_REFUSAL_KIND = {reason: f"cmd-{reason.name.lower()}" for reason in RejectReason}
# An armed command of an epoch seen for under bridge.max_command_delay_s (CommandGate: counted as delayed).
_SETTLING_LOG = ("command refused: epoch {epoch:08x} seq {seq} is armed within bridge.epoch_hold_s of its epoch's "
                 "first command: nothing faster to judge its delay by yet (a late first burst?)")
_TRIP_INDEX = {
    BridgeState.TIMEOUT: 0,
    BridgeState.GROUNDSTATION_LOST: 1,
    BridgeState.DISARMED: 2,
    BridgeState.ESTOP: 3,
}


class _RateLimitedLog:
    """Log the first occurrence of a kind of error, then at most one line per `interval_s` with a count."""

    def __init__(self, interval_s: float = 5.0) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()

    def __call__(self, kind: str, msg: str, *args: object) -> None:
        n = self.due(kind)
        if n is not None:
            log.warning(msg + self.suffix(n), *args)

    def due(self, kind: str) -> int | None:
        """None when a line of this kind is not to be logged now (it is counted), else how many were suppressed
        since the last one: a flood of refusals costs a clock read each, not a formatted message."""
        now = time.monotonic()
        last = self._last.get(kind)
        if last is not None and now - last < self.interval_s:
            self._suppressed[kind] += 1
            return None
        self._last[kind] = now
        return self._suppressed.pop(kind, 0)

    @staticmethod
    def suffix(suppressed: int) -> str:
        return f" (and {suppressed} more since the last report)" if suppressed else ""


@dataclass
class _LastCommand:
    """The last applied command, for the watchdog and the status."""

    valid_ns: int | None = None  # when it was received (None: none yet)
    seq: int = 0
    sender_ns: int = 0
    latency_us: int = NEVER_US  # received -> packet written
    saturation_scale: float = 1.0


def _command_intake(config: BridgeConfig, session_nonce: int) -> tuple[CommandGate, SampleRateCap]:
    """The gate and the sample cap of one bridge session. On a secured link the blimp's secret is read in
    `Bridge.start()`; until then the gate holds a secret nobody knows, so it refuses every command."""
    b = config.bridge
    placeholder = CommandAuth(os.urandom(32), config.blimp.id) if config.link.security == "tls" else None
    limits = GateLimits(b.max_force_n, b.max_torque_nm, b.command_timeout_s, b.max_command_delay_s,
                        b.require_groundstation, epoch_hold_s=b.epoch_hold_s)
    cap = SampleRateCap(b.max_command_rate_hz, max(10, int(b.max_command_rate_hz / 10)))
    return CommandGate(limits, auth=placeholder, session_nonce=session_nonce), cap


@dataclass
class _Counters:
    received: int = 0
    accepted: int = 0
    serial_errors: int = 0
    serial_reopens: int = 0
    imu_errors: int = 0
    imu_reinits: int = 0
    imu_samples: int = 0
    packets_written: int = 0
    estops: int = 0


class Bridge:
    """One bridge: `start()`, then `close()` (always; safe to call after a failed start, and twice)."""

    stop_reason = StopReason.NONE  # why the station stopped the fans on purpose (NONE while they fly): the status says it

    def __init__(
        self,
        config: BridgeConfig,
        *,
        motor_port: str | None = None,
        imu_port: str | None = None,
        listen: Sequence[str] | None = None,
        connect: Sequence[str] | None = None,
        imu_enabled: bool | None = None,
        admin: bool = False,
    ) -> None:
        self.config = config
        b = config.bridge
        self.settings = b
        self.motor_port = motor_port or b.motor_port
        self.imu_port = imu_port or b.imu_port
        self.imu_enabled = b.imu_enabled if imu_enabled is None else imu_enabled
        self.listen = list(config.link.bridge.listen if listen is None else listen)
        self.connect = list(config.link.bridge.connect if connect is None else connect)
        self.admin = admin
        self.keys = blimp_keys(config.link, config.blimp.id)
        self.mixer = Mixer(config.actuators)
        self.encoder = PacketEncoder(config.actuators)
        self.frames = ImuFrames(b.imu_mounting)
        self.zero_packet = self.encoder.zero_packet
        self.timeout_ns = int(max(b.command_timeout_s - min(WATCHDOG_GUARD_S, 0.1 * b.command_timeout_s), 0.001) * 1e9)
        self.resend_period_s = 1.0 / b.resend_rate_hz
        self.status_period_s = 1.0 / b.status_rate_hz

        self._lock = threading.RLock()  # motor port, failsafe state, command counters
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._warn = _RateLimitedLog()
        self.counters = _Counters()
        self.rejected = [0] * len(RejectReason)
        self.trips = [0, 0, 0, 0]
        self.state = BridgeState.STARTING
        self.packet = self.zero_packet  # what the motor board gets now (and on every re-send)
        self.gs_alive = False
        self.secure = config.link.security == "tls"
        self.session_nonce = new_session_nonce()
        self.gate, self.rate_cap = _command_intake(config, self.session_nonce)
        self._intake_lock = threading.Lock()  # the cap and the counters; never held while anything else is taken
        self.links = (0, 0, 0, 0)  # by role: groundstation, dashboard, other, router
        self._link_names: tuple[str, ...] = ()
        self.last = _LastCommand()
        self.latencies_ns: collections.deque[int] = collections.deque(maxlen=200_000)
        self.imu_ok = False
        self._motor: serial.Serial | None = None
        self._next_reopen = 0.0
        self._resend_due = -math.inf  # monotonic s: a re-send period after the newest packet written (or tried)
        self._status_seq = self._imu_seq = 0
        self._t0_ns = time.monotonic_ns()
        self._session: zenoh.Session | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._subscribers: list = []
        self._imu_pub: zenoh.Publisher | None = None
        self._status_pub: zenoh.Publisher | None = None
        self._timing_pub: zenoh.Publisher | None = None
        self._closed = False

    # ================================================================== life cycle
    def start(self) -> None:
        """Open the motor port (or schedule its reopening), the Zenoh session, the subscribers and the threads.

        On a secured link the command secret is read and the session's certificate checked first: a
        `firmware_bridge.shared.security.SecurityError` then leaves the motor port untouched.
        """
        blimp_id = self.config.blimp.id
        security = session_security(self.config.link, bridge_role(blimp_id), [*self.listen, *self.connect], [blimp_id])
        if self.secure:
            self.gate.auth = CommandAuth(read_command_secret(self.config.link, blimp_id), blimp_id)
        if security is not None:
            cert = security.certificate
            (log.warning if cert.expires_soon else log.info)(
                "TLS as %s (certificate valid until %s, %.1f days; renew: groundstation pki renew %s)", security.role,
                cert.not_after, cert.seconds_left / 86400.0, security.role)
        with self._lock:
            self._open_motor_locked()
            self._write_locked(self.zero_packet)
        # Zeros are re-sent from now on: through a router (link.topology: router) the session opens only once the
        # router answers, which may take a while after a power cut of the lab.
        self._spawn("motor", self._motor_loop)
        link = self.config.link
        session = open_zenoh(lambda: session_config(self.listen, self.connect, link, self.admin, security),
                             session_mode(link), self.connect, should_stop=self._stop.is_set)
        if session is None:  # stopped while waiting for the router
            return
        self._session = s = session
        self._imu_pub = s.declare_publisher(self.keys.imu, priority=zenoh.Priority.DATA_HIGH, express=True)
        self._status_pub = s.declare_publisher(self.keys.status, express=True)
        self._timing_pub = s.declare_publisher(self.keys.timing, express=True) if self.settings.publish_timing else None
        # Keep every declared entity referenced: a dropped liveliness subscriber is undeclared.
        self._subscribers = [
            s.liveliness().declare_subscriber(self.keys.alive_groundstation, self._on_groundstation, history=True),
            s.declare_subscriber(self.keys.estop, self._on_estop),
            s.declare_subscriber(self.keys.cmd, self._on_command),
        ]
        self._token = s.liveliness().declare_token(self.keys.alive_bridge)
        if self.imu_enabled:
            self._spawn("imu", self._imu_loop)

    def _spawn(self, name: str, target) -> None:
        t = threading.Thread(target=self._guard(target), name=f"bridge-{name}", daemon=True)
        self._threads.append(t)
        t.start()

    def _guard(self, target):
        def run() -> None:
            while not self._stop.is_set():
                try:
                    target()
                    return
                except Exception:  # a bug must not stop the failsafe: log, cut the fans, and run the loop again
                    log.exception("bridge thread %s failed; restarting it", threading.current_thread().name)
                    with self._lock:
                        self._failsafe_locked(BridgeState.TIMEOUT if self.state == BridgeState.ACTIVE else self.state)
                    self._stop.wait(0.1)

        return run

    @property
    def session(self) -> zenoh.Session | None:
        return self._session

    @property
    def estop_latched(self) -> bool:
        return self.gate.estop_latched

    @property
    def epoch(self) -> int | None:
        """The command epoch this bridge session flies now (None: none taken yet)."""
        return self.gate.epoch

    def wait(self, timeout: float | None = None) -> bool:
        """Block until `stop()` is called (True) or `timeout` passes (False)."""
        return self._stop.wait(timeout)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Stop the threads, send zeros, close the ports and the Zenoh session (in that order)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        with self._lock:
            self.gate.stop()
            self.state = BridgeState.STOPPING
            self.packet = self.zero_packet
            self._write_locked(self.zero_packet)
            self._close_motor_locked()
        try:
            if self._status_pub is not None:
                self._status_pub.put(encode_status(self.snapshot()))
        except Exception:  # the session may already be gone
            pass
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None

    # ================================================================== motor line
    def _open_motor_locked(self) -> bool:
        try:
            self._motor = serial.Serial(
                self.motor_port, self.settings.motor_baud, timeout=0, write_timeout=self.settings.motor_write_timeout_s,
                exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._motor = None
            self.counters.serial_errors += 1
            self._next_reopen = time.monotonic() + self.settings.reopen_interval_s
            self._warn("motor-open", "motor port %s: cannot open: %s", self.motor_port, exc)
            return False
        return True

    def _close_motor_locked(self) -> None:
        if self._motor is not None:
            try:
                self._motor.close()
            except Exception:
                pass
            self._motor = None

    def _write_locked(self, packet: bytes) -> bool:
        m = self._motor
        if m is None:
            return False
        try:
            m.write(packet)
        except (serial.SerialException, OSError) as exc:  # includes SerialTimeoutException
            self.counters.serial_errors += 1
            self._warn("motor-write", "motor port %s: write failed: %s; reopening", self.motor_port, exc)
            self._close_motor_locked()
            self._next_reopen = time.monotonic() + self.settings.reopen_interval_s
            return False
        self.counters.packets_written += 1
        self._resend_due = time.monotonic() + self.resend_period_s
        return True

    def _failsafe_locked(self, state: BridgeState) -> None:
        """Zeros to the motor board now, and a trip counted if the fans were flying."""
        if self.state == BridgeState.ACTIVE and state in _TRIP_INDEX:
            self.trips[_TRIP_INDEX[state]] += 1
            if state != BridgeState.DISARMED:  # a disarm is the station's deliberate stop, said as one by the caller
                log.warning("failsafe: %s (fans to zero)", state.name.lower())
        if self.state != BridgeState.STOPPING:
            self.state = state
        self.packet = self.zero_packet
        self._write_locked(self.zero_packet)

    def _stopped_on_purpose_locked(self, stop: StopReason) -> None:
        """A disarmed command: zeros now, and the station's reason kept (the status says it) and said once, so that a
        deliberate stop never reads as a lost link (those are `failsafe: timeout` / `ground station lost`)."""
        if stop != self.stop_reason or self.state == BridgeState.ACTIVE:
            level = logging.WARNING if self.state == BridgeState.ACTIVE else logging.INFO
            log.log(level, "fans stopped on purpose by the station: %s", stop.name.lower())
        self.stop_reason = stop
        self._failsafe_locked(BridgeState.DISARMED)

    def _motor_loop(self) -> None:
        next_status = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                if self.state == BridgeState.ACTIVE and self.last.valid_ns is not None:
                    if time.monotonic_ns() - self.last.valid_ns >= self.timeout_ns:
                        self._failsafe_locked(BridgeState.TIMEOUT)
                if self._motor is None and now >= self._next_reopen:
                    if self._open_motor_locked():
                        self.counters.serial_reopens += 1
                        log.info("motor port %s reopened", self.motor_port)
                        self._write_locked(self.packet)
                if now >= self._resend_due and not self._write_locked(self.packet):
                    self._resend_due = now + self.resend_period_s  # no port, or it failed: try again a period on
                wake = self._resend_due
                if self.state == BridgeState.ACTIVE and self.last.valid_ns is not None:
                    wake = min(wake, now + (self.last.valid_ns + self.timeout_ns - time.monotonic_ns()) * 1e-9)
                if self._motor is None:
                    wake = min(wake, self._next_reopen)
            if now >= next_status:
                self._publish_status()
                next_status += self.status_period_s
                if next_status < now:
                    next_status = now + self.status_period_s
            wake = min(wake, next_status)
            self._stop.wait(max(0.0, wake - time.monotonic()))

    # ================================================================== commands
    def _on_command(self, sample: zenoh.Sample) -> None:
        t_rx = time.monotonic_ns()
        try:
            _reason, timing = self._intake(sample.payload.to_bytes(), t_rx)
            if timing is not None and self._timing_pub is not None:  # after the packet is out, outside the lock
                self._timing_pub.put(encode_cmd_timing(timing))
        except Exception:
            log.exception("command handling failed")

    def handle_command(self, raw: bytes, t_rx_ns: int | None = None) -> RejectReason | None:
        """Judge one command payload and, if valid, write its packet. Returns the reject reason (None: applied)."""
        return self._intake(raw, time.monotonic_ns() if t_rx_ns is None else t_rx_ns)[0]

    def _intake(self, raw: bytes, t_rx: int) -> tuple[RejectReason | None, CommandTiming | None]:
        """The cap (for samples that do not look like the flying epoch's next command) and the gate's stateless
        checks outside the motor lock (a flood of junk never takes it), then the gate's judgement and the packet
        under it."""
        current = self.gate.looks_current(raw)
        with self._intake_lock:
            self.counters.received += 1
            admitted = current or self.rate_cap.admit(t_rx)
        if not admitted:
            self._refused(RejectReason.RATE_LIMITED)
            return RejectReason.RATE_LIMITED, None
        screened = self.gate.screen(raw)
        if isinstance(screened, RejectReason):
            self._refused(screened, size=len(raw))
            return screened, None
        timing = None
        with self._lock:
            verdict = self.gate.judge(screened, t_rx, self.gs_alive)
            if verdict.accepted:
                timing = self._apply_locked(screened, t_rx)
            elif verdict.cut_fans:
                self._stopped_on_purpose_locked(screened.stop)
        if verdict.epoch_taken:
            log.info("command epoch %08x taken: sequence restarts", screened.epoch)
        if verdict.estop_released:
            log.info("e-stop released by a disarmed command")
        if verdict.reason is not None:
            self._refused(verdict.reason, screened, settling=verdict.settling)
        return verdict.reason, timing

    def _apply_locked(self, cmd: Command, t_rx: int) -> CommandTiming | None:
        """An accepted command: mix, encode, write; its timing when the packet went out."""
        mix = self.mixer.mix(cmd.wrench)
        packet = self.encoder.encode(mix.duties)
        self.packet = packet
        self.state = BridgeState.ACTIVE
        self.stop_reason = StopReason.NONE  # flying: no stop to report
        self.last.valid_ns = t_rx
        self.last.seq = cmd.seq
        self.last.sender_ns = cmd.sender_time_ns
        self.last.saturation_scale = mix.scale
        self.counters.accepted += 1
        if not self._write_locked(packet):
            return None
        t_written = time.monotonic_ns()
        lat = t_written - t_rx
        self.latencies_ns.append(lat)
        self.last.latency_us = min(lat // 1000, NEVER_US - 1)
        return CommandTiming(cmd.seq, cmd.sender_time_ns, t_rx, t_written)

    def _refused(self, reason: RejectReason, cmd: Command | None = None, size: int = 0, settling: bool = False) -> None:
        """Count a refusal by reason, and say why in the log (rate-limited per reason)."""
        with self._intake_lock:
            self.rejected[reason] += 1
        template = _SETTLING_LOG if settling else _REFUSAL_LOG.get(reason)
        suppressed = None if template is None else self._warn.due("cmd-settling" if settling else _REFUSAL_KIND[reason])
        if template is None or suppressed is None:
            return
        log.warning(template.format(
            size=size, blimp=self.config.blimp.id, epoch=cmd.epoch if cmd else 0, seq=cmd.seq if cmd else 0,
            current=self.gate.epoch or 0, delay=self.settings.max_command_delay_s) + self._warn.suffix(suppressed))

    def _on_groundstation(self, sample: zenoh.Sample) -> None:
        try:
            alive = sample.kind == zenoh.SampleKind.PUT
            with self._lock:
                self.gs_alive = alive
                if not alive:
                    log.warning("ground station liveliness token gone")
                    if self.state == BridgeState.ACTIVE:
                        self._failsafe_locked(BridgeState.GROUNDSTATION_LOST)
                else:
                    log.info("ground station present")
        except Exception:
            log.exception("liveliness handling failed")

    def _on_estop(self, sample: zenoh.Sample) -> None:
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            with self._lock:
                self.counters.estops += 1
                self.gate.latch_estop()
                self._failsafe_locked(BridgeState.ESTOP)
            log.warning("e-stop received: fans off, latched until a disarmed command")
        except Exception:
            log.exception("e-stop handling failed")

    # ================================================================== status
    def snapshot(self) -> BridgeStatus:
        with self._lock:
            now = time.monotonic_ns()
            c = self.counters
            flags = 0
            if self._motor is not None:
                flags |= STATUS_FLAG_MOTOR_OPEN
            if self.imu_ok:
                flags |= STATUS_FLAG_IMU_OK
            if self.gs_alive:
                flags |= STATUS_FLAG_GROUNDSTATION_ALIVE
            if self.estop_latched:
                flags |= STATUS_FLAG_ESTOP_LATCHED
            if self.last.saturation_scale < 1.0:
                flags |= STATUS_FLAG_SATURATED
            if not self.secure:
                flags |= STATUS_FLAG_INSECURE
            if self.secure and self.links[2]:
                flags |= STATUS_FLAG_UNEXPECTED_PEER
            age = NEVER_US if self.last.valid_ns is None else min((now - self.last.valid_ns) // 1000, NEVER_US - 1)
            self._status_seq += 1
            return BridgeStatus(
                seq=self._status_seq, t_pub_ns=now, state=self.state, flags=flags, received=c.received,
                accepted=c.accepted, rejected=tuple(self.rejected), trips=tuple(self.trips),  # type: ignore[arg-type]
                serial_errors=c.serial_errors, serial_reopens=c.serial_reopens, imu_errors=c.imu_errors,
                imu_reinits=c.imu_reinits, imu_samples=c.imu_samples, packets_written=c.packets_written,
                epoch_changes=self.gate.epoch_changes, estops=c.estops, last_cmd_seq=self.last.seq, last_cmd_age_us=age,
                last_cmd_latency_us=self.last.latency_us, last_cmd_sender_time_ns=self.last.sender_ns,
                saturation_scale=self.last.saturation_scale, uptime_ms=(now - self._t0_ns) // 1_000_000,
                session_nonce=self.session_nonce, links=self.links, stop_reason=self.stop_reason,
            )

    def _count_links(self) -> None:
        """The session's links by the peer's role (certificate common name); a change is logged."""
        session = self._session
        if session is None:
            return
        names = tuple(sorted(n or "unauthenticated" for n in link_roles(session)))
        if names == self._link_names:
            return
        before = set(self._link_names)
        self._link_names = names
        expected = (GROUNDSTATION, DASHBOARD, ROUTER) if self.config.link.topology == "router" else (GROUNDSTATION, DASHBOARD)
        self.links = (names.count(GROUNDSTATION), names.count(DASHBOARD), sum(1 for n in names if n not in expected),
                      names.count(ROUTER) if ROUTER in expected else 0)
        for name in sorted(set(names) - before):
            if name in expected:
                log.info("link up: %s", name)
            elif self.secure:
                log.warning("link up: unexpected peer %s (a lab certificate; the ACL lets it put only e-stops)", name)
            else:
                log.warning("link up: an unauthenticated peer (link.security is insecure)")
        for name in sorted(before - set(names)):
            log.info("link down: %s", name)

    def _publish_status(self) -> None:
        try:
            self._count_links()
        except Exception as exc:  # the session may be closing
            self._warn("links", "cannot list the session's links: %s", exc)
        pub = self._status_pub
        if pub is None:
            return
        try:
            pub.put(encode_status(self.snapshot()))
        except Exception as exc:
            self._warn("status", "status publish failed: %s", exc)

    def latency_summary(self) -> dict:
        """Command received -> motor packet written, over every applied command (microseconds)."""
        lat = sorted(self.latencies_ns)
        if not lat:
            return {"n": 0}

        def q(p: float) -> float:
            return lat[min(len(lat) - 1, math.ceil(p * len(lat)) - 1)] / 1000.0

        return {"n": len(lat), "p50_us": q(0.5), "p90_us": q(0.9), "p99_us": q(0.99), "max_us": lat[-1] / 1000.0}

    # ================================================================== IMU
    def _imu_loop(self) -> None:
        b = self.settings
        period = 1.0 / b.imu_rate_hz
        gpio = GpioReset(b.imu_reset_gpio) if b.imu_reset_gpio is not None else None
        first_init = True
        while not self._stop.is_set():
            port = None
            try:
                port = serial.Serial(self.imu_port, b.imu_baud, timeout=b.imu_response_timeout_s, exclusive=True)
                drv = Bno055(port, retries=3, response_timeout_s=b.imu_response_timeout_s)
                drv.initialise(reset=True, boot_timeout_s=b.imu_boot_timeout_s, gpio=gpio)
                if not first_init:
                    self.counters.imu_reinits += 1
                first_init = False
                log.info("BNO055 on %s initialised (IMUPLUS)", self.imu_port)
                self._imu_read_loop(drv, period)
            except (Bno055Error, serial.SerialException, OSError) as exc:
                self.counters.imu_errors += 1
                self.imu_ok = False
                self._warn("imu", "BNO055 on %s: %s; retrying in %.1f s", self.imu_port, exc, b.imu_retry_s)
            finally:
                if port is not None:
                    try:
                        port.close()
                    except Exception:
                        pass
            self.imu_ok = False
            self._stop.wait(b.imu_retry_s)

    def _imu_read_loop(self, drv: Bno055, period: float) -> None:
        """Read and publish at `period` until `imu_max_failures` reads in a row fail (then return to re-init)."""
        fails = 0
        reinitialised = True
        next_t = time.monotonic()
        pub = self._imu_pub
        while not self._stop.is_set():
            t0 = time.monotonic_ns()
            try:
                sample = drv.read_sample()
            except Bno055Error as exc:
                fails += 1
                self.counters.imu_errors += 1
                self.imu_ok = False
                self._warn("imu-read", "BNO055 read failed (%d in a row): %s", fails, exc)
                if fails >= self.settings.imu_max_failures:
                    raise
            else:
                t1 = time.monotonic_ns()
                fails = 0
                self.imu_ok = True
                self.counters.imu_samples += 1
                qn = math.sqrt(sum(c * c for c in sample.quat))
                flags = (IMU_FLAG_REINITIALISED if reinitialised else 0) | (IMU_FLAG_QUAT_INVALID if abs(qn - 1.0) > 0.05 else 0)
                reinitialised = False
                self._imu_seq += 1
                packet = ImuPacket(
                    seq=self._imu_seq, t_read_ns=(t0 + t1) // 2, t_pub_ns=0,
                    gyro=self.frames.vector_to_body(sample.gyro),
                    quat=self.frames.quat_to_ned(sample.quat) if qn > 0 else (1.0, 0.0, 0.0, 0.0),
                    accel=self.frames.vector_to_body(sample.lin_acc),
                    calib=sample.calib, sys_status=sample.sys_status, flags=flags,
                )
                if pub is not None:
                    try:
                        pub.put(encode_imu(_with_pub_time(packet)))
                    except Exception as exc:
                        self._warn("imu-pub", "IMU publish failed: %s", exc)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # a stall (failed reads): restart the schedule
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0:
                self._stop.wait(delay)


def _with_pub_time(p: ImuPacket) -> ImuPacket:
    return ImuPacket(
        seq=p.seq, t_read_ns=p.t_read_ns, t_pub_ns=time.monotonic_ns(), gyro=p.gyro, quat=p.quat, accel=p.accel,
        calib=p.calib, sys_status=p.sys_status, flags=p.flags,
    )
