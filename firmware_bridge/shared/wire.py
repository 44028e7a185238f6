"""Zenoh payloads between the ground station and the bridge: versioned, little-endian, fixed size.

Every payload starts with a version byte (the command is at version 2, which added its authentication and the
bridge's session nonce; the status at 3, which added the delayed and rate-limited counters; the others are at 1);
a decoder accepts exactly its own size and version and raises a `WireError` subclass for anything else. Times are
`time.monotonic_ns()` of the process named in the field (the sender's clock for the command, the bridge's for IMU
and status); the clocks of two machines are not compared, except through echoes
(`BridgeStatus.last_cmd_sender_time_ns` is the command's own time sent back,
so the ground station measures a round trip on its own clock).

| payload | key | size | encode | decode |
|---|---|---|---|---|
| command | blimp/<id>/cmd | 64 | `encode_command` | `decode_command` -> `Command` |
| IMU sample | blimp/<id>/imu | 64 | `encode_imu` | `decode_imu` -> `ImuPacket` |
| bridge status | blimp/<id>/bridge/status | 168 | `encode_status` | `decode_status` -> `BridgeStatus` |
| e-stop | blimp/<id>/estop | 16 | `encode_estop` | `decode_estop` -> `EStop` |
| command timing | blimp/<id>/bridge/timing | 32 | `encode_cmd_timing` | `decode_cmd_timing` -> `CommandTiming` |

The byte-by-byte layouts are in docs/wire-formats.md (kept equal to the struct formats below by a test).
Commands are authenticated (`CommandAuth`): HMAC-SHA256, truncated to 16 bytes, over the whole command under the
blimp's command secret, with the bridge's session nonce inside the command (docs/security.md).

No numpy: this module runs on the Pi and is imported by the ground station.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
import time
from dataclasses import dataclass, field
from enum import IntEnum

VERSION = 1  # IMU, e-stop, command timing
COMMAND_VERSION = 3  # 2: + the bridge's session nonce and a MAC; 3: + why a disarmed command stops the fans
STATUS_VERSION = 4  # 2: + authentication reject reasons, session nonce, links by role, insecure flag; 3: + delayed,
# rate limited; 4: + the stop reason of the last disarmed command


class WireError(ValueError):
    """A payload that cannot be decoded (or a value that cannot be encoded)."""


class WireSizeError(WireError):
    """The payload does not have the fixed size of its kind."""


class WireVersionError(WireError):
    """The payload's version byte is not one this code speaks."""


class WireValueError(WireError):
    """A field is out of range (encode), or a reserved field is not zero (decode)."""


def _check_size(data: bytes, st: struct.Struct, what: str, version: int = VERSION) -> None:
    if len(data) != st.size:
        raise WireSizeError(f"{what}: expected {st.size} bytes, got {len(data)}")
    if data[0] != version:
        raise WireVersionError(f"{what}: version {data[0]} is not supported (this code speaks version {version})")


