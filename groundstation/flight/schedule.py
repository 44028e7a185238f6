"""When a flight's ticks run: the release schedule, behind one interface, for either `loop.trigger`.

- `TimerSchedule` (`loop.trigger: timer`): a `FixedRateLoop` on a timerfd; with `loop.sync: mocap` it restarts,
  once the camera's rhythm is known, phase-locked to it (releases just after each expected frame arrival).
- `FrameSchedule` (`loop.trigger: frame`): the camera's frames release the ticks (`FrameTriggeredLoop`); once the
  camera's rate is measured the ticks follow it (camera rate / `loop.frame_divisor`): each blimp's controller is
  rebuilt for that rate, and the deadline budget and watchdog scale with it.

Either schedule owns its loop, its own deadline monitor (the releases: lateness, watchdog releases, lost frames)
and its `SyncState`; arming waits while `sync.may_arm` is False. The flight (groundstation.flight.flight) keeps
arming, the end of the flight, telemetry and the summary: it hands the schedule its tick, what to do when the
rate changes (`Retimers`), and where sync events go.
"""

from __future__ import annotations

import asyncio
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from groundstation.config import SystemConfig
from groundstation.flight.interfaces import Clock, MocapSource
from groundstation.natnet.samples import MocapSample
from groundstation.realtime.frame_loop import FrameTriggeredLoop
from groundstation.realtime.loop import DeadlineMonitor, FixedRateLoop, TickCallback

PHASE_LOCK_SAMPLES = 60  # frames observed before the timer is phase-locked to the camera (their arrivals' spread)
# Frames observed before the frame-triggered ticks take the camera's rate: its period is the median spacing of the
# exposures on Motive's own clock (clock-synced), which a steady camera repeats to the microsecond, so a third of
# the phase lock's frames is enough (the median still ignores a dropped frame or two among them) and arming waits
# 0.17 s for it at 120 Hz, not 0.5 s.
RATE_SAMPLES = 20

LoopFactory = Callable[..., FixedRateLoop]
"""(rate_hz, tick, *, timer, monitor, anchor=None) -> a loop with start() and stop(); FixedRateLoop by default."""


class SyncState(StrEnum):
    """Where the release schedule stands with the camera."""

    FREE = "free"  # timer, loop.sync: free: the loop runs on its own clock
    WAITING = "waiting"  # timer, loop.sync: mocap: observing the camera before the phase lock
    LOCKED = "locked"  # timer: phase-locked to the camera
    IMPOSSIBLE = "impossible"  # timer: loop and camera rates not commensurate; free-running
    MEASURING = "measuring"  # frame: measuring the camera's rate
    RETIMING = "retiming"  # frame: the controllers are being rebuilt for the measured rate
    FRAMED = "framed"  # frame: the ticks follow the camera's frames
    UNUSABLE = "unusable"  # frame: the camera's rate / divisor is outside 20..500 Hz; the blimps never arm

    @property
    def may_arm(self) -> bool:
        """Whether a blimp may arm now (not while the schedule is still finding or changing its rate)."""
        return self not in _NO_ARMING


_NO_ARMING = frozenset({SyncState.WAITING, SyncState.MEASURING, SyncState.RETIMING, SyncState.UNUSABLE})

SyncEvent = Callable[[float, str], None]
"""(now, reason): a sync event, logged to every blimp."""


@dataclass(frozen=True)
class Retimers:
    """What a change of the tick rate touches outside the schedule: one step per blimp (its controller rebuilt and
    its monitor retimed: run one per event-loop callback, so the ticks in between still run), then the flight's own
    rates (its plan, telemetry)."""

    blimps: Sequence[Callable[[float], None]]
    flight: Callable[[float], None]


def new_monitor(config: SystemConfig, rate_hz: float) -> DeadlineMonitor:
    """A deadline monitor for the configured trigger (frame-triggered: a budget of `loop.deadline_fraction`)."""
    if config.loop.trigger == "frame":
        return DeadlineMonitor(rate_hz, config.loop.deadline_fraction, trigger="frame")
    return DeadlineMonitor(rate_hz)


