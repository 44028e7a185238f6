"""One real-time flight: the shared mocap stream, the release schedule and the end of the flight, around the pilots.

Everything runs on one asyncio loop, with no threads of ours: mocap samples arrive through the source's reader
callbacks (each accepted sample goes straight to its blimp's pilot, which estimates and logs it), and the pilots'
control ticks (groundstation.flight.pilot) run at every release (a frame, or a `FixedRateLoop` timer). Telemetry
is built right after a tick (loop.call_soon), at `telemetry.rate_hz`, so it never delays one; so is the
once-a-second status output.

A blimp is a fleet of one: a flight has `Seat`s (one per blimp, each its own config, link and log) and every tick is
the same sequence for one blimp or N. Every pilot senses first (link inputs, estimate), the separation monitor looks
at the estimated positions, then each pilot in turn computes and publishes its command, with its neighbours' states
of the same frame for its separation barrier, and then every pilot logs its tick. So blimp k's command leaves after
k-1 others' computations; each blimp has its own deadline monitor that judges its own command's time (the release
schedule's monitor counts the releases: groundstation.flight.schedule). A fleet of `fleet.batch_from` fbl-cbf blimps
or more ticks as one batch instead (groundstation.control.fleet_batch): every pilot's supervisor and reference, then
every controller's step in one numpy pass over the fleet with the QPs back to back, every blimp's runtime-assurance
check in one more (groundstation.control.fleet_rta), every command decided (the switch, per blimp), then every command
signed and put as a burst, and the records after. The fleet arms together (when every blimp
could), so that formations stay in step. One blimp's abort stops only that blimp unless `fleet.on_abort: fleet`;
the flight ends when every blimp is done.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from groundstation.config import SystemConfig
from groundstation.control.faults import SimFault
from groundstation.control.fbl_cbf import FblCbfController
from groundstation.control.fleet_batch import FleetBatch, StepRequest, StepResult
from groundstation.control.fleet_rta import FleetRtaCheck
from groundstation.control.rta import RolloutCheck
from groundstation.control.separation import CheckedNeighbours, Neighbour, plain_neighbour
from groundstation.fleet import ClosestApproach
from groundstation.flight.interfaces import Clock, MocapSource, RecordSink, RemoteNeighbours, StationLink, StatusOutput
from groundstation.flight.link_health import LinkSummary
from groundstation.flight.pilot import ZERO, FlightPlan, Pilot, TrajectoryFactory
from groundstation.flight.schedule import (
    FrameSchedule,
    LoopFactory,
    ReleaseSchedule,
    Retimers,
    SyncState,
    TimerSchedule,
    new_monitor,
)
from groundstation.flight.telemetry import build_telemetry
from groundstation.natnet.samples import MocapSample
from groundstation.realtime.gc_pauses import GcPauseRecorder, freeze_startup_objects
from groundstation.realtime.loop import DeadlineSummary, FixedRateLoop
from groundstation.records import DeadlineRecord, EventKind, SafetyState, Telemetry
from groundstation.safety import SafetyEvent, SeparationMonitor

__all__ = ["BlimpOutcome", "Flight", "FlightOutcome", "FlightPlan", "Seat", "SyncState"]

DISARMED_TAIL_TICKS = 5  # zero, disarmed commands sent after the loop stops (the bridge goes to DISARMED at once)


@dataclass
class BlimpOutcome:
    """How one blimp's flight ended."""

    id: str
    final_state: SafetyState
    reason: str
    log_path: str
    events: list[SafetyEvent]
    deadline: DeadlineSummary
    flown: bool
    link: LinkSummary | None = None  # the whole flight's link health (flight/link_health.py)


@dataclass
class FlightOutcome:
    """How the flight ended: every blimp's outcome, and the fleet's summary of them."""

    blimps: list[BlimpOutcome]
    final_state: SafetyState  # aborted if any blimp aborted, else the first blimp's (disarmed after landing)
    reason: str  # why the flight ended (one reason if every blimp ended alike, else each blimp's by id)
    flown: bool  # whether any blimp flew
    closest: ClosestApproach | None = None  # two or more blimps: the closest two estimated blimps came while their
    # fans could run; `t` is the flight time (s since the first blimp's trajectory began; NaN if none flew)