def _u32(value: int, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 0xFFFFFFFF:
        raise WireValueError(f"{name} must be an integer 0..2^32-1, got {value!r}")
    return value


def _u64(value: int, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 0xFFFFFFFFFFFFFFFF:
        raise WireValueError(f"{name} must be an integer 0..2^64-1, got {value!r}")
    return value


def _f32(value: float, name: str, allow_non_finite: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise WireValueError(f"{name} must be a number, got {value!r}") from None
    if not allow_non_finite and not math.isfinite(v):
        raise WireValueError(f"{name} must be finite, got {v!r}")
    if math.isfinite(v) and abs(v) > 3.4e38:
        raise WireValueError(f"{name} does not fit a float32: {v!r}")
    return v


# --------------------------------------------------------------------------------------------- command
CMD_FLAG_ARMED = 0x01
CMD_FLAGS_KNOWN = CMD_FLAG_ARMED


class StopReason(IntEnum):
    """Why a disarmed command stops the fans: the station says it on purpose, so that a bridge (and whoever reads
    its status) tells a deliberate stop from a lost link (a timeout, the station's token gone). 0 on an armed
    command."""

    NONE = 0  # an armed command; or a station that does not say
    IDLE = 1  # not armed yet (before the flight)
    LANDED = 2  # the landing ramp reached zero
    DISARMED = 3  # an operator's disarm (or a reset after an abort)
    ABORTED = 4  # the station's supervisor aborted (its reason is in the flight log)
    ESTOP = 5  # an e-stop (latched at the station)


# version u8, flags u8, stop u16 (StopReason of a disarmed command, 0 when armed), epoch u32, seq u32, reserved u32,
# sender_time_ns u64, fx fy fz tau_z f32,
# nonce u64 (the bridge's session nonce, from its status), mac 16 bytes (HMAC-SHA256 of bytes 0..47, truncated)
COMMAND = struct.Struct("<BBHIIIQ4fQ16s")
assert COMMAND.size == 64
MAC_SIZE = 16
MAC_OFFSET = COMMAND.size - MAC_SIZE
NO_MAC = bytes(MAC_SIZE)


@dataclass(frozen=True, slots=True)
class Command:
    """A wrench command from the ground station (body FRD at the gondola; N, N m; fz < 0 is up)."""

    seq: int
    fx: float
    fy: float
    fz: float
    tau_z: float
    armed: bool = True
    sender_time_ns: int = 0
    epoch: int = 0  # chosen at random by each ground-station process; a new epoch restarts the sequence
    nonce: int = 0  # the bridge session this command is meant for (0: not known; an insecure link)
    mac: bytes = NO_MAC
    stop: StopReason = StopReason.NONE  # why a disarmed command stops the fans

    @property
    def wrench(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.fz, self.tau_z)

    @property
    def flags(self) -> int:
        return CMD_FLAG_ARMED if self.armed else 0

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.fx, self.fy, self.fz, self.tau_z))


def new_epoch() -> int:
    """A random non-zero epoch for a ground-station process (use one per process start, with seq from 1)."""
    return int.from_bytes(os.urandom(4), "little") or 1


def new_session_nonce() -> int:
    """A random non-zero 64-bit nonce for a bridge process (one per start; it is in every status it publishes)."""
    return int.from_bytes(os.urandom(8), "little") or 1


class CommandAuth:
    """The MAC of blimp `blimp_id`'s commands under its command secret (the station signs, the bridge verifies).

    mac = HMAC-SHA256(secret, "GT-MAB command v2" 0x00 blimp_id 0x00 || command bytes 0..47)[:16]: the whole command
    but the MAC itself, so the armed flag, epoch, seq, time, wrench and the bridge's session nonce are all covered;
    the blimp id keeps a command for one blimp from being valid for another even under the same secret.
    """

    def __init__(self, secret: bytes, blimp_id: str) -> None:
        if len(secret) < 16:
            raise ValueError("a command secret needs at least 16 bytes")
        self.blimp_id = blimp_id
        self._base = hmac.new(secret, b"GT-MAB command v2\x00" + blimp_id.encode() + b"\x00", hashlib.sha256)

    def mac(self, body: bytes) -> bytes:
        h = self._base.copy()
        h.update(body)
        return h.digest()[:MAC_SIZE]

    def sign(self, payload: bytes) -> bytes:
        """`payload` (a command, MAC field ignored) with its MAC filled in."""
        body = payload[:MAC_OFFSET]
        return body + self.mac(body)

    def verify(self, payload: bytes) -> bool:
        """True when `payload` is a command of the right size whose MAC is right (constant-time compare)."""
        if len(payload) != COMMAND.size:
            return False
        return hmac.compare_digest(self.mac(payload[:MAC_OFFSET]), payload[MAC_OFFSET:])


def encode_command(
    seq: int,
    fx: float,
    fy: float,
    fz: float,
    tau_z: float,
    *,
    armed: bool = True,
    sender_time_ns: int | None = None,
    epoch: int = 0,
    nonce: int = 0,
    auth: CommandAuth | None = None,
    allow_non_finite: bool = False,
    stop: StopReason = StopReason.NONE,
) -> bytes:
    """64 bytes for blimp/<id>/cmd. `sender_time_ns` defaults to `time.monotonic_ns()` now.

    `nonce`: the bridge's session nonce (its status); `auth`: signs the command (without it the MAC is zero, which
    only a bridge on an insecure link accepts). Non-finite values raise `WireValueError` unless `allow_non_finite`
    (tests of the bridge's rejection). `stop`: why a disarmed command stops the fans (an armed one has none).
    """
    t = time.monotonic_ns() if sender_time_ns is None else sender_time_ns
    if armed and stop != StopReason.NONE:
        raise WireValueError(f"command: an armed command has no stop reason, got {StopReason(stop).name}")
    payload = COMMAND.pack(
        COMMAND_VERSION,
        CMD_FLAG_ARMED if armed else 0,
        int(stop),
        _u32(epoch, "epoch"),
        _u32(seq, "seq"),
        0,
        _u64(t, "sender_time_ns"),
        _f32(fx, "fx", allow_non_finite),
        _f32(fy, "fy", allow_non_finite),
        _f32(fz, "fz", allow_non_finite),
        _f32(tau_z, "tau_z", allow_non_finite),
        _u64(nonce, "nonce"),
        NO_MAC,
    )
    return payload if auth is None else auth.sign(payload)


def decode_command(data: bytes | bytearray | memoryview) -> Command:
    """Decode a command (values are not judged here, nor the MAC: the bridge checks both)."""
    raw = bytes(data)
    _check_size(raw, COMMAND, "command", COMMAND_VERSION)
    _v, flags, stop, epoch, seq, res1, t, fx, fy, fz, tz, nonce, mac = COMMAND.unpack(raw)
    if flags & ~CMD_FLAGS_KNOWN or res1:
        raise WireValueError(f"command: unknown flag bits 0x{flags & ~CMD_FLAGS_KNOWN:02X} or reserved fields not zero")
    armed = bool(flags & CMD_FLAG_ARMED)
    if stop not in _STOP_REASONS or (armed and stop):
        raise WireValueError(f"command: stop reason {stop} unknown, or on an armed command")
    return Command(seq=seq, fx=fx, fy=fy, fz=fz, tau_z=tz, armed=armed, sender_time_ns=t, epoch=epoch,
                   nonce=nonce, mac=mac, stop=StopReason(stop))


_STOP_REASONS = frozenset(int(r) for r in StopReason)


# --------------------------------------------------------------------------------------------- IMU
IMU_FLAG_REINITIALISED = 0x01  # first sample after the BNO055 was (re)initialised
IMU_FLAG_QUAT_INVALID = 0x02  # quaternion far from unit norm (fusion not running yet); do not use it
IMU_FLAGS_KNOWN = IMU_FLAG_REINITIALISED | IMU_FLAG_QUAT_INVALID

# version u8, flags u8, calib u8, sys_status u8, seq u32, t_read_ns u64, t_pub_ns u64,
# gyro xyz f32 (rad/s, body), quat wxyz f32 (body->NED), lin acc xyz f32 (m/s^2, body)
IMU = struct.Struct("<BBBBIQQ3f4f3f")
assert IMU.size == 64


@dataclass(frozen=True, slots=True)
class ImuPacket:
    """One BNO055 sample rotated into the body frame (FRD).

    `t_read_ns`: bridge monotonic time at the middle of the register read; `t_pub_ns`: just before publishing.
    `quat`: (w, x, y, z), body -> NED, heading relative to the BNO055's start (IMUPLUS has no magnetometer).
    `calib`: the BNO055 CALIB_STAT byte (sys << 6 | gyr << 4 | acc << 2 | mag, each 0..3).
    `sys_status`: the BNO055 SYS_STATUS byte (5 = fusion running).
    """

    seq: int
    t_read_ns: int
    t_pub_ns: int
    gyro: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    accel: tuple[float, float, float]
    calib: int = 0
    sys_status: int = 0
    flags: int = 0

    @property
    def reinitialised(self) -> bool:
        return bool(self.flags & IMU_FLAG_REINITIALISED)

    @property
    def quat_valid(self) -> bool:
        return not self.flags & IMU_FLAG_QUAT_INVALID

    @property
    def calib_gyro(self) -> int:
        return (self.calib >> 4) & 3

    @property
    def calib_sys(self) -> int:
        return (self.calib >> 6) & 3

    @property
    def calib_accel(self) -> int:
        return (self.calib >> 2) & 3


def encode_imu(p: ImuPacket) -> bytes:
    """64 bytes for blimp/<id>/imu."""
    if len(p.gyro) != 3 or len(p.quat) != 4 or len(p.accel) != 3:
        raise WireValueError("imu: gyro and accel need 3 values, quat 4")
    for name, v in (("calib", p.calib), ("sys_status", p.sys_status), ("flags", p.flags)):
        if not isinstance(v, int) or not 0 <= v <= 255:
            raise WireValueError(f"imu: {name} must be a byte, got {v!r}")
    return IMU.pack(
        VERSION, p.flags, p.calib, p.sys_status, _u32(p.seq, "seq"), _u64(p.t_read_ns, "t_read_ns"), _u64(p.t_pub_ns, "t_pub_ns"),
        *(_f32(v, "gyro") for v in p.gyro), *(_f32(v, "quat") for v in p.quat), *(_f32(v, "accel") for v in p.accel),
    )


def decode_imu(data: bytes | bytearray | memoryview) -> ImuPacket:
    raw = bytes(data)
    _check_size(raw, IMU, "imu")
    v = IMU.unpack(raw)
    _ver, flags, calib, sys_status, seq, t_read, t_pub = v[:7]
    if flags & ~IMU_FLAGS_KNOWN:
        raise WireValueError(f"imu: unknown flag bits 0x{flags & ~IMU_FLAGS_KNOWN:02X}")
    return ImuPacket(
        seq=seq, t_read_ns=t_read, t_pub_ns=t_pub, gyro=tuple(v[7:10]), quat=tuple(v[10:14]), accel=tuple(v[14:17]),
        calib=calib, sys_status=sys_status, flags=flags,
    )


# --------------------------------------------------------------------------------------------- bridge status
class BridgeState(IntEnum):
    """What the bridge sends to the motor board now."""

    STARTING = 0  # no valid command since start: zeros
    ACTIVE = 1  # the last valid command's packet
    TIMEOUT = 2  # failsafe: no valid command for command_timeout_s: zeros
    GROUNDSTATION_LOST = 3  # failsafe: the ground station's liveliness token went away: zeros
    DISARMED = 4  # the ground station disarmed: zeros
    ESTOP = 5  # latched e-stop: zeros until a disarmed command, then armed ones
    STOPPING = 6  # shutting down: zeros


class RejectReason(IntEnum):
    """Why a command was not applied (one counter each in the status)."""

    MALFORMED = 0  # wrong size, version, flags or reserved bytes
    NOT_FINITE = 1
    OVER_LIMIT = 2  # |f| > max_force_n or |tau_z| > max_torque_nm
    STALE = 3  # seq not newer than the newest seen in this epoch
    DISARMED = 4  # armed flag clear (the bridge disarms)
    ESTOP = 5  # e-stop latched
    NO_GROUNDSTATION = 6  # the ground station's liveliness token is absent
    # on a secured link (link.security: tls) only:
    BAD_MAC = 7  # the MAC is missing or wrong: not made with this blimp's command secret
    BAD_NONCE = 8  # not this bridge session's nonce: a recording from before the bridge (re)started, or a station that lags
    EPOCH_REUSED = 9  # an epoch this bridge session saw before and left: a replay of an earlier station's stream
    EPOCH_BUSY = 10  # a new epoch while another one is commanding: a second station, refused until the first is silent
    # status version 3, on either link:
    DELAYED = 11  # older than its epoch's learnt clock offset plus bridge.max_command_delay_s: held back on the way
    # (or armed within bridge.epoch_hold_s of its epoch's first command: too early to judge its delay)
    RATE_LIMITED = 12  # over bridge.max_command_rate_hz: dropped before it was read (a flood)


N_REASONS = len(RejectReason)

STATUS_FLAG_MOTOR_OPEN = 0x01
STATUS_FLAG_IMU_OK = 0x02
STATUS_FLAG_GROUNDSTATION_ALIVE = 0x04
STATUS_FLAG_ESTOP_LATCHED = 0x08
STATUS_FLAG_SATURATED = 0x10  # the last applied command was scaled into the fan envelope
STATUS_FLAG_INSECURE = 0x20  # link.security is insecure: no TLS, no access control, commands not authenticated
STATUS_FLAG_UNEXPECTED_PEER = 0x40  # a link to a peer that is neither the ground station nor a dashboard (nor its router)
NEVER_US = 0xFFFFFFFF

# version u8, state u8, flags u8, stop u8 (StopReason of the last disarmed command taken), seq u32, t_pub_ns u64,
# received u32, accepted u32, rejected[13] u32, trips[4] u32 (timeout, gs lost, disarm, estop),
# serial_errors u32, serial_reopens u32, imu_errors u32, imu_reinits u32, imu_samples u32, packets_written u32,
# epoch_changes u32, estops u32, last_cmd_seq u32, last_cmd_age_us u32, last_cmd_latency_us u32,
# last_cmd_sender_time_ns u64, saturation_scale f32, uptime_ms u32,
# session_nonce u64, links u8 x 4 (groundstation, dashboard, other, router), reserved u32
STATUS = struct.Struct("<BBBBIQ" + "II" + "13I" + "4I" + "7I" + "4I" + "Q" + "f" + "I" + "Q" + "4B" + "I")
assert STATUS.size == 168, STATUS.size

TRIP_CAUSES = ("timeout", "groundstation_lost", "disarm", "estop")
AUTH_REASONS = (RejectReason.BAD_MAC, RejectReason.BAD_NONCE, RejectReason.EPOCH_REUSED, RejectReason.EPOCH_BUSY)
# The router's count took the reserved byte after "other": a bridge on a direct link writes 0 there, as before, so
# an older station still decodes its status; through a router an older station could not work anyway (its ACL has
# no router subject).
LINK_ROLES = ("groundstation", "dashboard", "other", "router")


@dataclass(frozen=True, slots=True)
class BridgeStatus:
    """The bridge's counters and failsafe state (blimp/<id>/bridge/status, a few Hz)."""

    seq: int = 0
    t_pub_ns: int = 0
    state: BridgeState = BridgeState.STARTING
    flags: int = 0
    received: int = 0  # every sample on blimp/<id>/cmd
    accepted: int = 0
    rejected: tuple[int, ...] = (0,) * N_REASONS  # indexed by RejectReason
    trips: tuple[int, int, int, int] = (0, 0, 0, 0)  # failsafe trips (from ACTIVE) by TRIP_CAUSES
    serial_errors: int = 0  # motor-line open/write failures
    serial_reopens: int = 0
    imu_errors: int = 0  # failed or missing BNO055 responses
    imu_reinits: int = 0
    imu_samples: int = 0
    packets_written: int = 0
    epoch_changes: int = 0
    estops: int = 0  # e-stop messages received
    last_cmd_seq: int = 0
    last_cmd_age_us: int = NEVER_US  # since the last valid command was received; NEVER_US: none yet
    last_cmd_latency_us: int = NEVER_US  # that command: received -> motor packet written
    last_cmd_sender_time_ns: int = 0  # that command's sender_time_ns, echoed
    saturation_scale: float = 1.0
    uptime_ms: int = 0
    session_nonce: int = 0  # this bridge process's nonce: commands must carry it (a secured link)
    links: tuple[int, int, int, int] = (0, 0, 0, 0)  # Zenoh links now, by the peer's role: LINK_ROLES
    stop_reason: StopReason = StopReason.NONE  # why the station stopped the fans (its last disarmed command's; NONE
    # while an armed command flies)

    def rejected_by(self, reason: RejectReason) -> int:
        return self.rejected[int(reason)]

    @property
    def failsafe(self) -> bool:
        return self.state != BridgeState.ACTIVE

    @property
    def trips_total(self) -> int:
        return sum(self.trips)

    @property
    def last_cmd_age_s(self) -> float | None:
        return None if self.last_cmd_age_us == NEVER_US else self.last_cmd_age_us * 1e-6

    @property
    def motor_open(self) -> bool:
        return bool(self.flags & STATUS_FLAG_MOTOR_OPEN)

    @property
    def imu_ok(self) -> bool:
        return bool(self.flags & STATUS_FLAG_IMU_OK)

    @property
    def groundstation_alive(self) -> bool:
        return bool(self.flags & STATUS_FLAG_GROUNDSTATION_ALIVE)

    @property
    def estop_latched(self) -> bool:
        return bool(self.flags & STATUS_FLAG_ESTOP_LATCHED)

    @property
    def insecure(self) -> bool:
        return bool(self.flags & STATUS_FLAG_INSECURE)

    @property
    def unexpected_peer(self) -> bool:
        return bool(self.flags & STATUS_FLAG_UNEXPECTED_PEER)

    @property
    def rejected_auth(self) -> int:
        """Commands refused by the authentication checks (MAC, nonce, epoch)."""
        return sum(self.rejected[int(r)] for r in AUTH_REASONS)


def _sat32(v: int) -> int:
    return min(max(int(v), 0), 0xFFFFFFFF)


def _sat8(v: int) -> int:
    return min(max(int(v), 0), 0xFF)


def encode_status(s: BridgeStatus) -> bytes:
    """168 bytes for blimp/<id>/bridge/status (counters saturate at 2^32-1, link counts at 255)."""
    if len(s.rejected) != N_REASONS or len(s.trips) != 4 or len(s.links) != len(LINK_ROLES):
        raise WireValueError(f"status: expected {N_REASONS} reject counters, 4 trip counters and {len(LINK_ROLES)} link counts")
    return STATUS.pack(
        STATUS_VERSION, int(s.state), s.flags & 0xFF, int(s.stop_reason), _sat32(s.seq), _u64(s.t_pub_ns, "t_pub_ns"),
        _sat32(s.received), _sat32(s.accepted), *(_sat32(v) for v in s.rejected), *(_sat32(v) for v in s.trips),
        _sat32(s.serial_errors), _sat32(s.serial_reopens), _sat32(s.imu_errors), _sat32(s.imu_reinits),
        _sat32(s.imu_samples), _sat32(s.packets_written), _sat32(s.epoch_changes),
        _sat32(s.estops), _sat32(s.last_cmd_seq), _sat32(s.last_cmd_age_us), _sat32(s.last_cmd_latency_us),
        _u64(s.last_cmd_sender_time_ns, "last_cmd_sender_time_ns"), _f32(s.saturation_scale, "saturation_scale"),
        _sat32(s.uptime_ms), _u64(s.session_nonce, "session_nonce"), *(_sat8(v) for v in s.links), 0,
    )


def decode_status(data: bytes | bytearray | memoryview) -> BridgeStatus:
    raw = bytes(data)
    _check_size(raw, STATUS, "status", STATUS_VERSION)
    v = STATUS.unpack(raw)
    _ver, state, flags, stop, seq, t_pub = v[:6]
    if stop not in _STOP_REASONS:
        raise WireValueError(f"status: unknown stop reason {stop}")
    try:
        st = BridgeState(state)
    except ValueError:
        raise WireValueError(f"status: unknown state {state}") from None
    i = 6
    received, accepted = v[i], v[i + 1]
    i += 2
    rejected = tuple(v[i:i + N_REASONS])
    i += N_REASONS
    trips = tuple(v[i:i + 4])
    i += 4
    (serial_errors, serial_reopens, imu_errors, imu_reinits, imu_samples, packets_written, epoch_changes) = v[i:i + 7]
    i += 7
    estops, last_seq, age_us, lat_us = v[i:i + 4]
    i += 4
    sender_t, scale, uptime = v[i], v[i + 1], v[i + 2]
    i += 3
    nonce, links, res = v[i], tuple(v[i + 1:i + 5]), v[i + 5]
    if res:
        raise WireValueError("status: reserved field not zero")
    return BridgeStatus(
        seq=seq, t_pub_ns=t_pub, state=st, flags=flags, received=received, accepted=accepted, rejected=rejected,
        trips=trips, serial_errors=serial_errors, serial_reopens=serial_reopens, imu_errors=imu_errors,
        imu_reinits=imu_reinits, imu_samples=imu_samples, packets_written=packets_written, epoch_changes=epoch_changes,
        estops=estops, last_cmd_seq=last_seq, last_cmd_age_us=age_us, last_cmd_latency_us=lat_us,
        last_cmd_sender_time_ns=sender_t, saturation_scale=scale, uptime_ms=uptime, session_nonce=nonce,
        links=links, stop_reason=StopReason(stop),
    )


# --------------------------------------------------------------------------------------------- e-stop
class EStopSource(IntEnum):
    UNKNOWN = 0
    GROUNDSTATION = 1
    DASHBOARD = 2
    OPERATOR = 3  # a person with a button / script
    BRIDGE = 4


# version u8, source u8, reason u16, seq u32, sender_time_ns u64
ESTOP = struct.Struct("<BBHIQ")
assert ESTOP.size == 16


@dataclass(frozen=True, slots=True)
class EStop:
    """An emergency stop. Any sample on blimp/<id>/estop stops the fans, even one that does not decode."""

    source: EStopSource = EStopSource.UNKNOWN
    reason: int = 0  # free code of the sender (0: unspecified)
    seq: int = 0
    sender_time_ns: int = field(default=0)


def encode_estop(source: EStopSource | int = EStopSource.UNKNOWN, reason: int = 0, seq: int = 0,
                 sender_time_ns: int | None = None) -> bytes:
    """16 bytes for blimp/<id>/estop."""
    if not 0 <= int(source) <= 255 or not 0 <= reason <= 0xFFFF:
        raise WireValueError("estop: source must be a byte and reason 0..65535")
    t = time.monotonic_ns() if sender_time_ns is None else sender_time_ns
    return ESTOP.pack(VERSION, int(source), reason, _u32(seq, "seq"), _u64(t, "sender_time_ns"))


def decode_estop(data: bytes | bytearray | memoryview) -> EStop:
    raw = bytes(data)
    _check_size(raw, ESTOP, "estop")
    _v, source, reason, seq, t = ESTOP.unpack(raw)
    try:
        src = EStopSource(source)
    except ValueError:
        src = EStopSource.UNKNOWN
    return EStop(source=src, reason=reason, seq=seq, sender_time_ns=t)


# --------------------------------------------------------------------------------------------- command timing
# version u8, reserved u8 u16, seq u32, sender_time_ns u64 (the command's own), received_ns u64, written_ns u64
# (both on the bridge's clock): one per applied command, so the ground station can measure each stage.
CMD_TIMING = struct.Struct("<BBHIQQQ")
assert CMD_TIMING.size == 32


@dataclass(frozen=True, slots=True)
class CommandTiming:
    """When the bridge received an applied command and wrote its motor packet (bridge clock, ns)."""

    seq: int
    sender_time_ns: int
    received_ns: int
    written_ns: int


def encode_cmd_timing(t: CommandTiming) -> bytes:
    """32 bytes for blimp/<id>/bridge/timing."""
    return CMD_TIMING.pack(VERSION, 0, 0, _u32(t.seq, "seq"), _u64(t.sender_time_ns, "sender_time_ns"),
                           _u64(t.received_ns, "received_ns"), _u64(t.written_ns, "written_ns"))


def decode_cmd_timing(data: bytes | bytearray | memoryview) -> CommandTiming:
    raw = bytes(data)
    _check_size(raw, CMD_TIMING, "command timing")
    _v, r0, r1, seq, sent, rx, wr = CMD_TIMING.unpack(raw)
    if r0 or r1:
        raise WireValueError("command timing: reserved fields not zero")
    return CommandTiming(seq, sent, rx, wr)
