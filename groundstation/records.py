"""Every record the system writes or sends, defined once: the flight log's records, the telemetry message and the
operator's requests, with the word lists (string enums) they use.

Each record is a frozen dataclass. Log records carry their channel name (`CHANNEL`) and convert to and from their
logged form (`to_log()` -> a JSON-able dict, `from_log(dict)`); the telemetry message and operator requests
convert to and from their wire form (`to_wire()` -> JSON bytes, `from_wire(bytes)`). Decoding is tolerant by
design: a record from an older log, or a message from another version of a program, may lack keys or carry
values of the wrong type; each such value becomes the field's default (None for optional fields), so a reader
never crashes on a record that decoded but is not exactly what it expected. A payload that is not a record at
all (not JSON, wrong version) raises `RecordError`.

The logged form of every record is the same as the dict literals flight logs of format version 1 held, so old
logs read back unchanged (tests/unit/test_records.py reads a log committed before this module existed).

Enums are `StrEnum`: a member equals its string ("flying" == SafetyState.FLYING), so JSON and old logs need no
translation.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from functools import cache
from operator import attrgetter
from typing import Any, ClassVar, TypeVar, get_args, get_origin, get_type_hints

import orjson

R = TypeVar("R")


class RecordError(ValueError):
    """A payload that is not a record of the expected kind and version."""


# =============================================================================================== word lists
class SafetyState(StrEnum):
    """The safety supervisor's state (docs/safety.md)."""

    DISARMED = "disarmed"
    ARMED = "armed"
    FLYING = "flying"
    LANDING = "landing"
    ABORTED = "aborted"


ACTIVE_STATES = frozenset({SafetyState.ARMED, SafetyState.FLYING, SafetyState.LANDING})
"""The states in which the fans may run."""


class CbfStatus(StrEnum):
    """What the controller's safety filter did on one tick (docs/controller.md)."""

    NONE = "none"  # the controller has no safety filter
    INACTIVE = "inactive"  # the nominal command satisfied every row: no QP needed
    SOLVED = "solved"
    INFEASIBLE_RELAXED = "infeasible_relaxed"
    SOLVER_FAILED = "solver_failed"
    CONTROLLER_ERROR = "controller_error"  # the controller raised (the runtime assurance's backup flies on, or it aborts)


ENGAGED_STATUSES = frozenset({CbfStatus.SOLVED, CbfStatus.INFEASIBLE_RELAXED, CbfStatus.SOLVER_FAILED})
"""Statuses in which the safety filter ran and shaped the command."""


class ControllerKind(StrEnum):
    FBL_CBF = "fbl-cbf"  # the paper's FBL + HOCBF
    FBL = "fbl"  # feedback linearization alone
    LQR = "lqr"  # the LQR baseline
    NMPC = "nmpc"  # the paper's nonlinear MPC (IPOPT)
    NMPC_RTI = "nmpc-rti"  # its real-time-iteration variant


class SolverStatus(StrEnum):
    """Which rung of an optimisation-based controller's deadline ladder produced the command (docs/controller.md)."""

    SOLVED = "solved"  # a fresh solution within the budget
    OVERRUN_SHIFTED = "overrun_shifted"  # the solve overran: the previous plan's shifted input went out
    FAILED_SHIFTED = "failed_shifted"  # the solve failed: likewise
    OVERRUN_HOLD = "overrun_hold"  # no usable plan left: the hold command (LQR or zeros)
    FAILED_HOLD = "failed_hold"


class TrajectoryKind(StrEnum):
    LINE = "line"
    HELIX = "helix"
    SAWTOOTH = "sawtooth"
    SWAP = "swap"  # a fleet crossing through its centre (groundstation.fleet.member_trajectory)
    BREAKOUT = "breakout"  # straight at a wall and past it (the runtime assurance's test)
    SWING = "swing"  # identification: pitch and roll swing tests (steps at hover, then free ringing)
    SYSID = "sysid"  # identification: a multi-sine in x, y, z and yaw


class ReferencePhase(StrEnum):
    """Where a blimp is in its flight plan (`Reference.phase`, the telemetry's plan phase)."""

    TRACK = "track"  # the trajectory is moving
    SETTLE = "settle"  # holding the trajectory's end point
    DONE = "done"  # the trajectory and its settle are over: the blimp lands
    HOLD = "hold"  # holding the start pose (armed, before the trajectory starts)
    IDLE = "idle"  # no reference (disarmed; telemetry only)


