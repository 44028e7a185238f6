"""Fixed-rate loop and deadline monitor: real asyncio loops with real timers, plus the histograms against hdrhistogram.

The VM running CI is shared and noisy: timing assertions check counts, orderings and generous bounds, never tight
absolute latencies.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import time

import numpy as np
import pytest
from hdrh.histogram import HdrHistogram

import groundstation.realtime.loop as loop_module
from groundstation.config import LoopSettings
from groundstation.realtime.latency_histogram import (
    HIGHEST_US,
    LOWEST_US,
    SIGNIFICANT_FIGURES,
    IntervalTracker,
    LatencyHistogram,
)
from groundstation.realtime.loop import DeadlineMonitor, DeadlineSummary, FixedRateLoop, period_ns_for
from groundstation.realtime.timerfd import create_periodic_timer, read_expirations, timerfd_supported

TIMERS = [
    pytest.param("timerfd", marks=pytest.mark.skipif(not timerfd_supported(), reason="needs Linux timerfd")),
    "asyncio",
]


def run_loop(rate_hz: float, seconds: float, timer: str, tick_body=None, **kwargs):
    """Run a FixedRateLoop for about `seconds` on a fresh event loop.

    Returns (loop, seen, span): seen = [(index, release, start, missed, streak)] per tick, span = (monotonic time
    just before start(), just after stop()): a busy machine stretches the sleep, so counts are checked against it.
    """
    seen: list[tuple[int, float, float, int, int]] = []
    holder: dict[str, FixedRateLoop] = {}
    span: list[float] = []

    def tick(release_time: float, index: int, missed: int) -> None:
        start = time.monotonic()
        seen.append((index, release_time, start, missed, holder["loop"].monitor.streak))
        if tick_body is not None:
            tick_body(index, holder["loop"])

    async def main() -> FixedRateLoop:
        fixed = FixedRateLoop(rate_hz, tick, timer=timer, **kwargs)
        holder["loop"] = fixed
        span.append(time.monotonic())
        fixed.start()
        await asyncio.sleep(seconds)
        fixed.stop()
        span.append(time.monotonic())
        await fixed.wait()
        return fixed

    fixed = asyncio.run(main())
    return fixed, seen, (span[0], span[1])


def releases_between(fixed: FixedRateLoop, t0: float, t1: float) -> int:
    """Releases of the loop's schedule in (t0, t1]."""
    period = fixed.period
    return math.floor((t1 - fixed.anchor) / period) - math.floor((t0 - fixed.anchor) / period)


# ============================================================================ histograms vs hdrhistogram
def log_uniform_values(n: int, seed: int = 1) -> list[int]:
    rng = random.Random(seed)
    return [int(10 ** rng.uniform(0, 7.7)) for _ in range(n)] + [0, 1, 2047, 2048, 4095, 4096, HIGHEST_US]


def test_record_and_percentiles_equal_hdrhistogram():
    values = log_uniform_values(20_000)
    ours = LatencyHistogram()
    theirs = HdrHistogram(LOWEST_US, HIGHEST_US, SIGNIFICANT_FIGURES)
    for v in values:
        ours.record(v)
        theirs.record_value(v)
    assert np.array_equal(ours.counts(), np.frombuffer(theirs.counts, dtype=np.uint64))
    wanted = [0.0, 1.0, 50.0, 90.0, 99.0, 99.9, 99.99, 100.0]
    assert ours.percentiles(wanted) == {p: theirs.get_value_at_percentile(p) for p in wanted}
    assert ours.total == theirs.get_total_count() == len(values)
    assert ours.max() == theirs.get_max_value() and ours.min() == theirs.get_min_value() == 0


def test_percentiles_are_within_three_significant_digits():
    values = log_uniform_values(5000, seed=7)
    hist = LatencyHistogram()
    for v in values:
        hist.record(v)
    exact = np.percentile(values, [50, 90, 99], method="inverted_cdf")
    got = hist.percentiles([50.0, 90.0, 99.0])
    for p, e in zip([50.0, 90.0, 99.0], exact):
        assert abs(got[p] - e) <= max(1, 0.002 * e)
    assert hist.mean() == pytest.approx(np.mean(values), rel=2e-3)