class ReleaseSchedule(ABC):
    """The loop that releases the ticks, its monitor and its sync state (see the module docstring)."""

    sync: SyncState

    def __init__(self, config: SystemConfig, rate_hz: float, tick: TickCallback, *, mocap: MocapSource, clock: Clock,
                 on_sync_event: SyncEvent) -> None:
        self.config = config
        self.rate_hz = rate_hz
        self.mocap = mocap
        self.clock = clock
        self._tick = tick
        self._sync_event = on_sync_event
        self.monitor = new_monitor(config, rate_hz)
        self._recent: deque[tuple[float, float]] = deque(maxlen=120)  # (t_exposure, t_arrival) of the first body

    def observe(self, sample: MocapSample) -> None:
        """Every accepted mocap sample: the first rigid body's clock-synced ones tell the camera's rhythm."""
        if sample.body == 0 and sample.clock_synced:
            self._recent.append((sample.t_exposure, sample.t_arrival))

    def _frame_period(self, samples: int = PHASE_LOCK_SAMPLES) -> float | None:
        """The camera's frame period (median of the observed exposures' spacing), once `samples` frames were seen."""
        if len(self._recent) < samples:
            return None
        return float(np.median(np.diff(np.array([e for e, _ in self._recent]))))

    @abstractmethod
    def start(self) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @abstractmethod
    def before_tick(self) -> None:
        """At the start of every tick, before any blimp senses."""


class TimerSchedule(ReleaseSchedule):
    """`loop.trigger: timer`: a fixed-rate loop, phase-locked to the camera with `loop.sync: mocap`."""

    def __init__(self, config: SystemConfig, rate_hz: float, tick: TickCallback, *, mocap: MocapSource, clock: Clock,
                 on_sync_event: SyncEvent, loop_factory: LoopFactory = FixedRateLoop) -> None:
        super().__init__(config, rate_hz, tick, mocap=mocap, clock=clock, on_sync_event=on_sync_event)
        self._loop_factory = loop_factory
        self.loop = loop_factory(rate_hz, tick, timer=config.loop.timer, monitor=self.monitor)
        self.sync = SyncState.FREE if config.loop.sync == "free" else SyncState.WAITING

    def start(self) -> None:
        self.loop.start()

    def stop(self) -> None:
        self.loop.stop()

    def before_tick(self) -> None:
        self.mocap.poll()  # a frame already in the socket is used now, not one period later
        if self.sync == SyncState.WAITING:
            self._try_phase_lock(self.clock())

    def _try_phase_lock(self, now: float) -> None:
        """Once the camera's rhythm is known, restart the loop phase-locked to it.

        Releases are placed `sync_margin_s` after each expected frame arrival (exposure + the latency's 99th
        percentile), so a command follows its frame by the margin plus the tick instead of by up to a whole frame
        period. The camera and the loop must be commensurate (one rate a multiple of the other); otherwise the loop
        stays free-running and an event says why.
        """
        frame_period = self._frame_period()
        if frame_period is None:
            return
        period = 1.0 / self.rate_hz
        ratio = frame_period / period
        n = round(ratio) if ratio >= 1 else 1.0 / round(1.0 / ratio)
        if n == 0 or abs(ratio - n) > 0.01 * max(ratio, 1.0):
            self.sync = SyncState.IMPOSSIBLE
            self._sync_event(now, f"loop.sync = mocap impossible: the loop ({self.rate_hz:g} Hz) and the camera "
                                  f"({1 / frame_period:.1f} Hz) are not commensurate; the loop stays free-running")
            return
        # The 99th percentile of the latency, not the median: a frame that arrives after its release waits a whole
        # period (10 ms more exposure -> motor packet at 100 Hz). Measured over 10-minute emulator flights: with the
        # 90th percentile 1.3-2.2 % of the commands used the previous frame, which put the exposure -> written p99
        # at 18 ms; the extra wait the 99th costs is a few tenths of a millisecond on every command.
        latency = float(np.percentile([a - e for e, a in self._recent], 99))
        margin = self.config.loop.sync_margin_s
        base = self._recent[-1][0] + latency + margin
        anchor = base + math.ceil((now + period - base) / period) * period
        old = self.loop
        self.loop = self._loop_factory(self.rate_hz, self._tick, timer=self.config.loop.timer, monitor=self.monitor,
                                       anchor=anchor)
        old.stop()
        self.loop.start()
        self.sync = SyncState.LOCKED
        self._sync_event(now, f"loop phase-locked to the camera: releases {margin * 1e3:.1f} ms after each expected "
                              f"frame arrival (frame period {frame_period * 1e3:.3f} ms, latency {latency * 1e3:.2f} ms)")