@dataclass
class Seat:
    """One blimp's place in a flight: its configuration (its id and rigid body: groundstation.fleet.member_config),
    its link, its log, and how its trajectory is built (None: the plan's, from its start pose)."""

    config: SystemConfig
    link: StationLink
    log: RecordSink
    trajectory_factory: TrajectoryFactory | None = None
    controller_faults: tuple[SimFault, ...] = ()  # an emulated flight's injected controller faults

    @property
    def id(self) -> str:
        return self.config.blimp.id


class Flight:
    """Create, then `await run()`; the mocap source is stopped by the time run() returns (or raises)."""

    def __init__(self, config: SystemConfig, plan: FlightPlan, *, mocap: MocapSource, seats: Sequence[Seat],
                 status: StatusOutput | None = None, on_flight_start: Callable[[float], None] | None = None,
                 clock: Clock = time.monotonic, loop_factory: LoopFactory = FixedRateLoop,
                 remote: RemoteNeighbours | None = None) -> None:
        """`seats` in the order of the mocap source's rigid bodies (a sample's `body` is its seat's index).
        `loop_factory` builds the fixed-rate loop of `loop.trigger: timer` (tests pass a fake one). `remote`: the
        blimps of this fleet other stations fly (fleet.shard; groundstation.flight.fleet_share), neighbours of
        every blimp here."""
        if not seats:
            raise ValueError("a flight needs at least one seat")
        self.config = config
        self.plan = plan
        self.mocap = mocap
        self.seats = list(seats)
        self.status = status
        self.clock = clock
        self._started_once = False
        self._on_flight_start = on_flight_start
        self.remote = remote
        fleet_size = len(self.seats) + (len(remote.remote) if remote is not None else 0)
        self.pilots = [Pilot(seat.config, plan, seat.link, seat.log, new_monitor(config, plan.rate_hz), clock=clock,
                             on_flight_start=self._flight_started, trajectory_factory=seat.trajectory_factory,
                             fleet_size=fleet_size, controller_faults=seat.controller_faults)
                       for seat in self.seats]
        self._share_neighbours = config.fleet.separation and fleet_size > 1  # one blimp has no neighbours
        if remote is not None:
            remote.on_change = lambda why: self._event_all(self.clock(), EventKind.SEPARATION, why)
        self.batch = self._new_batch()
        self.rta_check = self._new_rta_check()
        self.separation = SeparationMonitor(config.fleet.breach_m)
        self._ended: dict[str, str] = {}  # blimp id -> why it is done
        self.gc_pauses = GcPauseRecorder()
        self.schedule = self._new_schedule(loop_factory)
        mocap.on_sample = self._on_mocap
        self.done = asyncio.Event()
        self._t_first_flight = math.nan
        self._set_rates(plan.rate_hz)
        self._telemetry_seq = 0
        self._end_reason = ""
        self._t_run_start = clock()

    def _new_batch(self) -> FleetBatch | None:
        """The fleet's batch step when the fleet has `fleet.batch_from` blimps or more (0: never) and flies
        fbl-cbf; None: each blimp steps its own controller in turn."""
        threshold = self.config.fleet.batch_from
        template = next((p.controller for p in self.pilots if type(p.controller) is FblCbfController), None)
        if not threshold or len(self.pilots) < threshold or template is None:
            return None
        return FleetBatch(template)

    def _new_rta_check(self) -> FleetRtaCheck | None:
        """The fleet's batched runtime-assurance check beside its batch step (None: no batch, or no monitor)."""
        template = next((p.rta for p in self.pilots if p.rta is not None), None)
        return FleetRtaCheck(template) if self.batch is not None and template is not None else None

    def _new_schedule(self, loop_factory: LoopFactory) -> ReleaseSchedule:
        config, plan = self.config, self.plan
        if config.loop.trigger == "frame":
            retimers = Retimers([functools.partial(self._retime_pilot, p) for p in self.pilots], self._retimed)
            return FrameSchedule(config, plan.rate_hz, self._tick, mocap=self.mocap, clock=self.clock,
                                 on_sync_event=self._sync_event, retimers=retimers, prepare=self._prepare)
        return TimerSchedule(config, plan.rate_hz, self._tick, mocap=self.mocap, clock=self.clock,
                             on_sync_event=self._sync_event, loop_factory=loop_factory)

    @property
    def sync_state(self) -> SyncState:
        """The release schedule's state with the camera (arming waits while it says so)."""
        return self.schedule.sync

    def _set_rates(self, rate_hz: float) -> None:
        self._telemetry_every = max(1, round(rate_hz / self.telemetry_rate_hz()))
        self._status_every = max(1, round(rate_hz))
        # A fleet's telemetry messages and status lines are spread over their intervals (one blimp's per tick), not
        # all after one tick: 16 blimps' status lines in one callback took ~8 ms once a second, and the next frame's
        # tick started that late (docs/results.md 9d).
        self._telemetry_turn = self._turns(self._telemetry_every)
        self._status_turn = self._turns(self._status_every)

    def telemetry_rate_hz(self) -> float:
        """Each blimp's telemetry rate: telemetry.rate_hz, or less in a big fleet (telemetry.fleet_max_hz, all
        blimps together): a message costs ~0.5 ms of this process's CPU, 16 blimps at 20 Hz ~15 % of a core."""
        settings = self.config.telemetry
        return min(settings.rate_hz, settings.fleet_max_hz / len(self.pilots))

    def _turns(self, every: int) -> dict[int, list[int]]:
        """{tick k % every: the blimps whose turn it is}, the fleet spread evenly over `every` ticks."""
        n = len(self.pilots)
        turns: dict[int, list[int]] = {}
        for i in range(n):
            turns.setdefault((i * every) // n, []).append(i)
        return turns

    @staticmethod
    def _retime_pilot(pilot: Pilot, rate_hz: float) -> None:
        pilot.retime(rate_hz)
        pilot.monitor.retime(rate_hz)

    def _retimed(self, rate_hz: float) -> None:
        """The ticks run at `rate_hz` from now on (frame-triggered: the camera's measured rate / divisor)."""
        self.plan = dataclasses.replace(self.plan, rate_hz=rate_hz)
        self._set_rates(rate_hz)
        self.rta_check = self._new_rta_check()  # the monitors were rebuilt for the rate (their look-ahead is a tick)

    def _sync_event(self, now: float, reason: str) -> None:
        self._event_all(now, EventKind.SYNC, reason)

    def _flight_started(self, t0: float) -> None:
        if math.isnan(self._t_first_flight):
            self._t_first_flight = t0
        if not self._started_once and self._on_flight_start is not None:
            self._started_once = True
            self._on_flight_start(t0)

    # ============================================================================================ inputs
    def _on_mocap(self, sample: MocapSample) -> None:
        """Every accepted mocap sample (called in the source's reader callback, before its frame's tick)."""
        self.schedule.observe(sample)
        if self.remote is not None:
            self.remote.observe(sample)
        if sample.body < len(self.pilots):
            self.pilots[sample.body].on_mocap(sample)

    # ============================================================================================ tick
    def _prepare(self) -> None:
        """trigger: frame: shortly before the next frame is expected (FrameTriggeredLoop). Blimp by blimp while the
        lead lasts: a preparation is optional, and one still running when the frame arrives delays that frame's tick
        (16 blimps' take ~3 ms against the 1.5 ms lead); the blimps left over are not prepared this time."""
        self.mocap.warm()
        clock = self.clock
        t_next = clock() + self.config.loop.prepare_lead_s
        cost = 0.0  # the last blimp's preparation: the next one is started only if one as long still ends in time
        for pilot in self.pilots:
            t0 = clock()
            if t0 + cost > t_next:
                break
            pilot.prepare(t_next)
            cost = clock() - t0

    def _tick(self, release: float, k: int, missed: int) -> None:
        """One release: every blimp senses; the separation monitor acts; each blimp computes and publishes in turn,
        with its neighbours' states of this frame; then every blimp logs. Each blimp's own monitor judges its own
        command (release = the schedule's). A failure in any step aborts that blimp only (Pilot.guard)."""
        self.schedule.before_tick()
        pilots, clock = self.pilots, self.clock
        for pilot in pilots:
            pilot.guard(pilot.sense)
        now = clock()
        self._check_separation(now)
        held = self._held_from_arming(now)
        shared = self._share_neighbours or self.remote is not None
        states = (CheckedNeighbours.of(plain_neighbour(p.id, p.estimate.x) for p in pilots if p.estimate.valid)
                  if shared else CheckedNeighbours())
        remote = self.remote.neighbours() if self.remote is not None else []
        # Every blimp's command first, then every blimp's logging: the k-th command waits for k-1 others' compute,
        # not for their records too.
        act = self._act_in_turn if self.batch is None else self._act_as_batch
        acted = act(states, remote, release, k, missed, held)
        for pilot in acted:
            pilot.guard(pilot.finish_tick)
        if self.remote is not None:  # the other stations' states in, ours out: after every command (call_soon)
            asyncio.get_running_loop().call_soon(self.remote.service, clock(), states)
        self._after_tick(k)

    def _act_in_turn(self, states: CheckedNeighbours, remote: Sequence[Neighbour], release: float, k: int,
                     missed: int, held: Sequence[Pilot]) -> list[Pilot]:
        """Each blimp computes and publishes its command in turn (its monitor judges it); the blimps that acted."""
        clock, acted = self.clock, []
        release_ns = round(release * 1e9)
        for pilot in self.pilots:
            if states or remote:
                pilot.set_neighbours(states.without(pilot.id).plus(remote))
            monitor = pilot.monitor
            monitor.begin_tick(release_ns, round(clock() * 1e9), missed)
            if pilot.guard(pilot.act, release, k, missed, may_arm=pilot not in held):
                acted.append(pilot)
            monitor.end_tick(round(clock() * 1e9))  # a blimp's compute: its tick up to its command
        return acted

    def _act_as_batch(self, states: CheckedNeighbours, remote: Sequence[Neighbour], release: float, k: int,
                      missed: int, held: Sequence[Pilot]) -> list[Pilot]:
        """The fleet as one batch (`fleet.batch_from`): every blimp's supervisor and reference, every controller's
        step at once (FleetBatch: one numpy pass, then the QPs back to back), every runtime assurance's check at once
        (FleetRtaCheck), every blimp's command decided, then every command signed and put as a burst. A blimp whose
        part fails is aborted alone (Pilot.guard)."""
        assert self.batch is not None
        clock = self.clock
        release_ns, begun = round(release * 1e9), []
        for pilot in self.pilots:
            if states or remote:
                pilot.set_neighbours(states.without(pilot.id).plus(remote))
            pilot.monitor.begin_tick(release_ns, round(clock() * 1e9), missed)
            if pilot.guard(pilot.begin_act, release, k, missed, may_arm=pilot not in held):
                begun.append(pilot)
        requests = [(p, r) for p in begun if (r := p.step_request) is not None]
        results = self.batch.step([r for _, r in requests])
        by_pilot = {id(p): result for (p, _), result in zip(requests, results)}
        checks = self._rta_checks(requests, results)
        decided = [p for p in begun if p.guard(p.end_act, by_pilot.get(id(p)), checks.get(id(p)))]
        acted = [p for p in decided if p.guard(p.publish)]
        now_ns = round(clock() * 1e9)
        for pilot in self.pilots:
            pilot.monitor.end_tick(now_ns)  # a blimp's compute: the batch up to the burst's end
        return acted

    def _rta_checks(self, requests: Sequence[tuple[Pilot, StepRequest]],
                    results: Sequence[StepResult]) -> dict[int, RolloutCheck]:
        """Every runtime assurance's check of its controller's command at once (FleetRtaCheck), by pilot id; a pilot
        without one (no command, not batched) is checked by its own `decide`, which also ignores it on a fault."""
        if self.rta_check is None:
            return {}
        asked = [(p, p.rta, r.x, out.u) for (p, r), out in zip(requests, results)
                 if p.rta is not None and not isinstance(out, Exception)]
        found = self.rta_check.checks([a[1] for a in asked], [a[2] for a in asked], [a[3] for a in asked])
        return {id(a[0]): check for a, check in zip(asked, found) if check is not None}

    def _after_tick(self, k: int) -> None:
        """GC pauses into every blimp's monitor (a pause delays them all), telemetry and the status line after the
        tick (call_soon: never inside it), and the end of the flight."""
        self.gc_pauses.drain(self._report_gc_pause)
        turn = self._telemetry_turn.get(k % self._telemetry_every)
        if turn is not None:
            asyncio.get_running_loop().call_soon(self._publish_telemetry, turn)
        status_turn = self._status_turn.get(k % self._status_every) if self.status is not None else None
        if status_turn is not None:
            asyncio.get_running_loop().call_soon(self._write_status, status_turn)
        self._check_end(self.clock())

    def _report_gc_pause(self, seconds: float) -> None:
        for pilot in self.pilots:
            pilot.monitor.report_stage("gc_pause", seconds)

    def _check_separation(self, now: float) -> None:
        airborne = {p.id: p.estimate.x[6:9] for p in self.pilots if p.supervisor.fans_may_run and p.estimate.valid}
        for breach in self.separation.check(now, airborne):
            self._separation_breach(now, breach.a, breach.b, breach.distance_m)

    def _held_from_arming(self, now: float) -> Sequence[Pilot]:
        """The blimps that may not try to arm on this tick: all of them while the release schedule is finding its
        rate; else, to arm together, the ready ones while another that has not flown yet could not arm (that one
        tries, and its supervisor says why it cannot). One blimp is never held by the others."""
        if not self.schedule.sync.may_arm:
            return self.pilots
        waiting = [p for p in self.pilots if p.supervisor.state == SafetyState.DISARMED and not p.flown]
        ready = [p for p in waiting if p.ready_to_arm(now)]
        return ready if len(ready) < len(waiting) else ()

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

    def _check_end(self, now: float) -> None:
        """The flight ends when every blimp is done: aborted, landed (disarmed after flying), or never armed within
        safety.arm_timeout_s. fleet.on_abort: fleet: one blimp's abort aborts the others."""
        if self.plan.stay or self.done.is_set():
            return
        for pilot in self.pilots:
            if pilot.id in self._ended:
                continue
            state = pilot.supervisor.state
            if state == SafetyState.ABORTED or (state == SafetyState.DISARMED and pilot.flown):
                self._ended[pilot.id] = pilot.supervisor.reason
                if state == SafetyState.ABORTED and self.config.fleet.on_abort == "fleet":
                    self._abort_fleet(now, pilot)
            elif state == SafetyState.DISARMED and not pilot.flown:
                waited = now - self._t_run_start
                if waited > self.config.safety.arm_timeout_s:
                    reason = f"gave up: {pilot.supervisor.reason} after {waited:.0f} s"
                    pilot.event(now, EventKind.ARM_TIMEOUT, reason)
                    self._ended[pilot.id] = reason
        if len(self._ended) == len(self.pilots):
            reasons = [self._ended[p.id] for p in self.pilots]
            # One reason when every blimp ended alike (one blimp: its own), else each blimp's by id.
            self._end_reason = reasons[0] if len(set(reasons)) == 1 else "; ".join(
                f"{p.id}: {r}" for p, r in zip(self.pilots, reasons))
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
                               pilot.monitor.live())

    def _publish_telemetry(self, indices: Sequence[int] = (0,)) -> None:
        self._telemetry_seq += 1
        for i in indices:
            try:
                self.pilots[i].link.publish_telemetry(self.telemetry(i).to_wire())
            except Exception:  # telemetry is best effort: never disturb the flight
                pass

    def _write_status(self, blimps: list[int]) -> None:
        try:
            assert self.status is not None
            for i in blimps:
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
        summaries: list[DeadlineSummary] = []
        try:
            await self.mocap.start()
            # Everything built so far lives for the whole flight: stop the collector rescanning it (gc_pauses.py).
            freeze_startup_objects()
            self.gc_pauses.install()
            self.schedule.start()
            await self.done.wait()  # the tick never raises (Pilot.guard); a phase lock may swap the loop
        finally:
            self.schedule.stop()
            self.gc_pauses.uninstall()
            for sig in handlers:
                loop.remove_signal_handler(sig)
            for _ in range(DISARMED_TAIL_TICKS):  # say "disarmed" explicitly: the bridge zeroes at once
                for pilot in self.pilots:
                    try:
                        pilot.link.send_command(ZERO, armed=False, t_send=self.clock(), stop=pilot.stop_reason())
                    except Exception:
                        pass
                await asyncio.sleep(0.002)
            await self.mocap.stop()
            summaries = self._log_deadlines(self._process_cpu(cpu_start))
        return self._outcome(summaries)

    def _process_cpu(self, start: os.times_result) -> dict:
        cpu = os.times()
        wall = self.clock() - self._t_run_start
        used = cpu.user - start.user + cpu.system - start.system
        return {"user_s": cpu.user - start.user, "system_s": cpu.system - start.system, "wall_s": wall,
                "share_of_one_core": used / wall if wall > 0 else 0.0, "blimps": len(self.pilots)}

    def _log_deadlines(self, process_cpu: dict) -> list[DeadlineSummary]:
        """Each blimp's last records and its deadline record (its monitor's summary, with the release schedule's
        watchdog releases and lost frames: the flight's, not one blimp's)."""
        releases = self.schedule.monitor
        summaries = []
        for pilot in self.pilots:
            pilot.flush_records()
            pilot.log_supervisor_events()
            summary = dataclasses.replace(pilot.monitor.summary(), watchdog_releases=releases.watchdog_releases,
                                          dropped_frames=releases.dropped_frames)
            summaries.append(summary)
            pilot.log.write_record(DeadlineRecord(
                summary=summary.as_dict(), histograms=pilot.monitor.histoblobs(), natnet=_mocap_counters(self.mocap.stats),
                link=dataclasses.asdict(pilot.link.counters), estimator=dict(pilot.estimator.counts),
                internal_errors=pilot.internal_errors, cpu=process_cpu, gc=self.gc_pauses.summary()), self.clock())
        return summaries

    def _outcome(self, summaries: list[DeadlineSummary]) -> FlightOutcome:
        now = self.clock()
        blimps = [BlimpOutcome(p.id, p.supervisor.state, p.supervisor.reason, str(p.log.path), list(p.supervisor.events),
                               summary, p.flown, p.link_health.summary(now)) for p, summary in zip(self.pilots, summaries)]
        sep = self.separation
        closest = None
        if math.isfinite(sep.closest_m):  # two or more blimps airborne together
            closest = ClosestApproach(sep.closest_m, sep.closest_t - self._t_first_flight, sep.closest_pair)
        return FlightOutcome(blimps, _fleet_state([b.final_state for b in blimps]), self._end_reason or blimps[0].reason,
                             any(b.flown for b in blimps), closest)


def _mocap_counters(stats) -> dict:
    return {k: getattr(stats, k) for k in ("received", "frames", "accepted", "malformed", "superseded", "duplicates",
                                            "out_of_order", "missing", "samples")}


def _fleet_state(states: list[SafetyState]) -> SafetyState:
    """A fleet's final state: aborted if any blimp aborted, else the first blimp's (disarmed after landing)."""
    return SafetyState.ABORTED if SafetyState.ABORTED in states else states[0]
