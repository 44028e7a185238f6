"""The fixed-rate control loop on the ground station's asyncio event loop, and its deadline monitor.

Release k of a loop is at exactly `anchor + k * period` (integer nanoseconds of CLOCK_MONOTONIC, the clock of
`time.monotonic()` and of the default asyncio loop), so wake-up delays never accumulate into drift.

Release timers (`LoopSettings.timer`):

* "timerfd" (Linux): a periodic absolute kernel timer whose file descriptor is watched with `loop.add_reader`.
  The loop wakes when the kernel timer fires (50-150 us late on the shared VM, mostly the vCPU's wake-up from
  idle), and the fd's expiration count says how many releases passed, so releases swallowed by a stall are
  counted exactly.
* "asyncio": `loop.call_at` on the same absolute schedule. Portable, but the epoll selector rounds its timeout up
  to whole milliseconds, so ticks run ~1-2 ms late (never early: an early wake-up re-arms).
  "timerfd" falls back to it, with a warning, where timerfd is unavailable or cannot be created.

An overrun is never followed by a burst of catch-up ticks: the next tick serves the latest release that has
passed, and the releases in between are reported as missed (to the tick and to the monitor).

`DeadlineMonitor` records, per tick, release lateness (tick start - ideal release), compute time (wall clock),
the age of the mocap sample used and any named latency stage the tick reports, in HdrHistograms with
coordinated-omission correction. Its per-tick cost is ~1 us, plus ~0.4 us per reported value; `snapshot()`
(60-130 us) is sized for 20 Hz telemetry and `summary()` / `histoblobs()` for the end-of-flight report and the log.
"""

from __future__ import annotations

import asyncio
import dataclasses
import inspect
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

from groundstation.realtime.latency_histogram import REPORT_PERCENTILES, IntervalTracker, LatencyHistogram
from groundstation.realtime.timerfd import create_periodic_timer, read_expirations, timerfd_supported

if TYPE_CHECKING:
    from groundstation.config import LoopSettings

log = logging.getLogger(__name__)

TimerKind = Literal["timerfd", "asyncio"]
TickCallback = Callable[[float, int, int], None]
"""tick(release_time, index, missed): release_time in seconds of time.monotonic(), index k of the release served,
missed = releases passed since the previous tick that were not served (0 normally)."""

_monotonic_ns = time.monotonic_ns


def period_ns_for(rate_hz: float) -> int:
    """The loop period in whole nanoseconds (every release time is anchor + k times this, exactly)."""
    if not (math.isfinite(rate_hz) and 0 < rate_hz <= 10_000):
        raise ValueError(f"rate_hz must be in (0, 10000], got {rate_hz!r}")
    return round(1e9 / rate_hz)


# ============================================================================ release timers
class ReleaseTimer(Protocol):
    """Calls `on_release(wake_ns, expirations)` on the event loop each time one or more releases have passed."""

    kind: str

    def start(self, first_ns: int, period_ns: int, on_release: Callable[[int, int], None]) -> None: ...

    def close(self) -> None: ...


class TimerfdReleaseTimer:
    """Releases from a Linux timerfd watched by the event loop's selector (microsecond wake-ups, counted overruns)."""

    kind = "timerfd"

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._fd = -1
        self._on_release: Callable[[int, int], None] | None = None

    def start(self, first_ns: int, period_ns: int, on_release: Callable[[int, int], None]) -> None:
        """Arm the kernel timer at `first_ns` (absolute CLOCK_MONOTONIC), period `period_ns`, and watch its fd."""
        self._on_release = on_release
        self._fd = create_periodic_timer(first_ns, period_ns)
        try:
            self._loop.add_reader(self._fd, self._readable)
        except BaseException:
            self.close()
            raise

    def _readable(self) -> None:
        expirations = read_expirations(self._fd)
        # Wake time taken after the read: every release the count includes is then at or before it.
        now = _monotonic_ns()
        if expirations and self._on_release is not None:
            self._on_release(now, expirations)

    def close(self) -> None:
        """Stop watching and close the fd (idempotent)."""
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            self._loop.remove_reader(fd)
            os.close(fd)
        self._on_release = None


