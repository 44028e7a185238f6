"""The report of a fleet's flight: every member's log read back, and the closest approach recomputed from the logs.

`groundstation fly --emulator --blimps N` writes one flight log per blimp, `<stem>-<id>.mcap`, and a manifest
`<stem>.fleet.json`. `build_fleet_report(path)` takes either the manifest or any one member's log (its metadata's
`fleet.logs` names the others, which live in the same directory), builds each member's single-blimp report
(`groundstation.analysis.report.build_report`: tracking metrics, deadline misses and releases) and recomputes the
fleet's closest approach from the logs themselves, not from the manifest:

- each blimp's positions are its mocap samples (NED, tracked samples only), or, for a log without any, the position
  of the tick records' estimate (`state[6:9]`, ticks whose state is valid); every time is a record time, so the
  logs of one flight share the monotonic clock of the station that flew it;
- all blimps are resampled (linear interpolation, never across a gap longer than `MAX_GAP_S`) onto one time base,
  the union of every member's sample times;
- a sample counts only while both blimps of a pair are airborne: their safety state (the newest tick's `safety` or
  transition event at or before the sample) is known and not "disarmed";
- its time is given relative to the first "flying" transition event of the fleet (the first blimp to start its
  trajectory, as `fly` reports it), or, when no blimp flew, relative to the fleet's first record.

`format_fleet_report` is the terminal form (one line per blimp, then the closest approach) and
`FleetReport.as_dict()` the JSON form, whose keys are those of the manifest plus what only the logs tell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.report import FlightReport, build_report
from groundstation.fleet import closest_approach
from groundstation.records import (
    EventKind,
    EventRecord,
    FleetManifest,
    FleetSection,
    FlightMetadata,
    MocapRecord,
    RecordError,
    SafetyState,
    TickRecord,
    finite_or_none,
    to_plain,
)

__all__ = [
    "MANIFEST_SUFFIX",
    "MAX_GAP_S",
    "Approach",
    "FleetMemberReport",
    "FleetReport",
    "FleetReportError",
    "MissingMemberLogError",
    "NotAFleetMemberError",
    "build_fleet_report",
    "format_fleet_report",
    "is_fleet_manifest",
]

MANIFEST_SUFFIX = ".fleet.json"
MAX_GAP_S = 0.1
"""Position samples further apart than this are not interpolated between (mocap runs at 100 Hz and more, the
slowest control loop at 20 Hz): a blimp unseen for longer has no position there."""


class FleetReportError(ValueError):
    """A fleet report cannot be built: `path` is the file at fault (the manifest, or a member's log)."""

    def __init__(self, path: str | Path, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = Path(path)


class MissingMemberLogError(FleetReportError):
    """A member's log, named by the manifest or by another member's metadata, is not there."""


class NotAFleetMemberError(FleetReportError):
    """A log that is not a member of this fleet's flight (a single blimp's log, another blimp's, another flight's)."""


# ============================================================================ the report
@dataclass(frozen=True)
class Approach:
    """The smallest distance between two airborne blimps, when and between whom."""

    distance_m: float
    t: float  # monotonic time of the station (record time)
    t_flight: float  # seconds since the fleet's time reference (FleetReport.time_reference)
    between: tuple[str, str]

    def as_dict(self) -> dict[str, Any]:
        """The manifest's `closest` keys (t_flight, between) plus the distance and the monotonic time."""
        return {"distance_m": self.distance_m, "t_flight": self.t_flight, "t": self.t, "between": list(self.between)}


@dataclass(frozen=True)
class FleetMemberReport:
    """One blimp of the fleet: its outcome, the paper's metrics while flying, its deadlines, its positions."""

    id: str
    index: int | None
    log: Path
    final_state: str | None
    reason: str | None  # of the last transition in its log
    flown: bool  # it reached "flying"
    mean_position_error_m: float | None  # over its flying ticks (estimate vs reference)
    peak_roll_deg: float | None
    peak_pitch_deg: float | None
    deadline_misses: int | None
    releases: int | None
    deadline_source: str | None  # "from the deadline record" or "recomputed from the ticks" (report_latency)
    position_source: str | None  # "mocap", "tick" (the estimate) or None: no position at all
    position_samples: int  # samples of that source with a usable position
    airborne_samples: int  # of those, while its safety state was known and not disarmed
    report: FlightReport = field(repr=False, compare=False)

    def as_dict(self) -> dict[str, Any]:
        """The manifest's per-blimp keys, then what only the log tells; the log as its file name."""
        return {"id": self.id, "final_state": self.final_state, "reason": self.reason, "flown": self.flown,
                "log": self.log.name, "deadline_misses": self.deadline_misses, "releases": self.releases,
                "mean_position_error_m": self.mean_position_error_m, "peak_roll_deg": self.peak_roll_deg,
                "peak_pitch_deg": self.peak_pitch_deg, "index": self.index, "deadline_source": self.deadline_source,
                "position_source": self.position_source, "position_samples": self.position_samples,
                "airborne_samples": self.airborne_samples}


@dataclass(frozen=True)
class FleetReport:
    """Everything `groundstation report` shows about a fleet's flight."""

    source: Path  # the file the report was asked of (manifest or member log)
    log_stem: str  # `<stem>.mcap`: the path fly was given, of which the members' logs are `<stem>-<id>.mcap`
    blimps: tuple[FleetMemberReport, ...]
    final_state: str | None  # "aborted" if any blimp aborted, else the first blimp's
    closest: Approach | None  # over every pair; None: never two blimps airborne with known positions at once
    pairs: tuple[Approach, ...]  # each pair's own closest approach (pairs that never met are left out)
    time_reference: str  # "flying" (the first flying transition) or "first record"
    t_reference: float | None  # its monotonic time
    station_min_separation_m: float | None = None  # what the station measured live (the manifest), if known
    station_closest: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain, strict-JSON dict (non-finite numbers become null) shaped like the manifest `fly` writes."""
        out = {
            "blimps": [b.as_dict() for b in self.blimps],
            "min_separation_m": None if self.closest is None else self.closest.distance_m,
            "closest": None if self.closest is None else self.closest.as_dict(),
            "pairs": [p.as_dict() for p in self.pairs],
            "final_state": self.final_state,
            "log_stem": self.log_stem,
            "source": str(self.source),
            "time_reference": {"kind": self.time_reference, "t": self.t_reference},
            "station": None if self.station_min_separation_m is None and self.station_closest is None
            else {"min_separation_m": self.station_min_separation_m, "closest": self.station_closest},
        }
        return finite_or_none(out)


# ============================================================================ finding the members
@dataclass(frozen=True)
class _Member:
    id: str
    log: Path


def is_fleet_manifest(path: str | Path) -> bool:
    """Whether `path` names a fleet manifest (`<stem>.fleet.json`), by its name."""
    return str(path).endswith(MANIFEST_SUFFIX)


def _members_from_manifest(path: Path) -> tuple[list[_Member], FleetManifest, str]:
    """The members a manifest lists (their logs looked for beside it), the manifest, and its log stem."""
    try:
        manifest = FleetManifest.from_json(path.read_text())
    except OSError as exc:
        raise FleetReportError(path, f"cannot read the fleet manifest: {exc.strerror or exc}") from exc
    except RecordError as exc:
        raise FleetReportError(path, f"not a fleet manifest ({exc})") from exc
    if not manifest.blimps:
        raise FleetReportError(path, "not a fleet manifest (no \"blimps\" list)")
    members = []
    for entry in manifest.blimps:
        if entry.id is None or entry.log is None:
            raise FleetReportError(path, f"not a fleet manifest (a blimp entry without id and log: {entry!r})")
        # The manifest holds each path as fly was given it (maybe relative to where it ran): the logs are the files
        # of those names beside the manifest, wherever the directory is now.
        log = path.parent / Path(entry.log).name
        if not log.exists():
            raise MissingMemberLogError(log, f"blimp {entry.id}'s log, listed by {path.name}, does not exist")
        members.append(_Member(entry.id, log))
    stem = path.name[: -len(MANIFEST_SUFFIX)] if is_fleet_manifest(path.name) else path.stem
    return members, manifest, str(path.parent / f"{stem}.mcap")


def _fleet_section(path: Path, metadata: FlightMetadata) -> FleetSection:
    fleet = metadata.fleet
    if fleet is None:
        raise NotAFleetMemberError(path, "not a fleet member's log (its metadata has no fleet section: "
                                         "a single blimp's flight)")
    if not fleet.logs:
        raise NotAFleetMemberError(path, "its metadata's fleet section names no member logs")
    return fleet


def _members_from_log(path: Path) -> tuple[list[_Member], str]:
    """The members a member's metadata names (fleet.logs, in fleet.blimps order), and the flight's log stem."""
    from groundstation.logs.reader import read_flight_metadata

    fleet = _fleet_section(path, read_flight_metadata(path))
    logs = fleet.logs
    order = [i for i in fleet.blimps if i in logs] + [i for i in logs if i not in fleet.blimps]
    members = []
    for blimp in order:
        log = path.parent / logs[blimp]
        if not log.exists():
            raise MissingMemberLogError(log, f"blimp {blimp}'s log, named by {path.name}, does not exist")
        members.append(_Member(blimp, log))
    own = fleet.id
    suffix = f"-{own}{path.suffix}"
    stem = path.name[: -len(suffix)] if own is not None and path.name.endswith(suffix) else path.stem
    return members, str(path.parent / f"{stem}{path.suffix}")


def _check_member(member: _Member, metadata: FlightMetadata, logs: dict[str, str] | None, named_by: Path) -> dict[str, str]:
    """The member's own metadata agrees: a fleet member, the blimp expected, of the same flight. Its fleet.logs."""
    fleet = _fleet_section(member.log, metadata)
    if fleet.id != member.id:
        raise NotAFleetMemberError(member.log, f"is the log of blimp {fleet.id!r}, not of blimp {member.id!r} "
                                               f"as {named_by.name} says")
    if logs is not None and fleet.logs != logs:
        raise NotAFleetMemberError(member.log, f"is blimp {member.id}'s log of another fleet flight than {named_by.name}'s")
    return fleet.logs


# ============================================================================ positions
@dataclass(frozen=True)
class _Track:
    """One blimp's positions and safety states, on the station's clock."""

    t: np.ndarray  # (K,) sorted, unique
    position: np.ndarray  # (K, 3) NED
    source: str | None
    state_t: np.ndarray  # (S,) times of known safety states, sorted (an event after a tick at the same time)
    airborne: np.ndarray  # (S,) bool: that state is not disarmed
    first_flying: float | None  # the first "flying" transition event
    first_record: float | None


def _read_track(path: Path) -> _Track:
    """One pass over a member's log: its mocap, its ticks' estimate and safety, its transition events."""
    from groundstation.logs.reader import read_records

    mocap_t: list[float] = []
    mocap_p: list[tuple[float, ...]] = []
    tick_t: list[float] = []
    tick_p: list[tuple[float, ...]] = []
    states: list[tuple[float, int, bool]] = []
    first_flying: float | None = None
    first_record: float | None = None
    for t, record in read_records(path, [FlightMetadata, MocapRecord, TickRecord, EventRecord]):
        if not math.isfinite(t):
            continue
        first_record = t if first_record is None else min(first_record, t)
        if isinstance(record, MocapRecord):
            if record.tracking_valid and len(record.position) == 3:
                mocap_t.append(t)
                mocap_p.append(record.position)
        elif isinstance(record, TickRecord):
            if record.state is not None and len(record.state) == 12 and record.valid is not False:
                tick_t.append(t)
                tick_p.append(record.state[6:9])
            if record.safety is not None:
                states.append((t, 0, record.safety != SafetyState.DISARMED))
        elif isinstance(record, EventRecord) and record.state is not None:
            if record.kind in (None, EventKind.TRANSITION):
                states.append((t, 1, record.state != SafetyState.DISARMED))
                if record.state == SafetyState.FLYING and (first_flying is None or t < first_flying):
                    first_flying = t
    times, positions = _usable(mocap_t, mocap_p)
    source_name: str | None = "mocap"
    if not len(times):  # no mocap in this log (a simulation's, or a blimp never seen): the estimate's positions
        times, positions = _usable(tick_t, tick_p)
        source_name = "tick" if len(times) else None
    states.sort(key=lambda s: (s[0], s[1]))
    return _Track(times, positions, source_name, np.array([s[0] for s in states], dtype=float),
                  np.array([s[2] for s in states], dtype=bool), first_flying, first_record)


def _usable(t: list[float], p: list[tuple[float, ...]]) -> tuple[np.ndarray, np.ndarray]:
    """Samples with a finite position, sorted by time, one per time (the first logged)."""
    times = np.array(t, dtype=float)
    positions = np.array(p, dtype=float).reshape(-1, 3)
    keep = np.isfinite(positions).all(axis=1)
    times, positions = times[keep], positions[keep]
    order = np.argsort(times, kind="stable")
    times, positions = times[order], positions[order]
    times, first = np.unique(times, return_index=True)
    return times, positions[first]


def _resample(track: _Track, grid: np.ndarray) -> np.ndarray:
    """The track's positions at the grid's times (G, 3) while the blimp was airborne, NaN elsewhere: linear between
    two of its airborne samples at most MAX_GAP_S apart (never towards a sample taken while it was disarmed)."""
    out = np.full((len(grid), 3), math.nan)
    keep = _airborne_at(track, track.t)
    t, p = track.t[keep], track.position[keep]
    n = len(t)
    if n == 0:
        return out
    lo = np.searchsorted(t, grid, side="right") - 1
    hi = np.searchsorted(t, grid, side="left")
    valid = (lo >= 0) & (hi < n)
    lo_c, hi_c = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
    valid &= (t[hi_c] - t[lo_c]) <= MAX_GAP_S
    valid &= _airborne_at(track, grid)
    for axis in range(3):
        out[:, axis] = np.interp(grid, t, p[:, axis])
    out[~valid] = math.nan
    return out


def _airborne_at(track: _Track, times: np.ndarray) -> np.ndarray:
    """Whether the blimp was airborne at each time: the newest safety state known at or before it is not disarmed
    (before the first known state: not airborne)."""
    if not len(track.state_t):
        return np.zeros(len(times), dtype=bool)
    at = np.searchsorted(track.state_t, times, side="right") - 1
    return (at >= 0) & track.airborne[np.clip(at, 0, len(track.airborne) - 1)]


def _approach(t: np.ndarray, positions: np.ndarray, ids: list[str], t_ref: float) -> Approach | None:
    found = closest_approach(t, positions, ids)
    if found is None:
        return None
    return Approach(found.distance_m, found.t, found.t - t_ref, found.ids)


# ============================================================================ building
def build_fleet_report(path: str | Path, *, bridge_clock_offset_s: float | None = None) -> FleetReport:
    """Read every log of a fleet's flight and compute its report (see the module docstring).

    `path` is the flight's manifest (`<stem>.fleet.json`) or any member's log (`<stem>-<id>.mcap`).
    `bridge_clock_offset_s` is passed to each member's `build_report`.
    Raises MissingMemberLogError when a member's log is not there, NotAFleetMemberError for a log that is not a member
    of this flight (a single blimp's log included), FleetReportError for a file that is not a manifest, and
    groundstation.logs.format.FlightLogError for a member that is not a flight log at all.
    """
    from groundstation.logs.reader import read_flight_metadata

    path = Path(path)
    manifest: FleetManifest | None = None
    if is_fleet_manifest(path):
        members, manifest, log_stem = _members_from_manifest(path)
    else:
        members, log_stem = _members_from_log(path)
    if len({m.id for m in members}) != len(members):
        raise FleetReportError(path, f"names a blimp twice: {[m.id for m in members]}")

    logs: dict[str, str] | None = None
    indices: list[int | None] = []
    for member in members:
        metadata = read_flight_metadata(member.log)
        logs = _check_member(member, metadata, logs, path if logs is None else members[0].log)
        indices.append(metadata.fleet.index if metadata.fleet is not None else None)

    reports = [build_report(m.log, bridge_clock_offset_s=bridge_clock_offset_s) for m in members]
    tracks = [_read_track(m.log) for m in members]

    flying = [tr.first_flying for tr in tracks if tr.first_flying is not None]
    firsts = [tr.first_record for tr in tracks if tr.first_record is not None]
    reference = "flying" if flying else "first record"
    t_ref: float | None = min(flying) if flying else (min(firsts) if firsts else None)

    ids = [m.id for m in members]
    grid = np.unique(np.concatenate([tr.t for tr in tracks])) if tracks else np.zeros(0)
    positions = np.stack([_resample(tr, grid) for tr in tracks], axis=1) if len(grid) else np.zeros((0, len(ids), 3))
    base = t_ref if t_ref is not None else 0.0
    closest = _approach(grid, positions, ids, base)
    pairs = []
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            pair = _approach(grid, positions[:, [i, j]], [ids[i], ids[j]], base)
            if pair is not None:
                pairs.append(pair)

    blimps = tuple(_member_report(m, index, report, track)
                   for m, index, report, track in zip(members, indices, reports, tracks))
    states = [b.final_state for b in blimps]
    final_state = SafetyState.ABORTED.value if SafetyState.ABORTED in states else states[0]
    station_sep = station_closest = None
    if manifest is not None:
        station_sep = manifest.min_separation_m
        station_closest = None if manifest.closest is None else to_plain(manifest.closest)
    return FleetReport(path, log_stem, blimps, final_state, closest, tuple(pairs), reference, t_ref,
                       station_sep, station_closest)


def _member_report(member: _Member, index: int | None, report: FlightReport, track: _Track) -> FleetMemberReport:
    flying = report.tracking.flying
    deadlines = report.deadlines
    transitions = [e for e in report.safety.events if e.kind == EventKind.TRANSITION and e.state is not None]
    flown = report.safety.ticks_by_state.get(SafetyState.FLYING, 0) > 0 or any(
        e.state == SafetyState.FLYING for e in transitions)
    return FleetMemberReport(
        id=member.id, index=index, log=member.log, final_state=report.safety.final_state,
        reason=transitions[-1].reason if transitions else None, flown=flown,
        mean_position_error_m=None if flying is None else flying.mean_position_error_m,
        peak_roll_deg=None if flying is None else flying.peak_roll_deg,
        peak_pitch_deg=None if flying is None else flying.peak_pitch_deg,
        deadline_misses=None if deadlines is None else deadlines.deadline_misses,
        releases=None if deadlines is None else deadlines.releases,
        deadline_source=None if deadlines is None else deadlines.source,
        position_source=track.source, position_samples=len(track.t), airborne_samples=int(_airborne_at(track, track.t).sum()),
        report=report,
    )


# ============================================================================ the terminal form
def format_fleet_report(report: FleetReport) -> str:
    """The terminal form: a header, one line per blimp, then the closest approach (and each pair's, for 3 or more)."""

    def num(value: float | int | None, spec: str) -> str:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return format("--", ">" + spec.split(".")[0].rstrip("df"))
        return format(value, spec)

    stem = Path(report.log_stem)
    logs = stem.parent / f"{stem.stem}-<id>{stem.suffix}"
    lines = [f"Fleet report: {logs}: {len(report.blimps)} blimps, final state {report.final_state or 'unknown'}",
             f"{'blimp':<6}{'state':<10}{'mean err m':>11}{'peak roll':>10}{'peak pitch':>11}{'misses/releases':>17}  log"]
    for b in report.blimps:
        deadlines = f"{num(b.deadline_misses, 'd')}/{num(b.releases, 'd')}" if b.deadline_misses is not None else "--"
        lines.append(f"{b.id:<6}{b.final_state or '?':<10}{num(b.mean_position_error_m, '11.3f')}"
                     f"{num(b.peak_roll_deg, '10.2f')}{num(b.peak_pitch_deg, '11.2f')}{deadlines:>17}  {b.log.name}")
    by_source: dict[str, list[str]] = {}
    for b in report.blimps:
        by_source.setdefault(b.position_source or "none", []).append(b.id)
    names = {"mocap": "mocap", "tick": "the tick estimate", "none": "no positions"}
    where = " and ".join(f"{names[s]} ({', '.join(ids)})" for s, ids in by_source.items())
    when = "since the first take-off" if report.time_reference == "flying" else "since the first record (no take-off)"
    c = report.closest
    if c is None:
        lines.append("closest approach: none (never two blimps airborne with known positions at once)")
    else:
        lines.append(f"closest approach {c.distance_m:.3f} m between {c.between[0]} and {c.between[1]} "
                     f"at t = {c.t_flight:.2f} s")
    lines.append(f"  t {when}; positions from {where}; airborne samples only")
    if len(report.blimps) > 2:
        for p in report.pairs:
            lines.append(f"  {p.between[0]}-{p.between[1]}: {p.distance_m:.3f} m at t = {p.t_flight:.2f} s")
    if report.station_min_separation_m is not None:
        lines.append(f"  the station's live figure (estimates while the fans could run): "
                     f"{report.station_min_separation_m:.3f} m")
    return "\n".join(lines)