class FrameSchedule(ReleaseSchedule):
    """`loop.trigger: frame`: the camera's frames release the ticks, at the camera's measured rate / divisor."""

    def __init__(self, config: SystemConfig, rate_hz: float, tick: TickCallback, *, mocap: MocapSource, clock: Clock,
                 on_sync_event: SyncEvent, retimers: Retimers, prepare: Callable[[], None] | None = None) -> None:
        super().__init__(config, rate_hz, tick, mocap=mocap, clock=clock, on_sync_event=on_sync_event)
        lc = config.loop
        self._retimers = retimers
        self.loop = FrameTriggeredLoop(rate_hz, tick, divisor=lc.frame_divisor, watchdog_intervals=lc.watchdog_intervals,
                                       monitor=self.monitor, timer=lc.timer, clock_ns=lambda: round(clock() * 1e9),
                                       prepare=prepare if lc.prepare_lead_s > 0 else None,
                                       prepare_lead_s=lc.prepare_lead_s)
        mocap.on_frame_end = self._frame_end
        self.sync = SyncState.MEASURING

    def _frame_end(self, frame_number: int, t_arrival: float, coalesced: int) -> None:
        """The frame's samples are in: its tick runs now (FrameTriggeredLoop decides: the divisor, lost frames)."""
        self.loop.frame(frame_number, t_arrival, coalesced)

    def start(self) -> None:
        self.loop.start()

    def stop(self) -> None:
        self.loop.stop()

    def before_tick(self) -> None:
        if self.sync == SyncState.MEASURING:
            self._measure_camera(self.clock())

    def _measure_camera(self, now: float) -> None:
        """Once the camera's rate is known, the ticks follow it. Arming waits until the controllers are rebuilt."""
        frame_period = self._frame_period(RATE_SAMPLES)
        if frame_period is None:
            return
        divisor = self.config.loop.frame_divisor
        rate = 1.0 / (frame_period * divisor)
        if not 20.0 <= rate <= 500.0:
            self.sync = SyncState.UNUSABLE
            self._sync_event(now, f"frame-triggered ticks at {rate:.1f} Hz (camera {1 / frame_period:.1f} Hz / "
                                  f"{divisor}) are outside 20..500 Hz: set loop.frame_divisor; the blimp will not arm")
            return
        # The controller may be rebuilt for the new rate (milliseconds for OSQP's setup, seconds for an NMPC): after
        # this tick, not inside it.
        self.sync = SyncState.RETIMING
        asyncio.get_running_loop().call_soon(self._retime, rate, frame_period, 0)

    def _retime(self, rate: float, frame_period: float, done: int) -> None:
        # A fleet's controllers are rebuilt one per callback: the ticks in between run (disarmed) instead of waiting
        # for all N rebuilds at once.
        blimps = self._retimers.blimps
        if done < len(blimps):
            blimps[done](rate)
            if done + 1 < len(blimps):
                asyncio.get_running_loop().call_soon(self._retime, rate, frame_period, done + 1)
                return
        self.rate_hz = rate
        self.loop.retime(rate)
        self._retimers.flight(rate)
        self.sync = SyncState.FRAMED
        self._sync_event(self.clock(), f"ticks released by the camera's frames: camera {1 / frame_period:.2f} Hz, frame "
                                       f"divisor {self.config.loop.frame_divisor}: {rate:.2f} Hz; deadline "
                                       f"{self.monitor.budget_ns / 1e6:.2f} ms after each frame's arrival")
