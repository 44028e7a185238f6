"""Frame-triggered ticks (groundstation.realtime.frame_loop): a frame releases its tick at once, every N-th frame with
a divisor; coalesced frames are missed releases, lost ones are counted apart; the watchdog releases ticks when
frames stop; the preparation runs before the next expected frame; a late command misses its deadline."""

from __future__ import annotations

import asyncio
import itertools
import time

import pytest

from groundstation.realtime.frame_loop import FrameTriggeredLoop
from groundstation.realtime.loop import DeadlineMonitor
from groundstation.realtime.timerfd import timerfd_supported

TIMERS = [pytest.param("timerfd", marks=pytest.mark.skipif(not timerfd_supported(), reason="needs Linux timerfd")),
          "asyncio"]


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 30.0))


def test_each_frame_releases_its_tick_at_once_and_the_divisor_skips_frames():
    async def main():
        seen = []
        loop = FrameTriggeredLoop(120.0, lambda release, k, missed: seen.append((release, k, missed)), divisor=3,
                                  watchdog_intervals=50)
        loop.start()
        for n in range(1, 31):
            now = time.monotonic()
            loop.frame(n, now)
        loop.stop()
        return seen, loop

    seen, loop = run(main())
    assert [k for _, k, _ in seen] == list(range(10))  # frames 1, 4, 7, ..., 28
    assert loop.monitor.ticks == 10 and loop.monitor.deadline_misses == 0
    assert loop.monitor.summary().trigger == "frame"


def test_coalesced_frames_are_missed_releases_with_their_lateness_and_lost_frames_are_counted_apart():
    async def main():
        loop = FrameTriggeredLoop(100.0, lambda *a: None, watchdog_intervals=50)
        loop.start()
        t = time.monotonic()
        loop.frame(1, t)
        loop.frame(4, t + 0.03, coalesced=2)  # frames 2 and 3 were in the socket too, superseded by 4
        loop.frame(10, t + 0.09)  # 5..9 never arrived
        loop.stop()
        return loop.monitor

    monitor = run(main())
    assert monitor.missed_releases == 2 and monitor.dropped_frames == 5
    assert monitor.releases == 5 and monitor.lateness.summary()["count"] == 5  # every release is in the lateness histogram


def test_a_command_after_the_budget_misses_its_deadline():
    monitor = DeadlineMonitor(100.0, 0.5, trigger="frame")  # 5 ms after the frame

    def tick(release, k, missed):
        monitor.report_command_out(release + (0.001 if k == 0 else 0.007))

    async def main():
        loop = FrameTriggeredLoop(100.0, tick, monitor=monitor, watchdog_intervals=50)
        loop.start()
        loop.frame(1, time.monotonic())
        loop.frame(2, time.monotonic())
        loop.stop()

    run(main())
    assert monitor.overruns == 1 and monitor.streak == 1 and monitor.budget_ns == 5_000_000


@pytest.mark.parametrize("timer", TIMERS)
def test_the_watchdog_ticks_when_frames_stop(timer):
    async def main():
        seen = []
        loop = FrameTriggeredLoop(100.0, lambda release, k, missed: seen.append(time.monotonic()), watchdog_intervals=3,
                                  timer=timer)
        loop.start()
        for n in range(1, 11):
            loop.frame(n, time.monotonic())
            await asyncio.sleep(0.01)
        stopped = time.monotonic()
        await asyncio.sleep(0.3)  # no frames: the watchdog every 30 ms
        loop.stop()
        return seen, stopped, loop.monitor

    seen, stopped, monitor = run(main())
    after = [t for t in seen if t > stopped]
    assert 3 <= len(after) <= 11 and monitor.watchdog_releases == len(after)
    gaps = [b - a for a, b in itertools.pairwise(after)]
    assert all(g > 0.025 for g in gaps)  # never sooner than the watchdog interval
    assert monitor.deadline_misses == 0


@pytest.mark.parametrize("timer", TIMERS)
def test_the_preparation_runs_shortly_before_the_next_frame_is_due(timer):
    async def main():
        prepared, arrivals = [], []
        loop = FrameTriggeredLoop(50.0, lambda *a: None, watchdog_intervals=50, timer=timer,
                                  prepare=lambda: prepared.append(time.monotonic()), prepare_lead_s=0.005)
        loop.start()
        for n in range(1, 21):
            now = time.monotonic()
            arrivals.append(now)
            loop.frame(n, now)
            await asyncio.sleep(0.02)
        loop.stop()
        return prepared, arrivals, loop

    prepared, arrivals, loop = run(main())
    assert len(prepared) >= 15 and loop.prepared == len(prepared)
    # each preparation lies between a frame and the next one, no earlier than 20 - 5 = 15 ms after the frame
    for p in prepared:
        before = max(a for a in arrivals if a < p)
        assert p - before >= 0.0149