class AsyncioReleaseTimer:
    """Releases from `loop.call_at` on an absolute schedule (millisecond-late wake-ups from epoll rounding)."""

    kind = "asyncio"

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._next_ns = 0
        self._period_ns = 0
        self._handle: asyncio.TimerHandle | None = None
        self._on_release: Callable[[int, int], None] | None = None

    def start(self, first_ns: int, period_ns: int, on_release: Callable[[int, int], None]) -> None:
        """Schedule the first release at `first_ns` (absolute CLOCK_MONOTONIC), then every `period_ns`."""
        self._next_ns, self._period_ns, self._on_release = first_ns, period_ns, on_release
        self._arm()

    def _arm(self) -> None:
        # Convert through the loop's own clock, which need not be time.monotonic() (uvloop's is not).
        delay = (self._next_ns - _monotonic_ns()) / 1e9
        self._handle = self._loop.call_at(self._loop.time() + delay, self._fire)

    def _fire(self) -> None:
        now = _monotonic_ns()
        if now < self._next_ns:
            # Woke early (loop clock rounding, uvloop's millisecond clock): a tick must never start before its release.
            self._arm()
            return
        expirations = (now - self._next_ns) // self._period_ns + 1
        self._next_ns += expirations * self._period_ns
        on_release = self._on_release
        if on_release is not None:
            on_release(now, expirations)
        if self._on_release is not None:  # not closed by the callback
            self._arm()

    def close(self) -> None:
        """Cancel the pending release (idempotent)."""
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        self._on_release = None


def make_release_timer(kind: TimerKind, loop: asyncio.AbstractEventLoop) -> ReleaseTimer:
    """The requested timer, or the asyncio one (with a warning) when timerfd is not available here."""
    if kind == "timerfd":
        if timerfd_supported():
            return TimerfdReleaseTimer(loop)
        log.warning("timerfd is not available on this platform: using asyncio call_at (millisecond precision)")
        return AsyncioReleaseTimer(loop)
    if kind == "asyncio":
        return AsyncioReleaseTimer(loop)
    raise ValueError(f'timer must be "timerfd" or "asyncio", got {kind!r}')


# ============================================================================ deadline monitor
HistogramSummary = dict[str, float | int]
"""count, min, mean, p50, p90, p99, p99.9 and max of one histogram, in microseconds (LatencyHistogram.summary)."""