def test_histoblob_round_trip_and_merge():
    a, b, both = LatencyHistogram(), LatencyHistogram(), LatencyHistogram()
    for i, v in enumerate(log_uniform_values(3000, seed=3)):
        (a if i % 3 else b).record(v)
        both.record(v)
    blob = a.encode()
    assert isinstance(blob, str) and blob.isascii()
    # The blob is plain HdrHistogram V2: the library decodes it by itself.
    decoded_by_library = HdrHistogram.decode(blob)
    assert decoded_by_library.get_total_count() == a.total
    assert decoded_by_library.get_value_at_percentile(99.0) == a.percentiles([99.0])[99.0]
    merged = LatencyHistogram.decode(blob)
    merged.add(LatencyHistogram.decode(b.encode()))
    assert merged.total == both.total
    assert merged.percentiles() == both.percentiles()
    assert merged.max() == both.max()
    assert decoded_by_library.get_max_value() == a.max()


def test_out_of_range_values_are_clamped_and_counted():
    hist = LatencyHistogram()
    hist.record(-5)
    hist.record(10 * HIGHEST_US)
    assert (hist.underflows, hist.overflows, hist.total) == (1, 1, 2)
    assert hist.min() == 0 and hist.max() >= HIGHEST_US


def test_interval_tracker_sees_only_new_values():
    hist = LatencyHistogram()
    tracker = IntervalTracker(hist)
    for v in (100, 200, 50_000):
        hist.record(v)
    first = tracker.take((50.0, 99.0))
    assert first["count"] == 3 and first["max"] == pytest.approx(50_000, rel=1e-3)
    for v in (10, 20, 30):
        hist.record(v)
    second = tracker.take((50.0, 99.0))
    assert second == {"count": 3, "p50": 20, "p99": 30, "max": 30}
    assert tracker.take() == {"count": 0, "p99": 0, "max": 0}
    assert hist.max() == pytest.approx(50_000, rel=1e-3)  # the cumulative histogram kept everything


# ============================================================================ monitor with synthetic times
MS = 1_000_000


