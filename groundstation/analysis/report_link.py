"""The report's link section: the command link over the whole flight, recomputed from the log, and what the station
saw live (its `link_health` records, groundstation/flight/link_health.py).

Recomputed: the armed commands are the ticks logged while the fans could run (armed, flying, landing), each with its
seq and publish time; the applied ones are those with a `bridge_timing` record (one per command the bridge wrote).
Delivery is their ratio, the one-way delay is the bridge's receive time minus the publish time (on one clock: an
emulated flight; for a lab's, with the report's bridge clock offset, else not given), the longest gap is between two
applied commands' receive times (the bridge's own clock: needs no offset).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass

from groundstation.records import BridgeTimingRecord, LinkHealthRecord, SafetyState, TickRecord

_FANS_MAY_RUN = (SafetyState.ARMED, SafetyState.FLYING, SafetyState.LANDING)


@dataclass(frozen=True)
class LinkReport:
    commands_sent: int  # armed
    commands_applied: int
    delivery_ratio: float | None
    delay_p50_ms: float | None
    delay_p99_ms: float | None
    delay_max_ms: float | None
    longest_gap_ms: float | None
    live_records: int  # link_health records in the log
    live_warned: int  # of those, with a warning
    live_worst_delivery: float | None
    live_worst_delay_p99_ms: float | None
    warnings: tuple[str, ...]  # every distinct warning the station gave, first seen first


def _q(values: list[float], q: float) -> float | None:
    return values[min(len(values) - 1, int(q * len(values)))] if values else None


def link_report(ticks: Sequence[TickRecord], timing: Sequence[BridgeTimingRecord], health: Sequence[LinkHealthRecord],
                offset_s: float | None) -> LinkReport | None:
    """None when the log has neither armed ticks nor link records (a simulation, a flight that never armed)."""
    sent: dict[int, float] = {}
    for tick in ticks:
        if tick.safety in _FANS_MAY_RUN and tick.t_publish is not None and tick.seq is not None:
            sent[tick.seq] = tick.t_publish
    if not sent and not health:
        return None
    applied = [r for r in timing if r.seq in sent]
    delays: list[float] = []
    if offset_s is not None:  # bridge clock minus ours (0 on one host)
        delays = sorted((r.t_received - offset_s - sent[r.seq]) * 1e3 for r in applied)
    received = sorted(r.t_received for r in applied)
    gaps = [b - a for a, b in itertools.pairwise(received)]
    warnings = list(dict.fromkeys(re.split(r"\s\d", w)[0] for h in health for w in h.warnings))  # kinds, not figures
    return LinkReport(
        len(sent), len({r.seq for r in applied}), len({r.seq for r in applied}) / len(sent) if sent else None,
        _q(delays, 0.5), _q(delays, 0.99), delays[-1] if delays else None, max(gaps) * 1e3 if gaps else None,
        len(health), sum(1 for h in health if h.warnings),
        min((h.delivery_ratio for h in health if h.delivery_ratio is not None), default=None),
        max((h.delay_p99_ms for h in health if h.delay_p99_ms is not None), default=None), tuple(warnings))


def format_link(r: LinkReport | None) -> list[str]:
    if r is None:
        return []

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    ratio = "-" if r.delivery_ratio is None else f"{r.delivery_ratio:.1%}"
    lines = ["Link (station -> bridge)",
             f"  armed commands {r.commands_sent}, applied {r.commands_applied} ({ratio}); one-way delay p50 / p99 / max "
             f"{ms(r.delay_p50_ms)} / {ms(r.delay_p99_ms)} / {ms(r.delay_max_ms)} ms; longest gap {ms(r.longest_gap_ms)} ms"]
    if r.live_records:
        worst = "-" if r.live_worst_delivery is None else f"{r.live_worst_delivery:.0%}"
        lines.append(f"  live: {r.live_warned} of {r.live_records} link-health records warned; worst window: applied "
                     f"{worst}, delay p99 {ms(r.live_worst_delay_p99_ms)} ms")
        if r.warnings:
            lines.append("  warned of: " + ", ".join(r.warnings))
    return lines
