"""One real-time flight: the shared mocap stream, the release schedule and the end of the flight, around the pilots.

Everything runs on one asyncio loop, with no threads of ours: mocap samples arrive through the source's reader
callbacks (each accepted sample goes straight to its blimp's pilot, which estimates and logs it), and the pilots'
control ticks (groundstation.flight.pilot) run at every release (a frame, or a `FixedRateLoop` timer). Telemetry
is built right after a tick (loop.call_soon), at `telemetry.rate_hz`, so it never delays one; so is the
once-a-second status output.

A fleet (several `Seat`s: one per blimp, each its own config, link and log) shares the frame: every pilot senses
first (link inputs, estimate), the separation monitor looks at the estimated positions, then each pilot in turn
computes and publishes its command, with its neighbours' states of the same frame for its separation barrier. So
blimp k's command leaves after k-1 others' computations; each blimp has its own deadline monitor that judges its
own command's time. The fleet arms together (when every blimp could), so that formations stay in step. One
blimp's abort stops only that blimp unless `fleet.on_abort: fleet`; the flight ends when every blimp is done.

The flight is wired from the outside (groundstation/commands/fly_cmd.py): the mocap source, the link, the log and
the status output are handed in (groundstation.flight.interfaces), so the same code flies the emulator, a real
blimp and the fakes of tests/unit/test_flight.py.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import math
import os
import signal
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from groundstation.config import SystemConfig
from groundstation.control.separation import plain_neighbour
from groundstation.flight.interfaces import Clock, MocapSource, RecordSink, StationLink, StatusOutput
from groundstation.flight.pilot import ZERO, FlightPlan, Pilot, TrajectoryFactory
from groundstation.flight.telemetry import build_telemetry
from groundstation.natnet.samples import MocapSample
from groundstation.realtime.frame_loop import FrameTriggeredLoop
from groundstation.realtime.gc_pauses import GcPauseRecorder, freeze_startup_objects
from groundstation.realtime.loop import DeadlineMonitor, FixedRateLoop
from groundstation.records import DeadlineRecord, EventKind, SafetyState, Telemetry
from groundstation.safety import SafetyEvent, SeparationMonitor

__all__ = ["BlimpOutcome", "Flight", "FlightOutcome", "FlightPlan", "Seat"]

DISARMED_TAIL_TICKS = 5  # zero, disarmed commands sent after the loop stops (the bridge goes to DISARMED at once)
PHASE_LOCK_SAMPLES = 60  # frames observed before the loop is phase-locked to the camera

LoopFactory = Callable[..., FixedRateLoop]
"""(rate_hz, tick, *, timer, monitor, anchor=None) -> a loop with start() and stop(); FixedRateLoop by default."""


@dataclass
class BlimpOutcome:
    """How one blimp's flight ended."""

    id: str
    final_state: SafetyState
    reason: str
    log_path: str
    events: list[SafetyEvent]
    deadline: dict
    flown: bool


@dataclass
class FlightOutcome:
    """How the flight ended: the first blimp's fields (the only one's, for one blimp), and every blimp's."""

    final_state: SafetyState
    reason: str
    log_path: str
    events: list[SafetyEvent]
    deadline: dict
    flown: bool
    blimps: list[BlimpOutcome] = field(default_factory=list)
    min_separation_m: float | None = None  # a fleet: the closest two estimated blimps came while flying
    closest: dict | None = None  # {"t_flight": s, "between": [id, id]} of that approach


@dataclass
class Seat:
    """One blimp's place in a flight: its configuration (its id and rigid body: groundstation.fleet.member_config),
    its link, its log, and how its trajectory is built (None: the plan's, from its start pose)."""

    config: SystemConfig
    link: StationLink
    log: RecordSink
    trajectory_factory: TrajectoryFactory | None = None

    @property
    def id(self) -> str:
        return self.config.blimp.id