class EventKind(StrEnum):
    """Kinds of "event" records."""

    TRANSITION = "transition"  # the supervisor changed state (the record's state is the new one)
    ESTOP = "estop"
    OPERATOR = "operator"  # an operator request arrived
    BRIDGE_ALIVE = "bridge_alive"
    BRIDGE_LOST = "bridge_lost"
    SYNC = "sync"  # the loop's phase lock to the camera
    ARM_TIMEOUT = "arm_timeout"
    SEPARATION = "separation"  # a fleet: two blimps closer than fleet.breach_m (both aborted), or the fleet's abort
    RTA = "rta"  # the runtime assurance switched to the backup or back to the nominal controller (the reason says why)


class RtaMode(StrEnum):
    """Which controller the runtime assurance lets through (groundstation.control.rta)."""

    NOMINAL = "nominal"
    BACKUP = "backup"


class OperatorAction(StrEnum):
    ARM = "arm"
    DISARM = "disarm"
    RESET = "reset"
    LAND = "land"


class RatesSource(StrEnum):
    IMU = "imu"
    MOCAP = "mocap"


# =============================================================================================== plain forms
def to_plain(value: Any) -> Any:
    """A record (or anything inside one) as plain JSON-able data: dataclasses -> dicts, enums -> their strings,
    tuples -> lists. Floats are kept as they are (NaN included)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _encoder(type(value), False)(value)
    return _plain_any(value, False)


def _plain_any(value: Any, strict: bool) -> Any:
    """to_plain for a value of no declared type (the slow, general path); `strict`: non-finite floats -> None."""
    if isinstance(value, float):
        return None if strict and not math.isfinite(value) else value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _encoder(type(value), strict)(value)
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return [_plain_any(v, strict) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain_any(v, strict) for k, v in value.items()}
    tolist = getattr(value, "tolist", None)  # a numpy value that slipped in
    if callable(tolist):
        return _plain_any(tolist(), strict)
    return value


def _build_encoder(tp: Any, strict: bool) -> Callable[[Any], Any]:
    """A function value of declared type `tp` -> its plain form (built once per type: telemetry is encoded 20 times
    a second, and a generic walk over ~120 values costs about a millisecond)."""
    origin, args = get_origin(tp), get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            return lambda v: _plain_any(v, strict)
        encode = _encoder(inner[0], strict)
        return lambda v: None if v is None else encode(v)
    if tp is float:
        if strict:
            return lambda v: v if v is None or math.isfinite(v) else None
        return lambda v: v
    if tp in (int, bool, str):
        return lambda v: v
    if isinstance(tp, type) and issubclass(tp, Enum):
        return lambda v: v.value if isinstance(v, Enum) else v
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        if args[0] in (int, str, bool) or (args[0] is float and not strict):
            return list
        item = _encoder(args[0], strict)
        return lambda v: [item(x) for x in v]
    if dataclasses.is_dataclass(tp):
        plan = [(f.name, _encoder(_hints(tp)[f.name], strict)) for f in _fields(tp)]
        return lambda v: {name: encode(getattr(v, name)) for name, encode in plan}
    return lambda v: _plain_any(v, strict)


_encoder = cache(_build_encoder)
_ORJSON_OPTIONS = orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY


def from_plain(cls: type[R], value: Any) -> R:
    """Build `cls` (a record dataclass) from its plain form, tolerantly (see the module docstring)."""
    decoded = _decoder(cls)(value)
    if decoded is _INVALID:
        return _defaults(cls)
    return decoded


def finite_or_none(value: Any) -> Any:
    """Plain data with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


_INVALID: Any = object()


def _build_fields(cls: Any) -> tuple[dataclasses.Field, ...]:
    return dataclasses.fields(cls)


def _build_hints(cls: Any) -> dict[str, Any]:
    return get_type_hints(cls)


_fields: Callable[[Any], tuple[dataclasses.Field, ...]] = cache(_build_fields)
_hints: Callable[[Any], dict[str, Any]] = cache(_build_hints)


def _defaults(cls: type[R]) -> R:
    return cls()