def test_monitor_records_swallowed_releases_with_their_would_be_lateness():
    mon = DeadlineMonitor(100.0)
    t0 = 10_000 * MS
    mon.begin_tick(t0, t0 + MS // 10, 0)
    mon.end_tick(t0 + 55 * MS)  # a 55 ms tick: overran its 10 ms deadline
    assert (mon.overruns, mon.streak) == (1, 1)
    # The loop gets control back at 55 ms: releases at 10..40 ms were swallowed, 50 ms is served 5 ms late.
    mon.begin_tick(t0 + 50 * MS, t0 + 55 * MS, 4)
    assert mon.streak == 5 and mon.deadline_misses == 5 and mon.missed_releases == 4
    mon.end_tick(t0 + 55 * MS + 200_000)
    assert mon.streak == 0 and mon.longest_streak == 5
    assert mon.lateness.total == mon.releases == 6
    counts = mon.lateness.counts()
    recorded = sorted(int(mon.lateness._lowest_values[i]) for i in np.flatnonzero(counts))
    assert recorded[0] == 100
    # 5, 15, 25, 35, 45 ms (to 3 significant digits).
    for got, expected in zip(recorded[1:], [5000, 15000, 25000, 35000, 45000]):
        assert abs(got - expected) <= expected * 1e-3


def test_monitor_counts_late_finish_as_miss_even_without_compute_overrun():
    mon = DeadlineMonitor(100.0)
    t0 = 1000 * MS
    mon.begin_tick(t0, t0 + 8 * MS, 0)  # started 8 ms late
    mon.end_tick(t0 + 11 * MS)  # 3 ms of compute, but past the 10 ms deadline
    assert mon.overruns == 1 and mon.streak == 1
    mon.begin_tick(t0 + 10 * MS, t0 + 11 * MS, 0)
    mon.end_tick(t0 + 12 * MS)
    assert mon.streak == 0 and mon.deadline_misses == 1


def test_monitor_reports_stages_snapshot_summary_and_blobs():
    mon = DeadlineMonitor(100.0)
    t0 = 1000 * MS
    for k in range(50):
        mon.begin_tick(t0 + k * 10 * MS, t0 + k * 10 * MS + 100_000 + k * 1000, 0)
        mon.report_sample_age(0.008 + k * 1e-5)
        mon.report_stage("arrival_to_publish", 0.002)
        mon.end_tick(t0 + k * 10 * MS + 400_000)
    mon.report_sample_age(float("nan"))
    mon.report_stage("arrival_to_publish", float("inf"))
    assert mon.invalid_reports == 2
    live = mon.live()  # telemetry's: snapshot's figures for the three, no stages, no recent interval taken
    snap = mon.snapshot()
    assert {k: live[k] for k in ("ticks", "deadline_misses", "streak")} == {k: snap[k] for k in ("ticks", "deadline_misses", "streak")}
    for name in ("lateness_us", "compute_us", "sample_age_us"):
        assert live[name] == {k: snap[name][k] for k in ("last", "p50", "p99", "max")}, name
    assert "stages_us" not in live
    assert snap["ticks"] == 50 and snap["deadline_misses"] == 0
    assert snap["lateness_us"]["last"] == 149 and snap["lateness_us"]["max"] == 149
    assert snap["lateness_us"]["recent_max"] == 149  # the first interval runs from the start
    assert snap["sample_age_us"]["p50"] == pytest.approx(8250, abs=15)
    assert snap["stages_us"]["arrival_to_publish"]["p99"] == 2000
    assert mon.snapshot()["lateness_us"]["recent_max"] == 0  # nothing new since the previous snapshot
    summary = mon.summary()
    assert summary.releases == 50 and summary.duration_s == pytest.approx(0.49)
    assert summary.compute_us["min"] == 251 and summary.compute_us["max"] == 300
    assert DeadlineSummary.from_dict(summary.as_dict()) == summary  # the logged form reads back
    assert DeadlineSummary.from_dict({"ticks": 3, "from_a_newer_version": 1}).ticks == 3  # tolerant of other versions
    blobs = mon.histoblobs()
    assert set(blobs) == {"lateness", "compute", "sample_age", "stage.arrival_to_publish"}
    assert LatencyHistogram.decode(blobs["sample_age"]).summary() == mon.sample_age.summary()


def test_period_is_whole_nanoseconds_and_rates_are_bounded():
    assert period_ns_for(100) == 10_000_000
    assert period_ns_for(120) == 8_333_333
    for bad in (0, -1, float("nan"), 1e6):
        with pytest.raises(ValueError):
            period_ns_for(bad)


# ============================================================================ the real loop
def test_timerfd_counts_expirations():
    if not timerfd_supported():
        pytest.skip("needs Linux timerfd")
    first = time.monotonic_ns() + 1_000_000
    fd = create_periodic_timer(first, 1_000_000)
    try:
        assert read_expirations(fd) == 0  # not due yet: non-blocking read, no exception
        time.sleep(0.021)
        before = time.monotonic_ns()
        count = read_expirations(fd)
        after = time.monotonic_ns()
        # Expirations at first + k ms: all of those up to the read, none after it.
        assert (before - first) // 1_000_000 + 1 <= count <= (after - first) // 1_000_000 + 1
        assert count >= 15
    finally:
        os.close(fd)


@pytest.mark.parametrize("timer", TIMERS)
def test_rate_is_exact_and_does_not_drift(timer):
    fixed, seen, span = run_loop(100.0, 2.0, timer)
    mon = fixed.monitor
    assert fixed.timer_kind == timer
    indices = [s[0] for s in seen]
    assert indices == sorted(set(indices))
    # Every release is accounted for: served + swallowed = releases from the first counted one to the last.
    assert mon.releases == indices[-1] - (indices[0] - seen[0][3]) + 1 == mon.lateness.total
    # ... and the schedule kept pace with the wall clock (the last release or two may still be pending at stop).
    assert releases_between(fixed, *span) - 3 <= mon.releases <= releases_between(fixed, *span)
    assert len(seen) >= 0.6 * mon.releases
    for index, release, start, _missed, _streak in seen:
        assert release == pytest.approx(fixed.anchor + index * 0.01, abs=1e-9)
        assert start >= release  # never early
    assert mon.lateness.underflows == 0
    lateness = np.array([s[2] - s[1] for s in seen])
    quarter = len(lateness) // 4
    assert np.median(lateness) < 0.005
    # No drift: the floor of the lateness (its 10th percentile, insensitive to noise) does not grow over the run.
    # A loop sleeping relative periods would gain its wake-up delay every tick: > 10 ms over these 200 ticks.
    assert np.percentile(lateness[-quarter:], 10) - np.percentile(lateness[:quarter], 10) < 0.002
    # The wall-clock span of the ticks is the schedule's span.
    assert seen[-1][2] - seen[0][2] == pytest.approx((indices[-1] - indices[0]) * 0.01, abs=0.02)


@pytest.mark.parametrize("timer", TIMERS)
def test_stalled_tick_counts_every_swallowed_release(timer):
    stalled: list[int] = []

    def body(index: int, fixed: FixedRateLoop) -> None:
        if index >= 20 and not stalled:
            stalled.append(index)
            time.sleep(0.055)

    fixed, seen, _span = run_loop(100.0, 0.6, timer, tick_body=body, anchor=time.monotonic() + 0.01)
    mon = fixed.monitor
    stall_at = stalled[0]
    pos = next(i for i, s in enumerate(seen) if s[0] == stall_at)
    after = seen[pos + 1]
    missed = after[3]
    # Releases at +10 .. +50 ms passed during the 55 ms stall; +50 ms is served, the four before it are not.
    assert 4 <= missed <= 6
    assert after[0] == stall_at + missed + 1
    # The tick after the stall sees the stalled tick's overrun plus every swallowed release: usually 5.
    assert after[4] == seen[pos][4] + 1 + missed
    assert mon.longest_streak >= 1 + missed >= 5
    assert mon.overruns >= 1 and mon.missed_releases == sum(s[3] for s in seen)
    assert mon.deadline_misses == mon.missed_releases + mon.overruns
    # The stall is in the compute histogram, and the lateness histogram holds the swallowed releases.
    assert mon.compute.max() >= 55_000
    assert mon.lateness.total == mon.releases == len(seen) + mon.missed_releases
    late = mon.lateness.counts()[mon.lateness._index_of(10_000):].sum()
    assert late >= missed
    assert mon.lateness.max() >= missed * 10_000
    # Once on time again the streak is back to zero.
    assert seen[-1][4] == 0 or mon.deadline_misses > 1 + missed


@pytest.mark.parametrize("rate_hz", [20.0, 500.0])
def test_extreme_rates(rate_hz):
    timer = "timerfd" if timerfd_supported() else "asyncio"
    fixed, seen, span = run_loop(rate_hz, 1.5, timer)
    mon = fixed.monitor
    expected = releases_between(fixed, *span)
    assert 1.4 * rate_hz <= expected and 0.95 * expected - 2 <= mon.releases <= expected
    assert len(seen) >= 0.5 * mon.releases  # most releases served even when the VM is busy
    assert mon.summary().rate_hz == rate_hz
    assert fixed.period == pytest.approx(1.0 / rate_hz)


@pytest.mark.parametrize("timer", TIMERS)
def test_stop_is_clean_and_idempotent(timer):
    ticks: list[int] = []

    async def main() -> None:
        fixed = FixedRateLoop(200.0, lambda t, i, m: ticks.append(i), timer=timer)
        fixed.start()
        assert fixed.running
        fd = getattr(fixed._timer, "_fd", None)
        await asyncio.sleep(0.1)
        fixed.stop()
        fixed.stop()
        await fixed.wait()
        await fixed.wait()
        count = len(ticks)
        await asyncio.sleep(0.05)  # ten periods: nothing more may run
        assert len(ticks) == count >= 10 and not fixed.running
        if fd is not None:
            with pytest.raises(OSError):
                os.fstat(fd)
        with pytest.raises(RuntimeError):
            fixed.start()

    asyncio.run(main())


def test_stop_before_start_and_from_inside_the_tick():
    async def main() -> None:
        never = FixedRateLoop(100.0, lambda t, i, m: None)
        never.stop()
        await never.wait()
        with pytest.raises(RuntimeError):
            never.start()

        seen: list[int] = []
        holder: list[FixedRateLoop] = []

        def tick(t: float, i: int, m: int) -> None:
            seen.append(i)
            if len(seen) == 5:
                holder[0].stop()

        fixed = FixedRateLoop(200.0, tick)
        holder.append(fixed)
        fixed.start()
        await asyncio.wait_for(fixed.wait(), 2.0)
        await asyncio.sleep(0.03)
        assert len(seen) == 5 and fixed.monitor.ticks == 5

    asyncio.run(main())


def test_tick_exception_stops_the_loop_and_reaches_wait():
    async def main() -> None:
        calls: list[int] = []

        def tick(t: float, i: int, m: int) -> None:
            calls.append(i)
            if len(calls) == 3:
                raise ZeroDivisionError("boom")

        fixed = FixedRateLoop(200.0, tick)
        fixed.start()
        with pytest.raises(ZeroDivisionError):
            await asyncio.wait_for(fixed.wait(), 2.0)
        await asyncio.sleep(0.03)
        assert len(calls) == 3 and not fixed.running

    asyncio.run(main())


def test_run_stops_when_cancelled():
    async def main() -> None:
        fixed = FixedRateLoop(100.0, lambda t, i, m: None)
        task = asyncio.create_task(fixed.run())
        await asyncio.sleep(0.1)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert not fixed.running and fixed.monitor.ticks >= 5

    asyncio.run(main())


def test_coroutine_tick_is_rejected():
    async def tick(t: float, i: int, m: int) -> None:
        pass

    with pytest.raises(TypeError):
        FixedRateLoop(100.0, tick)
    with pytest.raises(ValueError):
        FixedRateLoop(100.0, lambda t, i, m: None, monitor=DeadlineMonitor(50.0))


def test_anchor_in_the_past_starts_at_the_next_release_without_misses():
    before_start = time.monotonic()
    anchor = before_start - 1.0
    fixed, seen, _span = run_loop(100.0, 0.2, "timerfd" if timerfd_supported() else "asyncio", anchor=anchor)
    index, release, _start, missed, _ = seen[0]
    assert release == pytest.approx(anchor + index * 0.01, abs=1e-9)
    # The first release counted (served or swallowed) is at or after start(): the second before it is not missed.
    first_counted = anchor + (index - missed) * 0.01
    assert first_counted >= before_start - 1e-6 and index - missed >= 100
    assert fixed.monitor.releases == seen[-1][0] - (index - missed) + 1


def test_falls_back_to_asyncio_without_timerfd(monkeypatch):
    monkeypatch.setattr(loop_module, "timerfd_supported", lambda: False)
    fixed, seen, _span = run_loop(100.0, 0.15, "timerfd")
    assert fixed.timer_kind == "asyncio" and len(seen) >= 5


def test_falls_back_to_asyncio_when_timerfd_cannot_be_created(monkeypatch):
    if not timerfd_supported():
        pytest.skip("needs Linux timerfd")

    def no_more_fds(first_ns: int, period_ns: int) -> int:
        raise OSError(24, "Too many open files")

    monkeypatch.setattr(loop_module, "create_periodic_timer", no_more_fds)
    fixed, seen, _span = run_loop(100.0, 0.15, "timerfd")
    assert fixed.timer_kind == "asyncio" and len(seen) >= 5


def test_from_settings_uses_the_configured_rate_and_timer():
    fixed = FixedRateLoop.from_settings(LoopSettings(rate_hz=50.0, timer="asyncio"), lambda t, i, m: None)
    assert fixed.period_ns == 20_000_000 and fixed.requested_timer == "asyncio"
    assert fixed.monitor.rate_hz == 50.0
