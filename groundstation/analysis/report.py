"""The after-flight report of one flight log: tracking, CBF activity, safety, per-stage latency, deadlines.

`build_report(path)` reads the log once and returns a `FlightReport` (`as_dict()` for JSON);
`report_text.format_report` turns it into the terminal report `fly` prints at the end of every flight;
`report_plots.write_plots` draws the paper-style figures (3-D path against the reference, roll and pitch against the
CBF limits) and latency histograms.

Every section works with what the log has: a simulator log has no mocap, bridge or deadline channels, an old
or truncated log may lack keys or end early (the report says so and reports what it read). The paper's
metrics come from `groundstation.metrics.tracking_metrics`; the latency stages are defined in
`groundstation.analysis.report_latency` and docs/report.md.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.report_latency import (
    BridgeTimes,
    DeadlineReport,
    StageLatency,
    TickTimes,
    bridge_times,
    deadlines_from_record,
    deadlines_from_ticks,
    stage_latencies,
)
from groundstation.analysis.report_link import LinkReport, link_report
from groundstation.analysis.report_rta import RtaReport, rta_report
from groundstation.logs.format import END_CHANNEL, METADATA_CHANNEL, FlightLogError
from groundstation.logs.reader import FlightLogReader, metadata_of, no_records
from groundstation.metrics import TrackingMetrics, tracking_metrics, wrapped_difference
from groundstation.records import (
    ENGAGED_STATUSES,
    BridgeStatusRecord,
    BridgeTimingRecord,
    CbfStatus,
    DeadlineRecord,
    EventRecord,
    FlightMetadata,
    LinkHealthRecord,
    LogEnd,
    SafetyState,
    TickRecord,
    TruthRecord,
    decode_log_record,
    finite_or_none,
)

# format_report and write_plots live in report_text and report_plots (which import this module, not the reverse).
__all__ = ["FlightLogError", "FlightReport", "ReportError", "build_report"]

# Channels the report decodes; the others (mocap, imu, ...) are only counted.
_DECODED = ("tick", "truth", "event", "bridge_status", "bridge_timing", "link_health", "deadline", END_CHANNEL)
# Truth samples further apart than this are not interpolated between (the emulator writes them at 100 Hz).
_TRUTH_MAX_GAP_S = 0.05


class ReportError(Exception):
    """The report cannot do what was asked (e.g. plots without matplotlib)."""


# ============================================================================ the report
@dataclass(frozen=True)
class LogSummary:
    """Which flight, and how its log ended."""

    path: str
    source: str | None
    controller: str | None
    trajectory: str | None
    speed: float | None
    rate_hz: float | None
    same_clock: bool
    same_clock_inferred: bool  # not in the metadata: taken from the source (sim and emulator share one clock)
    bridge_clock_offset_s: float | None
    finalised: bool
    problem: str | None  # how a truncated log ends
    end_reason: str | None
    records_dropped: int
    channels: dict[str, int]
    duration_s: float
    ticks: int


@dataclass(frozen=True)
class EstimatorError:
    """RMS of the estimate (the tick's state) minus the true state, over ticks with a truth sample."""

    samples: int
    velocity_rms_mps: float
    rate_rms_dps: float
    position_rms_m: float
    attitude_rms_deg: float


@dataclass(frozen=True)
class TrackingReport:
    """The paper's metrics over the flying phase and over all rows (the paper-csv rows), on the estimate, and on
    the true state while flying when the log has a truth channel."""

    flying: TrackingMetrics | None
    all_rows: TrackingMetrics | None
    flying_truth: TrackingMetrics | None
    excluded_rows: int  # rows with a t_flight but a missing or non-finite state or reference
    estimator: EstimatorError | None


@dataclass(frozen=True)
class CbfActivity:
    """What the safety filter did, over all ticks."""

    ticks: int
    engaged: int
    engaged_fraction: float
    by_status: dict[str, int]
    constraints: dict[str, int]  # ticks on which each row was active
    phi_limit_deg: float | None
    theta_limit_deg: float | None
    enforced: bool  # the controller has a CBF (statuses other than "none")
    roll_beyond_limit: int  # flying ticks with |phi| above the limit
    pitch_beyond_limit: int


@dataclass(frozen=True)
class SolverActivity:
    """What an optimisation-based controller's deadline ladder did, over the ticks that ran it."""

    ticks: int
    by_status: dict[str, int]  # ticks per ladder rung (records.SolverStatus)
    solve_time_p50_ms: float | None
    solve_time_p99_ms: float | None
    solve_time_max_ms: float | None
    iterations_mean: float
    budget_ms: float


@dataclass(frozen=True)
class SafetyEventEntry:
    t_s: float  # seconds since the trajectory started (negative before it)
    state: str | None
    kind: str
    reason: str


@dataclass(frozen=True)
class BridgeSummary:
    """The bridge's status messages: its last state and what its counters added during the log."""

    status_messages: int
    last_state: str
    trips: dict[str, int]
    rejected: dict[str, int]


@dataclass(frozen=True)
class SafetyReport:
    events: list[SafetyEventEntry]
    final_state: str | None
    ticks_by_state: dict[str, int]
    bridge: BridgeSummary | None


@dataclass
class FlightSeries:
    """Time series for the plots (not part of the JSON). Angles in rad, times in s since the trajectory start."""

    t: np.ndarray
    position: np.ndarray  # (N, 3) estimate, NED
    position_ref: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    cbf_engaged: np.ndarray  # bool per tick: the QP ran and shaped the command (status solved/relaxed/failed)
    cbf_rows: dict[str, np.ndarray]  # bool per tick for each constraint row seen in cbf_active
    flying: np.ndarray  # bool per tick
    position_truth: np.ndarray | None
    latency_ms: dict[str, np.ndarray]


@dataclass(frozen=True)
class FlightReport:
    """Everything `groundstation report` shows about one flight."""

    log: LogSummary
    tracking: TrackingReport
    cbf: CbfActivity
    safety: SafetyReport
    latency: list[StageLatency]
    deadlines: DeadlineReport | None
    series: FlightSeries = field(repr=False, compare=False)
    solver: SolverActivity | None = None  # NMPC ticks (None for other controllers)
    rta: RtaReport | None = None  # the runtime assurance and the room (None: no ticks)
    link: LinkReport | None = None  # the command link (analysis/report_link.py); None without armed ticks

    def as_dict(self) -> dict[str, Any]:
        """Plain, strict-JSON dict (non-finite numbers become null); the plot series are left out."""
        out = {
            "log": asdict(self.log),
            "tracking": asdict(self.tracking),
            "cbf": asdict(self.cbf),
            "safety": asdict(self.safety),
            "latency": [stage.as_dict() for stage in self.latency],
            "deadlines": None if self.deadlines is None else self.deadlines.as_dict(),
            "solver": None if self.solver is None else asdict(self.solver),
            "rta": None if self.rta is None else asdict(self.rta),
            "link": None if self.link is None else asdict(self.link),
        }
        return finite_or_none(out)


# ============================================================================ reading
@dataclass
class _RawLog:
    metadata: FlightMetadata
    ticks: list[tuple[float, TickRecord]]
    truth: list[tuple[float, TruthRecord]]
    events: list[tuple[float, EventRecord]]
    bridge_status: list[BridgeStatusRecord]
    bridge_timing: list[BridgeTimingRecord]
    link_health: list[LinkHealthRecord]
    deadline: DeadlineRecord | None
    end: LogEnd | None
    counts: dict[str, int]
    finalised: bool
    problem: str | None
    first_t: float | None
    last_t: float | None


def _read(path: Path) -> _RawLog:
    """One pass over the file (logs/reader.py): every channel counted, the report's channels decoded into typed
    records. The metadata must come first (the reader's rule for a flight log)."""
    reader = FlightLogReader(path)
    raw = _RawLog(FlightMetadata(), [], [], [], [], [], [], None, None, {}, False, None, None, None)
    records = reader.records([METADATA_CHANNEL, *_DECODED])
    first = next(records, None)
    if first is None:
        raise no_records(path, reader)
    raw.metadata = FlightMetadata.from_log(metadata_of(path, first))
    for record in records:
        _keep(raw, record.channel, float(record.t), decode_log_record(record.channel, record.data))
    raw.counts, raw.finalised, raw.problem = dict(reader.counts), reader.finalised, reader.problem
    return raw


def _keep(raw: _RawLog, channel: str, t: float, record: Any) -> None:
    """File one decoded record where the report looks for it; every record but the end spans the log's time."""
    if isinstance(record, TickRecord):
        raw.ticks.append((t, record))
    elif isinstance(record, TruthRecord):
        raw.truth.append((t, record))
    elif isinstance(record, EventRecord):
        raw.events.append((t, record))
    elif isinstance(record, BridgeStatusRecord):
        raw.bridge_status.append(record)
    elif isinstance(record, BridgeTimingRecord):
        raw.bridge_timing.append(record)
    elif isinstance(record, LinkHealthRecord):
        raw.link_health.append(record)
    elif isinstance(record, DeadlineRecord):
        raw.deadline = record
    elif isinstance(record, LogEnd):
        raw.end = record
    if channel != END_CHANNEL and math.isfinite(t):
        raw.first_t = t if raw.first_t is None else min(raw.first_t, t)
        raw.last_t = t if raw.last_t is None else max(raw.last_t, t)


# ============================================================================ building
def build_report(path: str | Path, *, bridge_clock_offset_s: float | None = None) -> FlightReport:
    """Read a flight log and compute its report.

    `bridge_clock_offset_s` (bridge clock minus ground-station clock) lets a real flight whose bridge runs on
    another machine report the stages that cross the two clocks; logs with `same_clock` need none.
    Raises FlightLogError for a file that is not a flight log; a truncated log is reported as far as it reads.
    """
    path = Path(path)
    raw = _read(path)
    meta = raw.metadata
    ticks = [tick for _, tick in raw.ticks]
    tick_t = np.array([t for t, _ in raw.ticks], dtype=float)
    source = meta.source
    same_clock = meta.same_clock if meta.same_clock is not None else source in ("sim", "emulator")
    offset = bridge_clock_offset_s if bridge_clock_offset_s is not None else (0.0 if same_clock else None)
    simulated = source == "sim"
    rate_hz = _finite(meta.rate_hz)

    state = _vectors([tick.state for tick in ticks], 12)
    # Before the estimator has a pose, fly logs a placeholder state with valid = false: it is no estimate.
    state[[tick.valid is False for tick in ticks]] = math.nan
    ref = _vectors([tick.ref for tick in ticks], 4)
    t_flight = _scalars([tick.t_flight for tick in ticks])
    t0 = _trajectory_start(tick_t, t_flight, raw)
    flight_time = np.where(np.isfinite(t_flight), t_flight, tick_t - t0)
    safety_states = [tick.safety for tick in ticks]
    flying = np.array([s == SafetyState.FLYING for s in safety_states], dtype=bool)
    truth = _truth_at(tick_t, raw.truth)

    tracking = _tracking(state, ref, t_flight, flying, truth)
    cbf = _cbf_activity(ticks, state, flying, meta)
    safety = _safety(tick_t, safety_states, raw, t0)
    times = _tick_times(ticks)
    bridge: BridgeTimes | None = bridge_times(raw.bridge_timing, raw.bridge_status)
    latency, samples = stage_latencies(times, bridge, offset, simulated)
    deadlines = _deadlines(raw, times, rate_hz, simulated) if ticks or raw.deadline is not None else None
    log = _log_summary(path, raw, same_clock, offset, len(ticks))
    series = FlightSeries(
        t=flight_time, position=state[:, 6:9], position_ref=ref[:, :3], roll=state[:, 9], pitch=state[:, 10],
        cbf_engaged=np.array([tick.cbf_status in ENGAGED_STATUSES for tick in ticks], dtype=bool),
        cbf_rows={name: np.array([name in tick.cbf_active for tick in ticks], dtype=bool) for name in cbf.constraints},
        flying=flying, position_truth=None if truth is None else truth[0][:, 6:9], latency_ms=samples,
    )
    return FlightReport(log, tracking, cbf, safety, latency, deadlines, series, _solver_activity(ticks),
                        _rta(ticks, raw, state, truth, rate_hz), link_report(ticks, raw.bridge_timing, raw.link_health, offset))


def _rta(ticks: list[TickRecord], raw: _RawLog, state: np.ndarray, truth: tuple[np.ndarray, np.ndarray] | None,
         rate_hz: float | None) -> RtaReport | None:
    """The runtime assurance's section, in the flight's own room (the logged config's; the defaults if unreadable)."""
    if not ticks:
        return None
    from firmware_bridge.shared.typed_config import build
    from groundstation.config import RoomSettings

    try:
        room = build(RoomSettings, (raw.metadata.config or {}).get("room") or {})
    except Exception:  # a config of another version: the default room
        room = RoomSettings()
    positions = state[:, 6:9]
    if truth is not None:
        positions = np.where(truth[1][:, None], truth[0][:, 6:9], math.nan)
    dt = 1.0 / rate_hz if rate_hz else (ticks[0].dt or 0.0)
    return rta_report(ticks, raw.events, positions, truth is not None, room, dt)


def _deadlines(raw: _RawLog, times: TickTimes, rate_hz: float | None, simulated: bool) -> DeadlineReport | None:
    """The deadline monitor's own summary where the log has a readable one, else counted from the ticks."""
    if raw.deadline is not None and raw.deadline.summary is not None:
        from groundstation.realtime.latency_histogram import LatencyHistogram

        try:
            return deadlines_from_record(raw.deadline, LatencyHistogram.decode)
        except (TypeError, ValueError, AttributeError):  # a malformed record: count from the ticks instead
            pass
    return deadlines_from_ticks(times, rate_hz, simulated) if raw.ticks else None


def _log_summary(path: Path, raw: _RawLog, same_clock: bool, offset: float | None, ticks: int) -> LogSummary:
    meta, end = raw.metadata, raw.end
    return LogSummary(
        path=str(path), source=meta.source, controller=meta.controller, trajectory=meta.trajectory,
        speed=_finite(meta.speed), rate_hz=_finite(meta.rate_hz), same_clock=same_clock,
        same_clock_inferred=meta.same_clock is None, bridge_clock_offset_s=offset,
        finalised=raw.finalised, problem=raw.problem, end_reason=end.reason if end is not None else None,
        records_dropped=int(((end.ground_station if end is not None else None) or {}).get("records_dropped") or 0),
        channels=dict(raw.counts), duration_s=(raw.last_t - raw.first_t) if raw.first_t is not None and raw.last_t is not None else 0.0,
        ticks=ticks,
    )


def _solver_activity(ticks: list[TickRecord]) -> SolverActivity | None:
    """The ticks' solver reports (NMPC): how often each rung of the deadline ladder ran, solve time and iterations."""
    reports = [tick.solver for tick in ticks if tick.solver is not None]
    if not reports:
        return None
    statuses = Counter(str(r.status) for r in reports)
    times = np.array([r.solve_time_s for r in reports], dtype=float)
    times = times[np.isfinite(times)]

    def ms(p: float) -> float | None:
        return float(np.percentile(times, p) * 1e3) if len(times) else None

    return SolverActivity(len(reports), dict(statuses.most_common()), ms(50), ms(99),
                          float(times.max() * 1e3) if len(times) else None,
                          float(np.mean([r.iterations for r in reports])), reports[-1].budget_s * 1e3)


def _trajectory_start(tick_t: np.ndarray, t_flight: np.ndarray, raw: _RawLog) -> float:
    """Monotonic time of t_flight = 0: from the ticks that have a t_flight, else the first tick or record."""
    known = np.isfinite(t_flight) & np.isfinite(tick_t)
    if known.any():
        return float(np.median(tick_t[known] - t_flight[known]))
    if len(tick_t):
        return float(tick_t[0])
    start = _finite(raw.metadata.start_monotonic)
    return start if start is not None else (raw.first_t or 0.0)


def _truth_at(tick_t: np.ndarray, truth: list[tuple[float, TruthRecord]]) -> tuple[np.ndarray, np.ndarray] | None:
    """The true state at each tick time, linearly interpolated between truth samples; (states, valid mask)."""
    if not truth or not len(tick_t):
        return None
    t = np.array([r[0] for r in truth], dtype=float)
    states = _vectors([r[1].state for r in truth], 12)
    keep = np.isfinite(t) & np.isfinite(states).all(axis=1)
    t, states = t[keep], states[keep]
    if not len(t):
        return None
    order = np.argsort(t, kind="stable")
    t, states = t[order], states[order]
    lo = np.searchsorted(t, tick_t, side="right") - 1
    hi = np.searchsorted(t, tick_t, side="left")
    valid = (lo >= 0) & (hi < len(t))
    lo_c, hi_c = np.clip(lo, 0, len(t) - 1), np.clip(hi, 0, len(t) - 1)
    valid &= (t[hi_c] - t[lo_c]) <= _TRUTH_MAX_GAP_S
    at_ticks = np.column_stack([np.interp(tick_t, t, states[:, i]) for i in range(12)])
    at_ticks[~valid] = np.nan
    return at_ticks, valid


def _metrics(state: np.ndarray, ref: np.ndarray, rows: np.ndarray) -> TrackingMetrics | None:
    if not rows.any():
        return None
    s, r = state[rows], ref[rows]
    return tracking_metrics(s[:, 6:9], r[:, :3], s[:, 11], r[:, 3], s[:, 9], s[:, 10])


def _tracking(state: np.ndarray, ref: np.ndarray, t_flight: np.ndarray, flying: np.ndarray,
              truth: tuple[np.ndarray, np.ndarray] | None) -> TrackingReport:
    usable = np.isfinite(state[:, 6:12]).all(axis=1) & np.isfinite(ref).all(axis=1)
    # "All rows" are the rows `log export --format paper-csv` writes: every tick with a t_flight.
    rows = np.isfinite(t_flight)
    flight_truth = estimator = None
    if truth is not None:
        true_state, valid = truth
        flight_truth = _metrics(true_state, ref, flying & valid & np.isfinite(ref).all(axis=1))
        estimator = _estimator_error(state, true_state, valid & np.isfinite(state).all(axis=1))
    return TrackingReport(_metrics(state, ref, flying & usable), _metrics(state, ref, rows & usable), flight_truth,
                          int((rows & ~usable).sum()), estimator)


def _estimator_error(estimate: np.ndarray, truth: np.ndarray, rows: np.ndarray) -> EstimatorError | None:
    if not rows.any():
        return None
    e, t = estimate[rows], truth[rows]

    def rms(diff: np.ndarray) -> float:
        return float(math.sqrt(float(np.mean(np.sum(diff * diff, axis=1)))))

    attitude = wrapped_difference(e[:, 9:12], t[:, 9:12])
    return EstimatorError(int(rows.sum()), rms(e[:, 0:3] - t[:, 0:3]), math.degrees(rms(e[:, 3:6] - t[:, 3:6])),
                          rms(e[:, 6:9] - t[:, 6:9]), math.degrees(rms(attitude)))


def _cbf_activity(ticks: list[TickRecord], state: np.ndarray, flying: np.ndarray, meta: FlightMetadata) -> CbfActivity:
    statuses = Counter(str(tick.cbf_status) for tick in ticks if tick.cbf_status is not None)
    constraints: Counter[str] = Counter()
    for tick in ticks:
        constraints.update(set(tick.cbf_active))
    counted = sum(statuses.values())
    engaged = sum(statuses[s] for s in ENGAGED_STATUSES)
    cbf_config = ((meta.config or {}).get("controller") or {}).get("cbf") or {}
    phi_limit, theta_limit = _finite(cbf_config.get("phi_limit_deg")), _finite(cbf_config.get("theta_limit_deg"))

    def beyond(column: int, limit: float | None) -> int:
        if limit is None:
            return 0
        angle = np.abs(state[flying, column])
        return int((np.isfinite(angle) & (angle > math.radians(limit))).sum())

    return CbfActivity(
        ticks=counted, engaged=engaged, engaged_fraction=engaged / counted if counted else 0.0,
        by_status=dict(statuses.most_common()), constraints=dict(sorted(constraints.items())),
        phi_limit_deg=phi_limit, theta_limit_deg=theta_limit,
        enforced=any(s not in (CbfStatus.NONE, CbfStatus.CONTROLLER_ERROR) for s in statuses),
        roll_beyond_limit=beyond(9, phi_limit), pitch_beyond_limit=beyond(10, theta_limit),
    )


def _safety(tick_t: np.ndarray, safety_states: list[SafetyState | None], raw: _RawLog, t0: float) -> SafetyReport:
    events = []
    for t, event in raw.events:
        state = str(event.state) if event.state is not None else None
        kind = str(event.kind) if event.kind is not None else ("transition" if state else "event")
        events.append(SafetyEventEntry(t - t0, state, kind, event.reason))
    # The final state is the newest one known, from a tick or a transition event (an event wins a tie: an abort
    # logged at the time of the last tick happened during it).
    known = [(float(t), 0, str(state)) for t, state in zip(tick_t, safety_states) if state is not None and math.isfinite(t)]
    known += [(e_t, 1, str(e.state)) for e_t, e in raw.events if e.state is not None and math.isfinite(e_t)]
    final = max(known)[2] if known else None
    by_state = Counter(str(s) for s in safety_states if s is not None)
    return SafetyReport(events, final, dict(by_state), _bridge_summary(raw.bridge_status))


def _bridge_summary(status: list[BridgeStatusRecord]) -> BridgeSummary | None:
    if not status:
        return None
    from firmware_bridge.shared.wire import TRIP_CAUSES, BridgeState, RejectReason

    first, last = status[0], status[-1]
    try:
        state = last.state.lower() if isinstance(last.state, str) else BridgeState(int(last.state)).name.lower()
    except (TypeError, ValueError):
        state = str(last.state)

    def grew(before: tuple[int, ...], after: tuple[int, ...], names: list[str]) -> dict[str, int]:
        out = {}
        for i, name in enumerate(names):
            if i >= len(after):  # a shorter counter list: nothing to add
                continue
            delta = after[i] - (before[i] if i < len(before) else 0)
            if delta:
                out[name] = delta
        return out

    return BridgeSummary(len(status), state, grew(first.trips, last.trips, list(TRIP_CAUSES)),
                         grew(first.rejected, last.rejected, [r.name.lower() for r in RejectReason]))


def _tick_times(ticks: list[TickRecord]) -> TickTimes:
    def column(name: str) -> np.ndarray:
        return _scalars([getattr(tick, name) for tick in ticks])

    return TickTimes(column("t_release"), column("t_start"), column("t_publish"), column("t_estimate"),
                     column("t_control"), column("mocap_exposure"), column("mocap_arrival"), column("lateness_s"),
                     column("compute_s"), column("dt"), column("k"), column("missed"), column("seq"))


# ============================================================================ small helpers
def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _scalars(values: list[float | int | None]) -> np.ndarray:
    """One float per value (NaN where it is None)."""
    return np.array([math.nan if v is None else float(v) for v in values], dtype=float)


def _vectors(values: list[tuple[float, ...] | None], width: int) -> np.ndarray:
    """(N, width) floats; a row whose value is missing or of another length is all NaN."""
    out = np.full((len(values), width), math.nan)
    for i, value in enumerate(values):
        if value is not None and len(value) == width:
            out[i] = value
    return out