def _build_decoder(tp: Any) -> Callable[[Any], Any]:
    """A function plain value -> value of type `tp`, or _INVALID when it is not one (uncached: call `_decoder`)."""
    origin, args = get_origin(tp), get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        decode = _decoder(inner[0]) if len(inner) == 1 else (lambda v: v)

        def optional(v: Any) -> Any:
            if v is None:
                return None
            out = decode(v)
            return None if out is _INVALID else out

        return optional
    if tp is Any:
        return lambda v: v
    if tp is float:
        return lambda v: float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else _INVALID
    if tp is int:
        def integer(v: Any) -> Any:
            if isinstance(v, bool):
                return _INVALID
            if isinstance(v, int):
                return v
            if isinstance(v, float) and v.is_integer():
                return int(v)
            return _INVALID

        return integer
    if tp is bool:
        return lambda v: v if isinstance(v, bool) else _INVALID
    if tp is str:
        return lambda v: v if isinstance(v, str) else _INVALID
    if isinstance(tp, type) and issubclass(tp, Enum):
        members = {m.value: m for m in tp}
        return lambda v: members.get(v, _INVALID) if isinstance(v, str) else _INVALID
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            item = args[0]
            decode = _decoder(item)
            floats = item is float

            def sequence(v: Any) -> Any:
                if not isinstance(v, (list, tuple)):
                    return _INVALID
                out = []
                for x in v:
                    if floats and x is None:  # a NaN written as null
                        out.append(math.nan)
                        continue
                    d = decode(x)
                    if d is _INVALID:
                        return _INVALID
                    out.append(d)
                return tuple(out)

            return sequence
        raise TypeError(f"records use tuple[X, ...] only, not {tp}")
    if origin is dict:
        value_decode = _decoder(args[1]) if args else (lambda v: v)

        def mapping(v: Any) -> Any:
            if not isinstance(v, Mapping):
                return _INVALID
            out = {}
            for k, x in v.items():
                d = value_decode(x)
                if d is not _INVALID:
                    out[str(k)] = d
            return out

        return mapping
    if dataclasses.is_dataclass(tp):
        return _record_decoder(tp)
    raise TypeError(f"no plain-form decoder for {tp!r}")


def _record_decoder(tp: Any) -> Callable[[Any], Any]:
    """The decoder of a record dataclass `tp`: each field decoded by its type, a missing or invalid one defaulted."""
    hints = _hints(tp)
    plan = [(f.name, _decoder(hints[f.name])) for f in _fields(tp)]
    defaults = _defaults(tp)

    def record(v: Any) -> Any:
        if not isinstance(v, Mapping):
            return _INVALID
        values = {}
        for name, decode in plan:
            if name in v:
                d = decode(v[name])
                if d is not _INVALID:
                    values[name] = d
                    continue
            values[name] = getattr(defaults, name)
        return tp(**values)

    return record


# One decoder per type, built once. Typed as taking Any: the cache's own signature wants Hashable arguments, which
# mypy does not grant a `type[R]`, though every type object is hashable.
_decoder: Callable[[Any], Callable[[Any], Any]] = cache(_build_decoder)


class LogRecordBase:
    """A record of the flight log: `CHANNEL` names its channel; `to_log()` / `from_log()` convert its logged form."""

    __slots__ = ()
    CHANNEL: ClassVar[str]

    def field_values(self) -> tuple[Any, ...]:
        """The fields' values in declaration order: `type(record)(*record.field_values()) == record`.

        What the flight log pickles into its writer's pipe from the control tick: the dataclass's own pickling of a
        slotted class walks dataclasses.fields() on every call and writes the class by name (~8 us a record); a
        cached attrgetter and a plain tuple take ~3 us.
        """
        cls = type(self)
        getter = _FIELD_GETTERS.get(cls)
        if getter is None:
            names = [f.name for f in _fields(cls)]
            if len(names) > 1:
                getter = attrgetter(*names)
            else:
                one = attrgetter(names[0])

                def getter(record: Any) -> tuple[Any, ...]:
                    return (one(record),)
            _FIELD_GETTERS[cls] = getter
        return getter(self)

    def to_log(self) -> dict[str, Any]:
        """The logged form: a JSON-able dict."""
        return to_plain(self)

    @classmethod
    def from_log(cls: type[R], data: Any) -> R:
        """The record from its logged form (missing or mistyped values take the field's default)."""
        return from_plain(cls, data)


