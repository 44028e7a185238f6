"""The terminal form of a FlightReport: compact sections that fit 100 columns (what `fly` prints after a flight)."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from typing import TYPE_CHECKING

from groundstation.analysis.report_latency import LatencyStats, StageLatency
from groundstation.analysis.report_link import format_link

if TYPE_CHECKING:
    from groundstation.analysis.report import FlightReport, SafetyEventEntry
    from groundstation.metrics import TrackingMetrics

WIDTH = 100
_MAX_EVENTS = 16  # more than this: the first and last half, and how many were left out


def format_report(report: FlightReport) -> str:
    """The terminal report (fits 100 columns): all sections, joined by newlines."""
    lines: list[str] = []
    for section in (_header, _tracking, _cbf, _solver, _rta, _safety, _latency, _deadlines):
        lines.extend(section(report))
    lines.extend(format_link(report.link))
    return "\n".join(wrapped for line in lines for wrapped in _fit(line))


def _fit(line: str) -> list[str]:
    """A line, wrapped at WIDTH with its continuation indented under its text."""
    if len(line) <= WIDTH:
        return [line]
    indent = " " * (len(line) - len(line.lstrip()) + 4)
    return textwrap.wrap(line, WIDTH, subsequent_indent=indent, break_on_hyphens=False)


def _header(r: FlightReport) -> list[str]:
    log = r.log
    speed = f" x{log.speed:g}" if log.speed is not None else ""
    rate = f" at {log.rate_hz:g} Hz" if log.rate_hz is not None else ""
    state = f"finalised ({log.end_reason or 'no log_end record'})" if log.finalised else "NOT finalised"
    lines = [
        f"Flight report: {log.path}",
        f"  {log.controller or '?'} on {log.trajectory or '?'}{speed}{rate}, source {log.source or 'unknown'}; "
        f"{log.duration_s:.1f} s, {log.ticks} ticks; log {state}",
    ]
    if not log.finalised:
        lines.append(f"  TRUNCATED: the log {log.problem or 'has no footer'}; this reports the records before that")
    if log.records_dropped:
        lines.append(f"  WARNING: {log.records_dropped} records were dropped while writing the log")
    channels = ", ".join(f"{name} {count}" for name, count in log.channels.items() if name not in ("metadata", "log_end"))
    lines.append(f"  channels: {channels or 'none besides metadata'}")
    return lines


def _tracking(r: FlightReport) -> list[str]:
    t = r.tracking
    lines = ["Tracking (paper's metrics)         rows   pos mean    pos RMS   yaw mean  peak roll peak pitch",
             "                                              [m]        [m]      [deg]      [deg]      [deg]"]
    rows: list[tuple[str, TrackingMetrics | None]] = [("flying, estimate", t.flying), ("all rows, estimate", t.all_rows)]
    if t.flying_truth is not None:
        rows.append(("flying, true state", t.flying_truth))
    for label, m in rows:
        if m is None:
            lines.append(f"  {label:<30} {'-':>6}   no rows")
        else:
            lines.append(f"  {label:<30} {m.samples:>6} {m.mean_position_error_m:>10.4f} {m.rms_position_error_m:>10.4f} "
                         f"{m.mean_yaw_error_deg:>10.3f} {m.peak_roll_deg:>10.3f} {m.peak_pitch_deg:>10.3f}")
    if t.excluded_rows:
        lines.append(f"  rows left out (missing or non-finite state or reference): {t.excluded_rows}")
    e = t.estimator
    if e is not None:
        lines.append(f"  estimate - truth, RMS over {e.samples} ticks: velocity {e.velocity_rms_mps:.4f} m/s, "
                     f"rate {e.rate_rms_dps:.3f} deg/s, position {e.position_rms_m:.4f} m, attitude {e.attitude_rms_deg:.3f} deg")
    return lines


def _cbf(r: FlightReport) -> list[str]:
    c = r.cbf
    limits = (f"limits: roll {c.phi_limit_deg:g} deg, pitch {c.theta_limit_deg:g} deg"
              if c.phi_limit_deg is not None and c.theta_limit_deg is not None else "limits: not in the metadata")
    lines = [f"CBF activity ({limits})"]
    if not c.ticks:
        return [*lines, "  no CBF status in the ticks"]
    statuses = ", ".join(f"{name} {count}" for name, count in c.by_status.items())
    if c.enforced:
        lines.append(f"  filter engaged on {100 * c.engaged_fraction:.2f} % of {c.ticks} ticks: {statuses}")
        rows = ", ".join(f"{name} {count}" for name, count in c.constraints.items()) or "none logged"
        lines.append(f"  active constraints (ticks): {rows}")
    else:
        lines.append(f"  no safety filter in this controller ({statuses})")
    if c.phi_limit_deg is not None:
        lines.append(f"  flying ticks beyond the limits: roll {c.roll_beyond_limit}, pitch {c.pitch_beyond_limit}")
    return lines


def _solver(r: FlightReport) -> list[str]:
    s = r.solver
    if s is None:
        return []
    ladder = ", ".join(f"{name} {count}" for name, count in s.by_status.items())
    times = (f"solve time p50 {s.solve_time_p50_ms:.2f} ms, p99 {s.solve_time_p99_ms:.2f} ms, max {s.solve_time_max_ms:.2f} ms"
             if s.solve_time_p50_ms is not None and s.solve_time_p99_ms is not None and s.solve_time_max_ms is not None
             else "no solve times")
    return [f"NMPC solver ({s.ticks} ticks, budget {s.budget_ms:.1f} ms)", f"  ladder: {ladder}",
            f"  {times}; mean iterations {s.iterations_mean:.1f}"]


def _rta(r: FlightReport) -> list[str]:
    a = r.rta
    if a is None:
        return []
    closest = "no positions"
    if a.room_min_margin_m is not None:
        wall = min(a.room_margins_m, key=lambda name: a.room_margins_m[name])
        closest = f"closest approach {a.room_min_margin_m:.3f} m ({wall}, {a.margin_source})"
    if not a.rta:
        return [f"Runtime assurance: off; {closest}"]
    why = ", ".join(f"{reason} x{count}" for reason, count in a.reasons.items())
    return [f"Runtime assurance: {a.rta_switches} switches to the backup{f' ({why})' if why else ''}, "
            f"{a.rta_backup_s:.2f} s on it ({100 * a.rta_backup_fraction:.1f} %); {closest}"]


def _safety(r: FlightReport) -> list[str]:
    s = r.safety
    lines = [f"Safety (final state: {s.final_state or 'unknown'})"]
    events = s.events
    if not events:
        lines.append("  no events logged")
    else:
        lines.append(f"  {'t [s]':>9}  {'state':<10} {'kind':<12} reason")
        shown: Sequence[SafetyEventEntry | None] = (
            events if len(events) <= _MAX_EVENTS else [*events[: _MAX_EVENTS // 2], None, *events[-_MAX_EVENTS // 2:]])
        for e in shown:
            if e is None:
                lines.append(f"  {'':>9}  ... {len(events) - _MAX_EVENTS} more events ...")
            else:
                lines.append(f"  {e.t_s:>+9.3f}  {e.state or '-':<10} {e.kind:<12} {e.reason}")
    if s.ticks_by_state:
        lines.append("  ticks by state: " + ", ".join(f"{name} {count}" for name, count in s.ticks_by_state.items()))
    b = s.bridge
    if b is not None:
        trips = ", ".join(f"{k} {v}" for k, v in b.trips.items()) or "none"
        rejected = ", ".join(f"{k} {v}" for k, v in b.rejected.items()) or "none"
        lines.append(f"  bridge: {b.status_messages} status messages, last state {b.last_state}; "
                     f"during the log: failsafe trips {trips}; rejected commands {rejected}")
    return lines


# The monitor's own names (DeadlineMonitor.histograms()), said as what they measure.
_MONITOR_LABELS = {"lateness": "release lateness (CO-corr.)", "compute": "tick start -> end", "sample_age": "sample age"}


def _monitor_label(name: str) -> str:
    if name in _MONITOR_LABELS:
        return _MONITOR_LABELS[name]
    return "stage " + name.removeprefix("stage.").replace("_", " ") if name.startswith("stage.") else name


_STATS_HEADER = f"{'count':>7} {'p50':>9} {'p90':>9} {'p99':>9} {'p99.9':>9} {'max':>9}"


def _stats_row(label: str, stats: LatencyStats) -> str:
    return (f"  {label:<28} {stats.count:>7} {stats.p50_ms:>9.3f} {stats.p90_ms:>9.3f} {stats.p99_ms:>9.3f} "
            f"{stats.p999_ms:>9.3f} {stats.max_ms:>9.3f}")


def _latency(r: FlightReport) -> list[str]:
    lines = [f"{'Latency per stage [ms]':<30} {_STATS_HEADER}"]
    empty: list[StageLatency] = []
    notes: list[StageLatency] = []
    footnotes: list[str] = []
    for stage in r.latency:
        if stage.stats is None:
            (notes if stage.note else empty).append(stage)
            continue
        # A note does not fit beside the numbers: the row gets a mark and the note a line below the table.
        mark = "*" * (len(footnotes) + 1) if stage.note else ""
        if stage.note:
            footnotes.append(f"  {mark} {stage.label}: {stage.note}")
        lines.append(_stats_row(stage.label + (" " + mark if mark else ""), stage.stats))
    for stage in notes:
        lines.append(f"  {stage.label:<28} {'-':>7}  {stage.note}")
    lines.extend(footnotes)
    if empty:
        lines.append("  no data: " + ", ".join(stage.label for stage in empty))
    echoed = next((stage.stats for stage in r.latency if stage.source == "bridge_status" and stage.stats is not None), None)
    if echoed is not None:
        lines.append(f"  bridge stages from bridge_status echoes: {echoed.count} commands of {r.log.ticks} ticks, "
                     "one per status message (a subsample at the status rate)")
    return lines


def _deadlines(r: FlightReport) -> list[str]:
    d = r.deadlines
    if d is None:
        return ["Deadlines: no ticks"]
    rate = f", {d.rate_hz:g} Hz" if d.rate_hz is not None else ""
    lines = [f"Deadlines ({d.source}{rate})",
             f"  {d.ticks} ticks, {d.releases} releases: {d.deadline_misses} misses (swallowed releases "
             f"{d.missed_releases}, overruns {d.overruns}), longest streak {d.longest_streak}"]
    recorded = {name: stats for name, stats in d.monitor.items() if stats.count}
    if recorded:
        lines.append(f"  {'monitor histograms [ms]':<28} {_STATS_HEADER}")
        lines.extend(_stats_row(_monitor_label(name), stats) for name, stats in recorded.items())
    return lines
