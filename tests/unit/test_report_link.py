"""The report's link section recomputed from a log's ticks and bridge timing (analysis/report_link.py)."""

from __future__ import annotations

import pytest

from groundstation.analysis.report_link import format_link, link_report
from groundstation.records import BridgeTimingRecord, LinkHealthRecord, SafetyState, TickRecord


def flight(lost: set[int], late: dict[int, float], offset_s: float = 0.0):
    """100 armed ticks at 100 Hz (and 10 disarmed before them); the bridge applies all but `lost`, 2 ms after the
    publish unless `late` says otherwise; its clock is `offset_s` ahead."""
    ticks = [TickRecord(k=i, seq=i, t_publish=i * 0.01, safety=SafetyState.DISARMED) for i in range(1, 11)]
    ticks += [TickRecord(k=i, seq=i, t_publish=i * 0.01, safety=SafetyState.FLYING) for i in range(11, 111)]
    timing = [BridgeTimingRecord(i, i * 0.01, i * 0.01 + late.get(i, 0.002) + offset_s, i * 0.01 + 0.003 + offset_s)
              for i in range(11, 111) if i not in lost]
    return ticks, timing


def test_delivery_delay_and_the_longest_gap():
    ticks, timing = flight(lost={50, 51, 52, 53}, late={80: 0.040})
    r = link_report(ticks, timing, [], 0.0)
    assert r is not None
    assert (r.commands_sent, r.commands_applied) == (100, 96)
    assert r.delivery_ratio == pytest.approx(0.96)
    assert r.delay_p50_ms == pytest.approx(2.0) and r.delay_max_ms == pytest.approx(40.0)
    assert r.longest_gap_ms == pytest.approx(50.0)  # 49 -> 54, five periods
    text = "\n".join(format_link(r))
    assert "armed commands 100, applied 96 (96.0%)" in text and "longest gap 50.0 ms" in text


def test_a_lab_flight_needs_the_bridge_clock_offset_for_the_delay_but_not_for_the_gap():
    ticks, timing = flight(lost=set(), late={}, offset_s=3600.0)
    without = link_report(ticks, timing, [], None)
    assert without is not None and without.delay_p50_ms is None and without.longest_gap_ms == pytest.approx(10.0)
    with_offset = link_report(ticks, timing, [], 3600.0)
    assert with_offset is not None and with_offset.delay_p50_ms == pytest.approx(2.0, abs=1e-6)


def test_the_live_records_warnings_are_listed_by_kind():
    ticks, timing = flight(lost=set(), late={})
    health = [LinkHealthRecord(0.8, 1.0, 30.0, 10.0, 1.0, 1.0, 120.0, ("commands applied 80% < 90%",
                                                                         "command delay p99 30 ms > 10 ms")),
              LinkHealthRecord(0.7, 1.0, 12.0, 10.0, 1.0, 1.0, 120.0, ("commands applied 70% < 90%",)),
              LinkHealthRecord(1.0, 1.0, 1.0, 10.0, 1.0, 1.0, 120.0, ())]
    r = link_report(ticks, timing, health, 0.0)
    assert r is not None
    assert (r.live_records, r.live_warned) == (3, 2)
    assert r.live_worst_delivery == pytest.approx(0.7) and r.live_worst_delay_p99_ms == pytest.approx(30.0)
    assert r.warnings == ("commands applied", "command delay p99")


def test_no_section_for_a_flight_that_never_armed():
    ticks, _ = flight(lost=set(), late={})
    assert link_report(ticks[:10], [], [], 0.0) is None
    assert format_link(None) == []