Vec = tuple[float, ...]
_FIELD_GETTERS: dict[type, Callable[[Any], tuple[Any, ...]]] = {}


# =============================================================================================== log records
@dataclass(frozen=True, slots=True)
class MocapRecord(LogRecordBase):
    """One accepted NatNet sample of the flown rigid body (record time: its kernel arrival time)."""

    CHANNEL: ClassVar[str] = "mocap"
    frame_number: int | None = None
    t_exposure: float = math.nan  # camera mid-exposure on our clock (clock sync)
    t_arrival: float = math.nan  # kernel receive stamp
    t_transmit: float | None = None
    position: Vec = ()  # NED, m
    quaternion: Vec = ()  # body -> NED (w, x, y, z)
    euler: Vec = ()  # ZYX, rad
    tracking_valid: bool = False
    mean_error: float | None = None


@dataclass(frozen=True, slots=True)
class ImuRecord(LogRecordBase):
    """One IMU packet from the bridge, as the tick took it (record time: its arrival)."""

    CHANNEL: ClassVar[str] = "imu"
    seq: int = 0
    t_read: float = math.nan  # sensor read time, mapped onto our clock
    t_arrival: float = math.nan
    gyro: Vec = ()  # body FRD, rad/s
    quat: Vec = ()
    accel: Vec = ()


@dataclass(frozen=True, slots=True)
class BridgeStatusRecord(LogRecordBase):
    """The bridge's newest status as a tick saw it (record time: that tick)."""

    CHANNEL: ClassVar[str] = "bridge_status"
    state: str | int = "unknown"  # firmware_bridge.shared.wire.BridgeState by name in lower case (or its number)
    flags: int = 0
    received: int = 0
    accepted: int = 0
    rejected: tuple[int, ...] = ()  # by firmware_bridge.shared.wire.RejectReason
    trips: tuple[int, ...] = ()  # by firmware_bridge.shared.wire.TRIP_CAUSES
    serial_errors: int = 0
    imu_errors: int = 0
    last_cmd_seq: int = 0
    last_cmd_age_us: int | None = None
    last_cmd_latency_us: int | None = None
    last_cmd_sender_time_ns: int | None = None
    t_pub_ns: int | None = None
    saturation_scale: float = 1.0
    estops: int = 0
    # status version 2 (docs/security.md); absent from older logs: None / ()
    session_nonce: int | None = None  # the bridge process's nonce (a restart of the bridge changes it)
    links: tuple[int, ...] = ()  # the bridge's Zenoh links by peer role: groundstation, dashboard, other
    # status version 4: why the station's last disarmed command stopped the fans (wire.StopReason, lower case)
    stop_reason: str | None = None

    @classmethod
    def from_status(cls, status: Any) -> BridgeStatusRecord:
        """From a decoded `firmware_bridge.shared.wire.BridgeStatus`."""
        return cls(status.state.name.lower(), status.flags, status.received, status.accepted, tuple(status.rejected),
                   tuple(status.trips), status.serial_errors, status.imu_errors, status.last_cmd_seq,
                   status.last_cmd_age_us, status.last_cmd_latency_us, status.last_cmd_sender_time_ns,
                   status.t_pub_ns, status.saturation_scale, status.estops, status.session_nonce, tuple(status.links),
                   status.stop_reason.name.lower())


@dataclass(frozen=True, slots=True)
class BridgeTimingRecord(LogRecordBase):
    """When the bridge received and wrote one command (bridge clock, s; t_sent is the station's)."""

    CHANNEL: ClassVar[str] = "bridge_timing"
    seq: int = 0
    t_sent: float = math.nan
    t_received: float = math.nan
    t_written: float = math.nan


@dataclass(frozen=True, slots=True)
class LinkHealthRecord(LogRecordBase):
    """The link's health over the last `link_health.window_s` (groundstation/flight/link_health.py), once per
    `link_health.period_s`; `warnings` say which figure is past its threshold. None: nothing to judge yet."""

    CHANNEL: ClassVar[str] = "link_health"
    delivery_ratio: float | None = None
    delay_p50_ms: float | None = None
    delay_p99_ms: float | None = None
    longest_gap_ms: float | None = None
    imu_ratio: float | None = None
    status_ratio: float | None = None
    mocap_rate_hz: float | None = None
    warnings: tuple[str, ...] = ()


