"""The report's runtime-assurance section: how often the backup took over and why, how long it flew, and how close
the blimp came to each wall of the room (the `sim --json` figures, from a flight log; docs/report.md).

Switches are counted from the ticks' `rta_mode` (a simulator's log has no events), their reasons from the `rta`
events where the log has them. The closest approach uses the true state where the log has a truth channel (an
emulated or simulated flight), else the estimate; the room is the flight's own (`room` of the logged config).
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.control.room import walls
from groundstation.records import EventKind, EventRecord, RtaMode, SafetyState, TickRecord

_NUMBER = re.compile(r"[-+]?\d+(\.\d+)?")


@dataclass(frozen=True)
class RtaReport:
    rta: bool                      # the runtime assurance ran (some tick has a mode)
    ticks: int                     # ticks it decided
    rta_switches: int              # to the backup
    rta_releases: int              # back to the nominal controller
    rta_backup_s: float            # time on the backup
    rta_backup_fraction: float     # of the ticks it decided
    reasons: dict[str, int]        # switches to the backup by reason (its numbers as #)
    room_min_margin_m: float | None  # the blimp's surface nearest any wall (negative: through it)
    room_margins_m: dict[str, float] = field(default_factory=dict)  # ... per wall
    margin_source: str = "estimate"  # "truth" or "estimate"
    aborted: bool = False
    reason: str | None = None       # the abort's


def rta_report(ticks: Sequence[TickRecord], events: Sequence[tuple[float, EventRecord]], positions: np.ndarray,
               from_truth: bool, room: Any, dt: float) -> RtaReport:
    """`positions` (N, 3): the blimp's NED position at each tick (nan where unknown); `room`: RoomSettings; `dt`:
    the tick period where a tick does not say its own."""
    modes = [tick.rta_mode for tick in ticks]
    decided = [m for m in modes if m is not None]
    switches = releases = 0
    previous = RtaMode.NOMINAL
    for mode in decided:
        switches += mode == RtaMode.BACKUP and previous != RtaMode.BACKUP
        releases += mode == RtaMode.NOMINAL and previous == RtaMode.BACKUP
        previous = mode
    backup = sum(1 for m in decided if m == RtaMode.BACKUP)
    backup_s = sum(tick.dt or dt for tick in ticks if tick.rta_mode == RtaMode.BACKUP)  # a tick's own period
    reasons = Counter(_reason_kind(e.reason) for _, e in events
                      if e.kind == EventKind.RTA and e.reason.startswith(f"{RtaMode.BACKUP}:"))
    margins = _closest_approach(positions, room)
    aborts = [e.reason for _, e in events if e.kind == EventKind.TRANSITION and e.state == SafetyState.ABORTED]
    return RtaReport(bool(decided), len(decided), switches, releases, backup_s, backup / len(decided) if decided else 0.0,
                     dict(reasons), min(margins.values()) if margins else None, margins,
                     "truth" if from_truth else "estimate", bool(aborts), aborts[0] if aborts else None)


def _reason_kind(reason: str) -> str:
    """'backup: predicted breach: 0.060 m from the x_max wall' -> 'predicted breach: # m from the x_max wall'."""
    return _NUMBER.sub("#", reason.split(":", 1)[1].strip())


def _closest_approach(positions: np.ndarray, room: Any) -> dict[str, float]:
    """The smallest margin to each wall over the positions (nan rows skipped)."""
    known = positions[np.isfinite(positions).all(axis=1)] if len(positions) else positions
    if not len(known):
        return {}
    r = float(room.blimp_radius_m)
    out = {}
    for w in walls(room):
        along = known[:, w.axis]
        h = (along.min() - w.bound if w.sign > 0 else w.bound - along.max()) - r
        out[w.name] = float(h) if math.isfinite(h) else math.nan
    return out