@dataclass(frozen=True)
class DeadlineSummary:
    """A deadline monitor's end-of-flight figures (`DeadlineMonitor.summary()`); logged as its `as_dict()` in the
    deadline record, and read back with `from_dict` (tolerant: a key an older log lacks takes its default)."""

    trigger: str = "timer"
    rate_hz: float = 0.0
    period_us: float = 0.0
    budget_us: float = 0.0
    watchdog_releases: int = 0  # frame-triggered: ticks released because no frame came (the release schedule's)
    dropped_frames: int = 0  # frame-triggered: frame numbers that never arrived (the release schedule's)
    duration_s: float = 0.0
    releases: int = 0
    ticks: int = 0
    deadline_misses: int = 0
    missed_releases: int = 0
    overruns: int = 0
    longest_streak: int = 0
    invalid_reports: int = 0
    percentiles: list[str] = field(default_factory=list)
    lateness_us: HistogramSummary = field(default_factory=dict)
    compute_us: HistogramSummary = field(default_factory=dict)
    sample_age_us: HistogramSummary = field(default_factory=dict)
    stages_us: dict[str, HistogramSummary] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The logged form (the deadline record's `summary`): the fields by name, in order."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> DeadlineSummary:
        """The summary of a logged deadline record; unknown keys are ignored, missing ones take their default."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in (data or {}).items() if k in names})


def _since_start(hist: LatencyHistogram) -> dict[str, int]:
    """p50, p99 and max of a histogram since its start (microseconds): what `live` and `snapshot` show of it."""
    p = hist.percentiles((50.0, 99.0))
    return {"p50": p[50.0], "p99": p[99.0], "max": hist.max()}


class DeadlineMonitor:
    """Per-tick timing of a control loop: lateness, compute time, sample age, named stages, deadline misses.

    A deadline is the release plus the budget: with a fixed-rate loop (the default budget, one period) the command
    for release k must be out before release k + 1; with frame-triggered ticks (groundstation.realtime.frame_loop)
    the release is the frame's arrival and the budget a fraction of the tick interval. The command's time is what
    the tick reports with `report_command_out` (else the tick's end). Misses are
    (a) releases swallowed by a stall, never served (`missed_releases`), and (b) served ticks that finished after
    their deadline (`overruns`). A tick that sleeps 55 ms at 100 Hz is one overrun plus four swallowed releases:
    five misses, a streak of five. The lateness histogram counts every release, served or not: a swallowed release
    is recorded with the lateness it would have had if it had run when the loop got control back (coordinated
    omission correction, as HdrHistogram's expected-interval recording).

    All histograms are integer microseconds (`LatencyHistogram`).
    """

    def __init__(self, rate_hz: float, budget_fraction: float = 1.0, trigger: str = "timer") -> None:
        self.trigger = trigger
        self.budget_fraction = float(budget_fraction)
        self.rate_hz = float(rate_hz)
        self.period_ns = period_ns_for(rate_hz)
        self.budget_ns = round(self.period_ns * self.budget_fraction)
        self.watchdog_releases = 0  # frame-triggered: ticks the watchdog released because no frame came
        self.dropped_frames = 0  # frame-triggered: frame numbers that never arrived (the camera's or the network's loss)
        self._command_ns: int | None = None
        self.lateness = LatencyHistogram()
        self.compute = LatencyHistogram()
        self.sample_age = LatencyHistogram()
        self.stages: dict[str, LatencyHistogram] = {}
        self.ticks = 0
        self.missed_releases = 0
        self.overruns = 0
        self.streak = 0
        """Consecutive deadline misses up to now; inside a tick: the misses just before it (the supervisor's input)."""
        self.longest_streak = 0
        self.invalid_reports = 0
        self.first_release_ns: int | None = None
        self.last_release_ns: int | None = None
        self.last_lateness_us = 0
        self.last_compute_us = 0
        self.last_sample_age_us = 0
        self._start_ns = 0
        self._intervals = {name: IntervalTracker(hist) for name, hist in self.histograms().items()}

    def retime(self, rate_hz: float) -> None:
        """Take a new tick rate (frame-triggered ticks follow the camera's measured rate); the budget scales with it."""
        self.rate_hz = float(rate_hz)
        self.period_ns = period_ns_for(rate_hz)
        self.budget_ns = round(self.period_ns * self.budget_fraction)

    @property
    def deadline_misses(self) -> int:
        """Swallowed releases plus served ticks that finished after their deadline."""
        return self.missed_releases + self.overruns

    @property
    def releases(self) -> int:
        """Releases accounted for since start: served plus swallowed (= the lateness histogram's count)."""
        return self.ticks + self.missed_releases

    # ------------------------------------------------------------------ called by the loop
    def begin_tick(self, release_ns: int, start_ns: int, missed: int) -> None:
        """A tick for release `release_ns` starts at `start_ns`; `missed` releases before it were swallowed."""
        lateness_ns = start_ns - release_ns
        record = self.lateness.record
        record(lateness_ns // 1000)
        if missed:
            self.missed_releases += missed
            self.streak += missed
            if self.streak > self.longest_streak:
                self.longest_streak = self.streak
            # Swallowed release k - j could have started now at the earliest: j periods later than release k.
            # (0.3 us each: even a 10 s stall at 500 Hz costs 1.5 ms once, after the stall.)
            period_ns = self.period_ns
            for j in range(1, missed + 1):
                record((lateness_ns + j * period_ns) // 1000)
        if self.first_release_ns is None:
            self.first_release_ns = release_ns
        self.last_release_ns = release_ns
        self.last_lateness_us = lateness_ns // 1000
        self._start_ns = start_ns
        self._command_ns = None
        self.ticks += 1

    def end_tick(self, end_ns: int) -> None:
        """The tick begun last finished at `end_ns`; it missed its deadline if its command (or, when it reported
        none, its end) came later than release + budget."""
        compute_us = (end_ns - self._start_ns) // 1000
        self.compute.record(compute_us)
        self.last_compute_us = compute_us
        out_ns = end_ns if self._command_ns is None else self._command_ns
        if out_ns > self.last_release_ns + self.budget_ns:  # type: ignore[operator]
            self.overruns += 1
            self.streak += 1
            if self.streak > self.longest_streak:
                self.longest_streak = self.streak
        else:
            self.streak = 0

    # ------------------------------------------------------------------ called by the tick
    def report_command_out(self, t_s: float) -> None:
        """The tick's command left at `t_s` (monotonic seconds): the time its deadline is judged by."""
        self._command_ns = round(t_s * 1e9)

    def report_sample_age(self, age_s: float) -> None:
        """Age of the mocap sample the command was computed from: mid-exposure to command publish, seconds."""
        try:
            age_us = int(age_s * 1e6)
        except (ValueError, OverflowError):  # NaN or inf from a broken timestamp: count it, never raise in a tick
            self.invalid_reports += 1
            return
        self.sample_age.record(age_us)
        self.last_sample_age_us = age_us

    def report_stage(self, name: str, seconds: float) -> None:
        """A named latency stage of this tick, in seconds (e.g. "arrival_to_publish", "qp_solve")."""
        hist = self.stages.get(name)
        if hist is None:
            hist = self.stages[name] = LatencyHistogram()
            self._intervals[f"stage.{name}"] = IntervalTracker(hist)
        try:
            value_us = int(seconds * 1e6)
        except (ValueError, OverflowError):
            self.invalid_reports += 1
            return
        hist.record(value_us)

    # ------------------------------------------------------------------ reading
    def histograms(self) -> dict[str, LatencyHistogram]:
        """Every histogram by name: lateness, compute, sample_age, then the stages under "stage.<name>"."""
        out = {"lateness": self.lateness, "compute": self.compute, "sample_age": self.sample_age}
        out.update({f"stage.{name}": hist for name, hist in self.stages.items()})
        return out

    def live(self) -> dict[str, Any]:
        """What live telemetry shows, in `snapshot`'s shape: the counts, and p50/p99/max since the start of lateness,
        compute and sample age. Without the stages and the "recent" intervals that `snapshot` adds, which nothing
        live reads: measured 30 against 167 us a call with 8 histograms, paid per blimp at telemetry.rate_hz (320
        calls a second for 16 blimps at 20 Hz)."""
        out: dict[str, Any] = {"ticks": self.ticks, "deadline_misses": self.deadline_misses, "streak": self.streak}
        hists = self.histograms()
        for name, last in self._last_values().items():
            out[f"{name}_us"] = {"last": last, **_since_start(hists[name])}
        return out

    def _last_values(self) -> dict[str, int]:
        """The newest value of each of the three per-tick histograms, by name."""
        return {"lateness": self.last_lateness_us, "compute": self.last_compute_us, "sample_age": self.last_sample_age_us}

    def snapshot(self) -> dict[str, Any]:
        """Small dict for live telemetry (~0.2 ms; call at 10-20 Hz). Each call starts a new "recent" interval.

        Per histogram (microseconds): last value, p50/p99/max since the start, and p99/max since the previous
        snapshot ("recent_p99", "recent_max"). Stage histograms appear under "stages".
        """
        out: dict[str, Any] = {
            "ticks": self.ticks,
            "deadline_misses": self.deadline_misses,
            "missed_releases": self.missed_releases,
            "overruns": self.overruns,
            "streak": self.streak,
            "longest_streak": self.longest_streak,
        }
        last = self._last_values()
        stages: dict[str, Any] = {}
        for name, hist in self.histograms().items():
            recent = self._intervals[name].take((99.0,))
            entry = {**_since_start(hist), "recent_p99": recent["p99"], "recent_max": recent["max"]}
            if name in last:
                out[f"{name}_us"] = {"last": last[name], **entry}
            else:
                stages[name.removeprefix("stage.")] = entry
        out["stages_us"] = stages
        return out

    def summary(self) -> DeadlineSummary:
        """Everything the end-of-flight report needs: counts, rates and per-histogram percentiles (microseconds)."""
        span_ns = 0 if self.first_release_ns is None else self.last_release_ns - self.first_release_ns  # type: ignore[operator]
        return DeadlineSummary(
            trigger=self.trigger, rate_hz=self.rate_hz, period_us=self.period_ns / 1000, budget_us=self.budget_ns / 1000,
            watchdog_releases=self.watchdog_releases, dropped_frames=self.dropped_frames, duration_s=span_ns / 1e9,
            releases=self.releases, ticks=self.ticks, deadline_misses=self.deadline_misses,
            missed_releases=self.missed_releases, overruns=self.overruns, longest_streak=self.longest_streak,
            invalid_reports=self.invalid_reports, percentiles=[f"p{p:g}" for p in REPORT_PERCENTILES],
            lateness_us=self.lateness.summary(), compute_us=self.compute.summary(),
            sample_age_us=self.sample_age.summary(),
            stages_us={name: hist.summary() for name, hist in self.stages.items()},
        )

    def histoblobs(self) -> dict[str, str]:
        """Every histogram as an HdrHistogram V2 base64 blob (names as in `histograms()`), for the flight log."""
        return {name: hist.encode() for name, hist in self.histograms().items()}


# ============================================================================ the loop
class FixedRateLoop:
    """Calls a synchronous `tick(release_time, index, missed)` at every release of an absolute fixed-rate schedule.

    Runs on the current asyncio event loop, no threads. `start()` arms it, `stop()` (idempotent, also from inside
    the tick) disarms it, `wait()` returns once stopped and raises what the tick raised if that stopped it.
    A loop runs once: create a new one to run again.
    """

    def __init__(self, rate_hz: float, tick: TickCallback, *, timer: TimerKind = "timerfd",
                 monitor: DeadlineMonitor | None = None, anchor: float | None = None) -> None:
        """`anchor` is release 0 in seconds of time.monotonic(); default: one period after `start()`.

        Releases before `start()` (an anchor in the past) are skipped, not counted as missed.
        """
        if not callable(tick) or inspect.iscoroutinefunction(tick):
            raise TypeError("tick must be a plain (non-async) callable: it runs to completion without awaiting")
        self.period_ns = period_ns_for(rate_hz)
        self.monitor = monitor if monitor is not None else DeadlineMonitor(rate_hz)
        if self.monitor.period_ns != self.period_ns:
            raise ValueError(f"monitor period {self.monitor.period_ns} ns != loop period {self.period_ns} ns")
        self.requested_timer = timer
        self.timer_kind: str | None = None
        """The backend in use once started ("timerfd" or "asyncio")."""
        self._tick = tick
        self._anchor_ns = None if anchor is None else round(anchor * 1e9)
        self._index = -1
        self._state: Literal["new", "running", "stopped"] = "new"
        self._timer: ReleaseTimer | None = None
        self._done: asyncio.Future[None] | None = None

    @classmethod
    def from_settings(cls, settings: LoopSettings, tick: TickCallback, *, monitor: DeadlineMonitor | None = None,
                      anchor: float | None = None) -> FixedRateLoop:
        """A loop with the configured rate and timer (`config.loop`)."""
        return cls(settings.rate_hz, tick, timer=settings.timer, monitor=monitor, anchor=anchor)

    @property
    def period(self) -> float:
        """Period in seconds."""
        return self.period_ns / 1e9

    @property
    def anchor(self) -> float | None:
        """Release 0, seconds of time.monotonic() (None before start when not given)."""
        return None if self._anchor_ns is None else self._anchor_ns / 1e9

    @property
    def running(self) -> bool:
        return self._state == "running"

    def release_time(self, index: int) -> float:
        """The ideal time of release `index`: anchor + index * period, seconds of time.monotonic()."""
        if self._anchor_ns is None:
            raise RuntimeError("the anchor is fixed at start()")
        return (self._anchor_ns + index * self.period_ns) / 1e9

    def start(self) -> None:
        """Arm the timer; call from a coroutine or callback running on the event loop that should run the ticks."""
        if self._state != "new":
            raise RuntimeError(f"a FixedRateLoop starts once (it is {self._state})")
        loop = asyncio.get_running_loop()
        now = _monotonic_ns()
        if self._anchor_ns is None:
            self._anchor_ns = now + self.period_ns
        # First release at or after now: ceil((now - anchor) / period) periods after the anchor.
        first_index = -((self._anchor_ns - now) // self.period_ns) if now > self._anchor_ns else 0
        self._index = first_index - 1
        first_ns = self._anchor_ns + first_index * self.period_ns
        timer = make_release_timer(self.requested_timer, loop)
        try:
            timer.start(first_ns, self.period_ns, self._on_release)
        except OSError as exc:
            if timer.kind != "timerfd":
                raise
            # timerfd exists but cannot be created here (fd limit, seccomp): same schedule, millisecond precision.
            log.warning("timerfd failed (%s): using asyncio call_at (millisecond precision)", exc)
            timer = AsyncioReleaseTimer(loop)
            timer.start(first_ns, self.period_ns, self._on_release)
        self._timer = timer
        self.timer_kind = timer.kind
        self._done = loop.create_future()
        self._state = "running"

    def stop(self) -> None:
        """Disarm (idempotent; safe before start, from inside the tick and after a failure)."""
        if self._state == "running":
            self._finish(None)
        elif self._state == "new":
            self._state = "stopped"

    async def wait(self) -> None:
        """Return once the loop has stopped; raise the tick's exception if that is what stopped it."""
        if self._done is None:
            if self._state == "stopped":
                return
            raise RuntimeError("wait() before start()")
        await asyncio.shield(self._done)

    async def run(self) -> None:
        """start(), then wait(); stops the loop when cancelled."""
        self.start()
        try:
            await self.wait()
        finally:
            self.stop()

    def _on_release(self, wake_ns: int, expirations: int) -> None:
        if self._state != "running":
            return
        self._index += expirations
        index = self._index
        release_ns = self._anchor_ns + index * self.period_ns  # type: ignore[operator]
        missed = expirations - 1
        monitor = self.monitor
        monitor.begin_tick(release_ns, wake_ns, missed)
        try:
            self._tick(release_ns / 1e9, index, missed)
        except Exception as exc:  # a broken tick stops the loop and surfaces through wait(), not once per period
            log.exception("control tick %d raised; stopping the loop", index)
            self._finish(exc)
            return
        monitor.end_tick(_monotonic_ns())

    def _finish(self, exc: BaseException | None) -> None:
        self._state = "stopped"
        if self._timer is not None:
            self._timer.close()
        done = self._done
        if done is not None and not done.done():
            if exc is None:
                done.set_result(None)
            else:
                done.set_exception(exc)