TRUTH_WIRE = struct.Struct("<Bd12d")  # version, monotonic time, the 12-state


@dataclass(frozen=True, slots=True)
class TruthRecord(LogRecordBase):
    """The emulator's (or simulator's) true state (record time: the state's time)."""

    CHANNEL: ClassVar[str] = "truth"
    state: Vec = ()

    def to_wire(self, t: float) -> bytes:
        """The emulator's binary form on blimp/<id>/emulator/truth: version 1, time, 12 little-endian doubles."""
        return TRUTH_WIRE.pack(1, t, *self.state)

    @staticmethod
    def from_wire(payload: bytes) -> tuple[float, TruthRecord]:
        """(time, record) from the binary form; RecordError if it is not one."""
        if len(payload) != TRUTH_WIRE.size or payload[0] != 1:
            raise RecordError(f"truth: expected {TRUTH_WIRE.size} bytes of version 1, got {len(payload)}")
        values = TRUTH_WIRE.unpack(payload)
        return values[1], TruthRecord(tuple(values[2:]))


@dataclass(frozen=True, slots=True)
class EventRecord(LogRecordBase):
    """Something that happened: a supervisor transition, an e-stop, an operator request, ..."""

    CHANNEL: ClassVar[str] = "event"
    kind: str | None = None  # an EventKind from this version (others are kept as written); None: a transition if
    # there is a state (old logs)
    state: SafetyState | None = None  # the supervisor's state after it
    reason: str = ""


@dataclass(frozen=True, slots=True)
class SolverReport:
    """What an optimisation-based controller (NMPC) did on one tick: its ladder rung and its solver's statistics.
    Returned by the controller (`ControlOutput.solver`) and logged as it is in the tick record."""

    status: SolverStatus | None = None
    solver_status: str = ""  # the solver's own return status (IPOPT's "Solve_Succeeded", the QP's status, ...)
    iterations: int = 0  # IPOPT iterations, or the SQP steps of the real-time iteration
    solve_time_s: float = 0.0  # wall time of the whole step (linearisation, solve, ladder)
    budget_s: float = 0.0  # the compute budget the step was held to
    plan_age: int = 0  # ticks since the plan whose input went out was computed (0: a fresh solution)
    consecutive_failures: int = 0  # failed or timed-out solves in a row (0 after a solved tick)
    cost: float | None = None  # objective of the accepted solution (None when none was accepted)
    clipped: bool = False  # the command was scaled into the fans' envelope after the solve


@dataclass(frozen=True, slots=True)
class TickRecord(LogRecordBase):
    """One control tick (record time: its start). Times are monotonic seconds of the ground station."""

    CHANNEL: ClassVar[str] = "tick"
    k: int | None = None  # index of the release served
    seq: int | None = None  # the command's sequence number (joins the bridge's records)
    t_release: float | None = None
    t_start: float | None = None
    t_estimate: float | None = None
    t_control: float | None = None
    t_publish: float | None = None
    lateness_s: float | None = None
    missed: int | None = None  # releases swallowed just before this tick
    t_flight: float | None = None  # since the trajectory started (None before)
    state: Vec | None = None  # the estimate the controller saw
    u: Vec | None = None  # the command sent
    u_nominal: Vec | None = None  # before the safety filter
    ref: Vec | None = None  # (x, y, z, psi) and its derivatives
    ref_dot: Vec | None = None
    ref_ddot: Vec | None = None
    error: Vec | None = None  # (x, y, z, psi) tracking error
    compute_s: float | None = None
    cbf_status: CbfStatus | None = None
    cbf_active: tuple[str, ...] = ()  # the rows active at the answer
    safety: SafetyState | None = None
    controller: str | None = None
    dt: float | None = None
    mocap_exposure: float | None = None  # the newest mocap sample the estimate used
    mocap_arrival: float | None = None
    imu_age_s: float | None = None
    mocap_age_s: float | None = None
    rates_source: RatesSource | None = None
    coasting: bool | None = None
    valid: bool | None = None  # False: a placeholder state before the first mocap sample
    solver: SolverReport | None = None  # optimisation-based controllers only
    rta_mode: RtaMode | None = None  # the runtime assurance's choice (None: off, or the fans did not run)
    rta_margin_m: float | None = None  # the nominal command's rollout room margin (None: no command to check)