class Flight:
    """Create, then `await run()`; the mocap source is stopped by the time run() returns (or raises)."""

    def __init__(self, config: SystemConfig, plan: FlightPlan, *, mocap: MocapSource, link: StationLink | None = None,
                 log: RecordSink | None = None, seats: Sequence[Seat] | None = None, status: StatusOutput | None = None,
                 on_flight_start: Callable[[float], None] | None = None, clock: Clock = time.monotonic,
                 loop_factory: LoopFactory = FixedRateLoop) -> None:
        """One blimp (`link`, `log`) or a fleet (`seats`, in the order of the mocap source's rigid bodies: a sample's
        `body` is its seat's index). `loop_factory` builds the fixed-rate loop of `loop.trigger: timer` (tests
        pass a fake one)."""
        if seats is None:
            if link is None or log is None:
                raise ValueError("a flight needs a link and a log, or seats")
            seats = [Seat(config, link, log)]
        elif link is not None or log is not None:
            raise ValueError("give link and log, or seats, not both")
        if not seats:
            raise ValueError("a flight needs at least one seat")
        self.config = config
        self.plan = plan
        self.mocap = mocap
        self.seats = list(seats)
        self.link = self.seats[0].link
        self.log = self.seats[0].log
        self.status = status
        self.clock = clock
        lc = config.loop
        self.frame_triggered = lc.trigger == "frame"
        self.monitor = self._new_monitor(plan.rate_hz)
        """The release schedule's monitor (one blimp: also its deadline monitor)."""
        self._started_once = False
        self._on_flight_start = on_flight_start
        fleet = len(self.seats) > 1
        self.pilots = [Pilot(seat.config, plan, seat.link, seat.log,
                             self._new_monitor(plan.rate_hz) if fleet else self.monitor, clock=clock,
                             on_flight_start=self._flight_started, trajectory_factory=seat.trajectory_factory,
                             fleet_size=len(self.seats))
                       for seat in self.seats]
        self.pilot = self.pilots[0]
        self.separation = SeparationMonitor(config.fleet.breach_m)
        self._done_ids: set[str] = set()
        self.gc_pauses = GcPauseRecorder()
        self._report_gc_pause = functools.partial(self.monitor.report_stage, "gc_pause")
        self._loop_factory = loop_factory
        self.loop_timer: FixedRateLoop | FrameTriggeredLoop
        if self.frame_triggered:
            self.loop_timer = FrameTriggeredLoop(plan.rate_hz, self._tick, divisor=lc.frame_divisor,
                                                 watchdog_intervals=lc.watchdog_intervals, monitor=self.monitor,
                                                 timer=lc.timer, clock_ns=lambda: round(clock() * 1e9),
                                                 prepare=self._prepare if lc.prepare_lead_s > 0 else None,
                                                 prepare_lead_s=lc.prepare_lead_s)
            mocap.on_frame_end = self._on_frame_end
            self.sync_state = "measuring"  # the camera's rate, before arming
        else:
            self.loop_timer = loop_factory(plan.rate_hz, self._tick, timer=lc.timer, monitor=self.monitor)
            self.sync_state = "free" if lc.sync == "free" else "waiting"
        mocap.on_sample = self._on_mocap
        self.done = asyncio.Event()
        self._t_first_flight = math.nan
        self._set_rates(plan.rate_hz)
        self._telemetry_seq = 0
        self._end_reason = ""
        self._t_run_start = clock()
        self._recent_mocap: deque[tuple[float, float]] = deque(maxlen=120)  # (t_exposure, t_arrival)

    def _new_monitor(self, rate_hz: float) -> DeadlineMonitor:
        if self.frame_triggered:
            return DeadlineMonitor(rate_hz, self.config.loop.deadline_fraction, trigger="frame")
        return DeadlineMonitor(rate_hz)

    def _set_rates(self, rate_hz: float) -> None:
        self._telemetry_every = max(1, round(rate_hz / self.config.telemetry.rate_hz))
        self._status_every = max(1, round(rate_hz))
        # A fleet's telemetry messages are spread over the interval (one blimp's per tick), not all after one tick.
        n = len(self.pilots)
        self._telemetry_turn: dict[int, list[int]] = {(i * self._telemetry_every) // n: [] for i in range(n)}
        for i in range(n):
            self._telemetry_turn[(i * self._telemetry_every) // n].append(i)

    def _flight_started(self, t0: float) -> None:
        if math.isnan(self._t_first_flight):
            self._t_first_flight = t0
        if not self._started_once and self._on_flight_start is not None:
            self._started_once = True
            self._on_flight_start(t0)

    # ============================================================================================ inputs
    def _on_mocap(self, sample: MocapSample) -> None:
        """Every accepted mocap sample (called in the source's reader callback, before its frame's tick)."""
        if sample.body == 0 and sample.clock_synced:
            self._recent_mocap.append((sample.t_exposure, sample.t_arrival))
        if sample.body < len(self.pilots):
            self.pilots[sample.body].on_mocap(sample)

    def _on_frame_end(self, frame_number: int, t_arrival: float, coalesced: int) -> None:
        """trigger: frame: the frame's samples are in; its tick runs now (FrameTriggeredLoop decides)."""
        assert isinstance(self.loop_timer, FrameTriggeredLoop)
        self.loop_timer.frame(frame_number, t_arrival, coalesced)

    # ============================================================================================ tick
    def _prepare(self) -> None:
        """trigger: frame: shortly before the next frame is expected (FrameTriggeredLoop)."""
        self.mocap.warm()
        t_next = self.clock() + self.config.loop.prepare_lead_s
        for pilot in self.pilots:
            pilot.prepare(t_next)

    def _tick(self, release: float, k: int, missed: int) -> None:
        if self.frame_triggered:
            if self.sync_state == "measuring":
                self._measure_camera(self.clock())
        else:
            self.mocap.poll()  # a frame already in the socket is used now, not one period later
            if self.sync_state == "waiting":
                self._try_phase_lock(self.clock())
        may_arm = self.sync_state not in ("waiting", "measuring", "retiming", "unusable")
        pilots = self.pilots
        if len(pilots) == 1:
            pilots[0].tick_safely(release, k, missed, may_arm=may_arm)
        else:
            self._fleet_tick(release, k, missed, may_arm)
        self.gc_pauses.drain(self._report_gc_pause)
        turn = self._telemetry_turn.get(k % self._telemetry_every)
        if turn is not None:
            asyncio.get_running_loop().call_soon(self._publish_telemetry, turn)
        if self.status is not None and k % self._status_every == 0:
            asyncio.get_running_loop().call_soon(self._write_status)
        self._check_end(self.clock())

    def _fleet_tick(self, release: float, k: int, missed: int, may_arm: bool) -> None:
        """Every blimp senses; the separation monitor acts; each blimp computes and publishes in turn, with its
        neighbours' states of this frame. Each blimp's own monitor judges its own command (release = the frame's)."""
        clock = self.clock
        release_ns = round(release * 1e9)
        for pilot in self.pilots:
            pilot.sense_safely()  # a failure aborts that blimp only
        now = clock()
        airborne = {p.id: p.estimate.x for p in self.pilots if p.supervisor.fans_may_run and p.estimate.valid}
        for breach in self.separation.check(now, {i: x[6:9] for i, x in airborne.items()}):
            self._separation_breach(now, breach.a, breach.b, breach.distance_m)
        if may_arm and any(p.supervisor.state == SafetyState.DISARMED and not p.flown for p in self.pilots):
            # Arm together: none arms until every blimp that has not flown yet could.
            may_arm = all(p.ready_to_arm(now) for p in self.pilots
                          if p.supervisor.state == SafetyState.DISARMED and not p.flown)
        # Every blimp's command first (each published as soon as it is computed), then every blimp's logging: the
        # k-th command waits for k-1 others' compute, not for their records too.
        acted = []
        separation = self.config.fleet.separation
        states = [plain_neighbour(p.id, p.estimate.x) for p in self.pilots if p.estimate.valid] if separation else []
        for pilot in self.pilots:
            if separation:
                pilot.set_neighbours([s for s in states if s[0] != pilot.id])
            monitor = pilot.monitor
            monitor.begin_tick(release_ns, round(clock() * 1e9), missed)
            if pilot.act_safely(release, k, missed, may_arm=may_arm):
                acted.append(pilot)
            monitor.end_tick(round(clock() * 1e9))  # a fleet blimp's compute: its tick up to its command
        for pilot in acted:
            pilot.finish_tick_safely()

    def _separation_breach(self, now: float, a: str, b: str, distance: float) -> None:
        """Two airborne blimps closer than fleet.breach_m: both aborted (fans off: a blimp floats), with why."""
        for me, other in ((a, b), (b, a)):
            pilot = self._pilot_by_id(me)
            reason = (f"separation breach: {distance:.2f} m from blimp {other} (fleet.breach_m "
                      f"{self.config.fleet.breach_m:g} m)")
            pilot.event(now, EventKind.SEPARATION, reason)
            pilot.abort(now, reason)

    def _event_all(self, now: float, kind: EventKind, reason: str) -> None:
        for pilot in self.pilots:
            pilot.event(now, kind, reason)

    def _pilot_by_id(self, blimp_id: str) -> Pilot:
        return next(p for p in self.pilots if p.id == blimp_id)

    def _measure_camera(self, now: float) -> None:
        """trigger: frame: once the camera's rate is known, the ticks follow it (camera rate / frame_divisor): the
        controller is built for that rate and the deadline budget and watchdog scale with it. Arming waits for it."""
        recent = self._recent_mocap
        if len(recent) < PHASE_LOCK_SAMPLES:
            return
        frame_period = float(np.median(np.diff(np.array([e for e, _ in recent]))))
        divisor = self.config.loop.frame_divisor
        rate = 1.0 / (frame_period * divisor)
        if not 20.0 <= rate <= 500.0:
            self.sync_state = "unusable"
            self._event_all(now, EventKind.SYNC,
                             f"frame-triggered ticks at {rate:.1f} Hz (camera {1 / frame_period:.1f} Hz / {divisor}) are "
                             f"outside 20..500 Hz: set loop.frame_divisor; the blimp will not arm")
            return
        # The controller may be rebuilt for the new rate (milliseconds for OSQP's setup, seconds for an NMPC): after
        # this tick, not inside it. Arming waits until it is done.
        self.sync_state = "retiming"
        asyncio.get_running_loop().call_soon(self._apply_camera_rate, rate, frame_period)

    def _apply_camera_rate(self, rate: float, frame_period: float, done: int = 0) -> None:
        # A fleet's controllers are rebuilt one per callback: the ticks in between run (disarmed) instead of waiting
        # for all N rebuilds at once.
        if done < len(self.pilots):
            pilot = self.pilots[done]
            pilot.retime(rate)
            if pilot.monitor is not self.monitor:
                pilot.monitor.retime(rate)
            if done + 1 < len(self.pilots):
                asyncio.get_running_loop().call_soon(self._apply_camera_rate, rate, frame_period, done + 1)
                return
        self.plan = dataclasses.replace(self.plan, rate_hz=rate)
        assert isinstance(self.loop_timer, FrameTriggeredLoop)
        self.loop_timer.retime(rate)
        self._set_rates(rate)
        self.sync_state = "framed"
        self._event_all(self.clock(), EventKind.SYNC,
                         f"ticks released by the camera's frames: camera {1 / frame_period:.2f} Hz, frame divisor "
                         f"{self.config.loop.frame_divisor}: {rate:.2f} Hz; deadline {self.monitor.budget_ns / 1e6:.2f} ms "
                         f"after each frame's arrival")

    def _try_phase_lock(self, now: float) -> None:
        """loop.sync = mocap: once the camera's rhythm is known, restart the loop phase-locked to it.

        Releases are placed `sync_margin_s` after each expected frame arrival (exposure + median latency), so a
        command follows its frame by the margin plus the tick instead of by up to a whole frame period. The
        camera and the loop must be commensurate (one rate a multiple of the other); otherwise the loop stays
        free-running and an event says why.
        """
        recent = self._recent_mocap
        if len(recent) < PHASE_LOCK_SAMPLES:
            return
        exposures = np.array([e for e, _ in recent])
        frame_period = float(np.median(np.diff(exposures)))
        period = 1.0 / self.plan.rate_hz
        ratio = frame_period / period
        n = round(ratio) if ratio >= 1 else 1.0 / round(1.0 / ratio)
        if n == 0 or abs(ratio - n) > 0.01 * max(ratio, 1.0):
            self.sync_state = "impossible"
            self._event_all(now, EventKind.SYNC,
                             f"loop.sync = mocap impossible: the loop ({self.plan.rate_hz:g} Hz) and the camera "
                             f"({1 / frame_period:.1f} Hz) are not commensurate; the loop stays free-running")
            return
        # The 99th percentile of the latency, not the median: a frame that arrives after its release waits a whole
        # period (10 ms more exposure -> motor packet at 100 Hz). Measured over 10-minute emulator flights: with the
        # 90th percentile 1.3-2.2 % of the commands used the previous frame, which put the exposure -> written p99
        # at 18 ms; the extra wait the 99th costs is a few tenths of a millisecond on every command.
        latency = float(np.percentile([a - e for e, a in recent], 99))
        base = exposures[-1] + latency + self.config.loop.sync_margin_s
        anchor = base + math.ceil((now + period - base) / period) * period
        old = self.loop_timer
        self.loop_timer = self._loop_factory(self.plan.rate_hz, self._tick, timer=self.config.loop.timer,
                                             monitor=self.monitor, anchor=anchor)
        old.stop()
        self.loop_timer.start()
        self.sync_state = "locked"
        self._event_all(now, EventKind.SYNC,
                         f"loop phase-locked to the camera: releases {self.config.loop.sync_margin_s * 1e3:.1f} ms "
                         f"after each expected frame arrival (frame period {frame_period * 1e3:.3f} ms, "
                         f"latency {latency * 1e3:.2f} ms)")

    def _check_end(self, now: float) -> None:
        """The flight ends when every blimp is done: aborted, landed (disarmed after flying), or never armed within
        safety.arm_timeout_s. fleet.on_abort: fleet: one blimp's abort aborts the others."""
        if self.plan.stay or self.done.is_set():
            return
        fleet = len(self.pilots) > 1
        for pilot in self.pilots:
            if pilot.id in self._done_ids:
                continue
            state = pilot.supervisor.state
            if state == SafetyState.ABORTED or (state == SafetyState.DISARMED and pilot.flown):
                self._done_ids.add(pilot.id)
                self._end_reason = self._end_reason or pilot.supervisor.reason
                if fleet and state == SafetyState.ABORTED and self.config.fleet.on_abort == "fleet":
                    self._abort_fleet(now, pilot)
            elif state == SafetyState.DISARMED and not pilot.flown:
                waited = now - self._t_run_start
                if waited > self.config.safety.arm_timeout_s:
                    reason = f"gave up: {pilot.supervisor.reason} after {waited:.0f} s"
                    pilot.event(now, EventKind.ARM_TIMEOUT, reason)
                    self._done_ids.add(pilot.id)
                    self._end_reason = self._end_reason or reason
        if len(self._done_ids) == len(self.pilots):
            if fleet:
                self._end_reason = "; ".join(f"{p.id}: {p.supervisor.reason}" for p in self.pilots)
            self.done.set()

    def _abort_fleet(self, now: float, first: Pilot) -> None:
        for other in self.pilots:
            if other is not first and other.supervisor.state != SafetyState.ABORTED:
                reason = f"fleet.on_abort: fleet: blimp {first.id} aborted ({first.supervisor.reason})"
                other.event(now, EventKind.SEPARATION if "separation" in first.supervisor.reason else EventKind.TRANSITION,
                            reason)
                other.abort(now, reason)

    # ============================================================================================ operator
    def interrupt(self, why: str) -> None:
        """Ctrl-C / SIGTERM: fans off now (abort, every blimp), then the flight ends."""
        now = self.clock()
        for pilot in self.pilots:
            pilot.abort(now, why)
        self._end_reason = why
        self.done.set()

    def estop_signal(self) -> None:
        """SIGUSR1: e-stop every blimp, here and at each bridge directly."""
        now = self.clock()
        for pilot in self.pilots:
            pilot.estop(now, "signal SIGUSR1", "e-stop by signal SIGUSR1")
            try:
                pilot.link.send_estop()
            except Exception:
                pass

    # ============================================================================================ telemetry
    def telemetry(self, index: int = 0) -> Telemetry:
        """The current telemetry message of blimp `index`."""
        pilot = self.pilots[index]
        return build_telemetry(pilot, self.clock(), self._telemetry_seq, pilot.log.path.name, self.mocap.stats,
                               pilot.monitor.snapshot())

    def _publish_telemetry(self, indices: Sequence[int] = (0,)) -> None:
        self._telemetry_seq += 1
        for i in indices:
            try:
                self.pilots[i].link.publish_telemetry(self.telemetry(i).to_wire())
            except Exception:  # telemetry is best effort: never disturb the flight
                pass

    def _write_status(self) -> None:
        try:
            assert self.status is not None
            for i in range(len(self.pilots)):
                self.status(self.telemetry(i))
        except Exception:  # a status line is best effort: never disturb the flight
            pass

    # ============================================================================================ run
    async def run(self) -> FlightOutcome:
        loop = asyncio.get_running_loop()
        handlers = {signal.SIGINT: lambda: self.interrupt("operator interrupt (Ctrl-C)"),
                    signal.SIGTERM: lambda: self.interrupt("terminated (SIGTERM)"),
                    signal.SIGUSR1: self.estop_signal}
        for sig, fn in handlers.items():
            loop.add_signal_handler(sig, fn)
        self._t_run_start = self.clock()
        cpu_start = os.times()
        for pilot in self.pilots:
            pilot.estimate = pilot.estimator.estimate(self._t_run_start)
        summaries: list[dict] = []
        try:
            await self.mocap.start()
            # Everything built so far lives for the whole flight: stop the collector rescanning it (gc_pauses.py).
            freeze_startup_objects()
            self.gc_pauses.install()
            self.loop_timer.start()
            await self.done.wait()  # the tick never raises (Pilot.tick_safely); a phase lock may swap the loop
        finally:
            self.loop_timer.stop()
            self.gc_pauses.uninstall()
            for sig in handlers:
                loop.remove_signal_handler(sig)
            for _ in range(DISARMED_TAIL_TICKS):  # say "disarmed" explicitly: the bridge zeroes at once
                for pilot in self.pilots:
                    try:
                        pilot.link.send_command(ZERO, armed=False, t_send=self.clock())
                    except Exception:
                        pass
                await asyncio.sleep(0.002)
            await self.mocap.stop()
            cpu = os.times()
            wall = self.clock() - self._t_run_start
            used = cpu.user - cpu_start.user + cpu.system - cpu_start.system
            process_cpu = {"user_s": cpu.user - cpu_start.user, "system_s": cpu.system - cpu_start.system, "wall_s": wall,
                           "share_of_one_core": used / wall if wall > 0 else 0.0, "blimps": len(self.pilots)}
            for pilot in self.pilots:
                pilot.flush_records()
                pilot.log_supervisor_events()
                summary = pilot.monitor.summary()
                if pilot.monitor is not self.monitor:  # a fleet: the release schedule's counts are the flight's
                    for key in ("watchdog_releases", "dropped_frames"):
                        summary[key] = self.monitor.summary()[key]
                summaries.append(summary)
                pilot.log.write_record(DeadlineRecord(
                    summary=summary, histograms=pilot.monitor.histoblobs(), natnet=_mocap_counters(self.mocap.stats),
                    link=dataclasses.asdict(pilot.link.counters), estimator=dict(pilot.estimator.counts),
                    internal_errors=pilot.internal_errors, cpu=process_cpu, gc=self.gc_pauses.summary()), self.clock())
        blimps = [BlimpOutcome(p.id, p.supervisor.state, p.supervisor.reason, str(p.log.path), list(p.supervisor.events),
                               summary, p.flown) for p, summary in zip(self.pilots, summaries)]
        first = blimps[0]
        outcome = FlightOutcome(first.final_state, self._end_reason or first.reason, first.log_path, first.events,
                                first.deadline, first.flown, blimps)
        if len(self.pilots) == 1:
            outcome.reason = self._end_reason or first.reason
        else:
            outcome.final_state = _fleet_state([b.final_state for b in blimps])
            outcome.flown = any(b.flown for b in blimps)
            sep = self.separation
            if math.isfinite(sep.closest_m):
                outcome.min_separation_m = sep.closest_m
                outcome.closest = {"t_flight": sep.closest_t - self._t_first_flight
                                   if math.isfinite(self._t_first_flight) else None,
                                   "between": list(sep.closest_pair)}
        return outcome


def _mocap_counters(stats) -> dict:
    return {k: getattr(stats, k) for k in ("received", "frames", "accepted", "malformed", "superseded", "duplicates",
                                            "out_of_order", "missing", "samples")}


def _fleet_state(states: list[SafetyState]) -> SafetyState:
    """A fleet's final state: aborted if any blimp aborted, else the first blimp's (disarmed after landing)."""
    return SafetyState.ABORTED if SafetyState.ABORTED in states else states[0]