@dataclass(frozen=True, slots=True)
class DeadlineRecord(LogRecordBase):
    """End of a flight: the deadline monitor's summary and histograms, and the process's counters."""

    CHANNEL: ClassVar[str] = "deadline"
    summary: dict[str, Any] | None = None  # groundstation.realtime.loop.DeadlineMonitor.summary(); None: unreadable
    histograms: dict[str, str] = field(default_factory=dict)  # HdrHistogram V2 blobs by name
    natnet: dict[str, Any] = field(default_factory=dict)
    link: dict[str, Any] = field(default_factory=dict)
    estimator: dict[str, Any] = field(default_factory=dict)
    internal_errors: int = 0
    cpu: dict[str, Any] = field(default_factory=dict)
    gc: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class FleetSection:
    """A fleet member's log says which blimp of which fleet it is (`FlightMetadata.fleet`; the same keys as the
    plain dict older logs hold)."""

    id: str | None = None
    index: int | None = None
    blimps: tuple[str, ...] = ()  # every blimp of the fleet, in its order
    slot: tuple[float, ...] | None = None  # NED offset from the formation's centre, m
    rigid_body: str | None = None
    logs: dict[str, str] = field(default_factory=dict)  # blimp id -> its log's file name (beside this one)


@dataclass(frozen=True, slots=True)
class FlightMetadata(LogRecordBase):
    """The first record of every log: what flew, how it was configured, on which versions."""

    CHANNEL: ClassVar[str] = "metadata"
    format: str = ""
    format_version: int = 0
    start_time_unix: float | None = None
    start_time_utc: str | None = None
    start_monotonic: float | None = None  # pairs every record's monotonic time with the wall clock
    host: str | None = None
    controller: str | None = None
    trajectory: str | None = None
    rate_hz: float | None = None
    versions: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] | None = None  # the effective configuration, plain
    source: str | None = None  # "emulator", "lab" or "sim"
    same_clock: bool | None = None  # bridge and station share one clock (one host)
    speed: float | None = None
    gamma: float | None = None
    realism: str | None = None
    endpoints: tuple[str, ...] = ()
    realtime: bool | None = None
    fleet: FleetSection | None = None  # a fleet's flight: this blimp's place in it; None: a single blimp's flight


@dataclass(frozen=True, slots=True)
class LogEnd(LogRecordBase):
    """The writer's last record: how the log ended and what was lost."""

    CHANNEL: ClassVar[str] = "log_end"
    reason: str | None = None
    records_written: int = 0
    records_rejected: int = 0
    first_rejection: str | None = None
    partial_frame_bytes: int = 0
    ground_station: dict[str, Any] | None = None  # the ground-station side's counters (records_dropped, ...)


# =============================================================================================== the fleet manifest
@dataclass(frozen=True, slots=True)
class ManifestLink:
    """A blimp's link over its whole flight (groundstation/flight/link_health.py `LinkSummary`)."""

    delivery_ratio: float | None = None
    delay_p99_ms: float | None = None
    longest_gap_ms: float | None = None


@dataclass(frozen=True, slots=True)
class ManifestBlimp:
    """One blimp of a fleet's manifest: how its flight ended (the station's view) and its report's metrics."""

    id: str | None = None
    final_state: SafetyState | None = None
    reason: str | None = None
    flown: bool | None = None
    log: str | None = None  # its log, as fly was given it
    deadline_misses: int | None = None
    releases: int | None = None
    mean_position_error_m: float | None = None
    peak_roll_deg: float | None = None
    peak_pitch_deg: float | None = None
    report_error: str | None = None  # why its report could not be built (then the metrics are None)
    link: ManifestLink | None = None  # the whole flight's link health (the station's measure)


@dataclass(frozen=True, slots=True)
class ManifestClosest:
    t_flight: float | None = None  # s since the first blimp's trajectory began
    between: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class FleetManifest:
    """`<stem>.fleet.json`, which `fly` writes after a fleet's flight (`fly --json` prints it): every blimp's outcome
    and metrics, the closest approach the station measured live. Read tolerantly (`from_json`), as log records are."""

    blimps: tuple[ManifestBlimp, ...] = ()
    min_separation_m: float | None = None
    closest: ManifestClosest | None = None
    final_state: SafetyState | None = None
    log_stem: str | None = None

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(finite_or_none(to_plain(self)), indent=indent)

    @classmethod
    def from_json(cls, text: str) -> FleetManifest:
        """The manifest of `text`; RecordError if it is not JSON or not an object."""
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise RecordError(f"not JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise RecordError("not a JSON object")
        return from_plain(cls, data)


LOG_RECORDS: dict[str, type[LogRecordBase]] = {
    cls.CHANNEL: cls for cls in (FlightMetadata, MocapRecord, ImuRecord, BridgeStatusRecord, BridgeTimingRecord,
                                 LinkHealthRecord, TruthRecord, EventRecord, TickRecord, DeadlineRecord, LogEnd)
}
"""Every log record type by its channel name."""


def decode_log_record(channel: str, data: Any) -> LogRecordBase | None:
    """The typed record of a logged (channel, data) pair; None for a channel this version does not know."""
    cls = LOG_RECORDS.get(channel)
    return None if cls is None else cls.from_log(data)


# =============================================================================================== telemetry
TELEMETRY_VERSION = 1


@dataclass(frozen=True, slots=True)
class SafetyEventTelemetry:
    t: float | None = None
    state: SafetyState | None = None
    reason: str | None = None


@dataclass(frozen=True, slots=True)
class SafetyTelemetry:
    state: SafetyState | None = None
    reason: str | None = None
    armed: bool | None = None
    estop_latched: bool | None = None
    events: tuple[SafetyEventTelemetry, ...] = ()  # newest last


@dataclass(frozen=True, slots=True)
class PlanTelemetry:
    controller: str | None = None
    trajectory: str | None = None
    speed: float | None = None
    phase: ReferencePhase | None = None
    t_flight: float | None = None
    duration: float | None = None


@dataclass(frozen=True, slots=True)
class StateTelemetry:
    position: tuple[float, ...] | None = None
    euler_deg: tuple[float, ...] | None = None
    velocity_body: tuple[float, ...] | None = None
    rates_dps: tuple[float, ...] | None = None
    rates_source: RatesSource | None = None
    valid: bool | None = None


@dataclass(frozen=True, slots=True)
class ReferenceTelemetry:
    position: tuple[float, ...] | None = None
    yaw_deg: float | None = None


@dataclass(frozen=True, slots=True)
class ErrorTelemetry:
    position: tuple[float, ...] | None = None
    distance: float | None = None
    yaw_deg: float | None = None


@dataclass(frozen=True, slots=True)
class CommandTelemetry:
    u: tuple[float, ...] | None = None
    u_nominal: tuple[float, ...] | None = None


@dataclass(frozen=True, slots=True)
class CbfTelemetry:
    status: CbfStatus | None = None
    active: tuple[str, ...] = ()
    limits_deg: tuple[float, ...] | None = None  # (phi limit, theta limit)
    active_fraction: float | None = None
    counts: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RtaTelemetry:
    """The runtime assurance (docs/safety.md): which controller flies, the nominal command's rollout room margin,
    why the mode last changed, how often it switched to the backup and how long it has been on it."""

    mode: RtaMode | None = None
    margin_m: float | None = None
    reason: str | None = None
    switches: int | None = None
    backup_s: float | None = None


@dataclass(frozen=True, slots=True)
class MocapLinkTelemetry:
    rate_hz: float | None = None
    latency_ms: float | None = None
    age_ms: float | None = None
    tracking_valid: bool | None = None
    received: int | None = None
    malformed: int | None = None
    missing: int | None = None


@dataclass(frozen=True, slots=True)
class ImuLinkTelemetry:
    rate_hz: float | None = None
    age_ms: float | None = None
    source: RatesSource | None = None


@dataclass(frozen=True, slots=True)
class BridgeLinkTelemetry:
    alive: bool | None = None
    state: str | None = None
    cmd_age_ms: float | None = None
    rejected: dict[str, int] = field(default_factory=dict)  # by reason
    failsafe_trips: int | None = None

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass(frozen=True, slots=True)
class LinkHealthTelemetry:
    """The newest `LinkHealthRecord`'s figures, and its warnings joined (None: none)."""

    delivery_ratio: float | None = None
    delay_p99_ms: float | None = None
    longest_gap_ms: float | None = None
    warning: str | None = None


@dataclass(frozen=True, slots=True)
class LinkTelemetry:
    mocap: MocapLinkTelemetry = MocapLinkTelemetry()
    imu: ImuLinkTelemetry = ImuLinkTelemetry()
    bridge: BridgeLinkTelemetry = BridgeLinkTelemetry()
    health: LinkHealthTelemetry = LinkHealthTelemetry()


@dataclass(frozen=True, slots=True)
class LatencyTelemetry:
    p50: float | None = None
    p99: float | None = None
    max: float | None = None


@dataclass(frozen=True, slots=True)
class TimingTelemetry:
    rate_hz: float | None = None
    ticks: int | None = None
    missed: int | None = None
    streak: int | None = None
    lateness_ms: LatencyTelemetry = LatencyTelemetry()
    compute_ms: LatencyTelemetry = LatencyTelemetry()
    sample_age_ms: LatencyTelemetry = LatencyTelemetry()


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One telemetry message on blimp/<id>/telemetry (10-20 Hz, JSON; docs/dashboard.md).

    Times are the ground station's monotonic seconds, angles degrees, lengths metres, forces newtons. `state`,
    `reference`, `error`, `command` and `cbf` are None until there is one (before the first mocap sample there is
    no state).
    """

    v: int = TELEMETRY_VERSION
    seq: int = 0
    t: float | None = None
    blimp: str | None = None
    flight: str | None = None  # the flight log's file name
    safety: SafetyTelemetry = SafetyTelemetry()
    flight_plan: PlanTelemetry = PlanTelemetry()
    state: StateTelemetry | None = None
    reference: ReferenceTelemetry | None = None
    error: ErrorTelemetry | None = None
    command: CommandTelemetry | None = None
    cbf: CbfTelemetry | None = None
    rta: RtaTelemetry | None = None  # None: the runtime assurance is off
    link: LinkTelemetry = LinkTelemetry()
    timing: TimingTelemetry = TimingTelemetry()

    REQUIRED: ClassVar[tuple[str, ...]] = ("v", "seq", "t", "safety", "link", "timing")

    def to_wire(self) -> bytes:
        """Compact JSON bytes (non-finite numbers become null): orjson encodes the dataclasses, enums (keys too) and
        numpy scalars itself, with what the generic walk (`_encoder(Telemetry, True)` and json.dumps) makes of them
        (tests/unit/test_records.py); anything else falls back to that walk."""
        return orjson.dumps(self, default=lambda v: _plain_any(v, True), option=_ORJSON_OPTIONS)

    @classmethod
    def from_wire(cls, payload: bytes) -> Telemetry:
        """Decode one message; RecordError when it is not JSON of this version with the required keys."""
        message = _json_object(payload, "telemetry", TELEMETRY_VERSION)
        missing = [k for k in cls.REQUIRED if k not in message]
        if missing:
            raise RecordError(f"telemetry: missing keys {missing}")
        return from_plain(cls, message)


@dataclass(frozen=True, slots=True)
class OperatorRequest:
    """An operator's request on blimp/<id>/operator (the e-stop itself goes on blimp/<id>/estop, binary, so the
    bridge hears it too)."""

    action: OperatorAction = OperatorAction.DISARM
    seq: int = 0
    source: str = "dashboard"
    v: int = TELEMETRY_VERSION

    def to_wire(self) -> bytes:
        return json.dumps({"v": self.v, "action": self.action.value, "seq": int(self.seq), "source": self.source}).encode()

    @classmethod
    def from_wire(cls, payload: bytes) -> OperatorRequest:
        """Decode one request; RecordError for anything that is not one (an unknown action included)."""
        message = _json_object(payload, "operator", TELEMETRY_VERSION)
        action = message.get("action")
        if action not in OperatorAction.__members__.values():
            raise RecordError(f"operator: unknown action {action!r} (expected one of {', '.join(OperatorAction)})")
        return from_plain(cls, message)


def _json_object(payload: bytes, what: str, version: int) -> dict[str, Any]:
    try:
        message = json.loads(bytes(payload))
    except (ValueError, UnicodeDecodeError) as exc:
        raise RecordError(f"{what}: not JSON: {exc}") from None
    if not isinstance(message, dict):
        raise RecordError(f"{what}: expected a JSON object")
    if message.get("v") != version:
        raise RecordError(f"{what}: version {message.get('v')!r} is not {version}")
    return message
