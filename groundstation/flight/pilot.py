"""One blimp's side of a flight: its inputs, its estimate, its supervisor, its controller, its command, its records.

A `Pilot` owns everything of one blimp that can fail on its own (estimator, safety supervisor, controller, link,
log channels) and nothing that is shared (the mocap stream, the release schedule: groundstation.flight.flight).
The flight hands it every accepted mocap sample (`on_mocap`) and calls `tick()` at every release. A tick:

 1. takes what the link brought (IMU packets, bridge status and liveliness, e-stops, operator requests, truth);
 2. estimates the 12-state at the tick time (latency-compensated);
 3. lets the supervisor check staleness, geofence, attitude and deadline streaks (and arm, land, abort);
 4. runs the controller when the fans may run (zeros otherwise) and publishes the command at once;
 5. reports timings to the deadline monitor and writes the tick record (cheap: pickled into a pipe), after the
    link's own records, which wait until the command is out.

The pilot sees the world only through the interfaces in groundstation.flight.interfaces and a clock, so its tick
is unit-tested with fakes (tests/unit/test_pilot.py): arming, landing, every abort path and the command itself.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ParamSpec

import numpy as np

from firmware_bridge.shared.wire import BridgeStatus, StopReason
from groundstation.config import SystemConfig
from groundstation.control import RATE_FREE, Controller, ControllerError, actuator_envelope, make_controller
from groundstation.control.faults import FaultyController, SimFault
from groundstation.control.fleet_batch import StepRequest, StepResult, step_alone
from groundstation.control.rta import RolloutCheck, RuntimeAssurance, recoverable_fault
from groundstation.estimator import Estimate, ImuMeasurement, MocapMeasurement, StateEstimator
from groundstation.flight.interfaces import Clock, LinkInputs, RecordSink, StationLink
from groundstation.flight.link_health import LinkFigures, LinkHealth
from groundstation.natnet.samples import MocapSample
from groundstation.realtime.loop import DeadlineMonitor
from groundstation.records import (
    BridgeStatusRecord,
    BridgeTimingRecord,
    CbfStatus,
    ControllerKind,
    EventKind,
    EventRecord,
    ImuRecord,
    LogRecordBase,
    MocapRecord,
    OperatorAction,
    RatesSource,
    ReferencePhase,
    RtaMode,
    SafetyState,
    SolverReport,
    TickRecord,
    TrajectoryKind,
)
from groundstation.safety import Health, SafetySupervisor
from groundstation.trajectory import Reference, Trajectory, cbf_gamma_override, make_trajectory

ZERO = np.zeros(4)
P = ParamSpec("P")
TrajectoryFactory = Callable[[np.ndarray, float], Trajectory]
"""(start position NED, start yaw) -> the trajectory a blimp flies from there."""


@dataclass(frozen=True)
class FlightPlan:
    """What to fly: controller, trajectory, speed factor, control rate, an optional CBF gamma override."""

    controller: ControllerKind
    trajectory: TrajectoryKind
    speed: float = 1.0
    rate_hz: float = 100.0
    gamma: float | None = None
    stay: bool = False  # keep the session open after landing or an abort (for a reset and another flight)


@dataclass
class ArrivalRate:
    """Arrivals per second over the last second (arrival times in order: the window's older end is dropped as it
    passes, so a query costs what has left the window since the last, not a scan of the history: 20 us a call with
    1024 kept, twice per telemetry message per blimp). Queries come in time order (the clock's)."""

    times: deque = field(default_factory=lambda: deque(maxlen=1024))

    def add(self, t: float) -> None:
        self.times.append(t)

    def rate(self, now: float) -> float:
        times, start = self.times, now - 1.0
        while times and times[0] <= start:
            times.popleft()
        return float(len(times))  # every arrival left is after start


@dataclass
class LastTick:
    """What the newest tick computed (the telemetry's source)."""

    t: float = math.nan
    x: np.ndarray | None = None
    valid: bool = False
    rates_source: str = "imu"
    u: np.ndarray | None = None
    u_nominal: np.ndarray | None = None
    ref: Reference | None = None
    error: np.ndarray | None = None
    status: CbfStatus = CbfStatus.NONE
    active: tuple[str, ...] = ()
    t_flight: float = math.nan
    rta_mode: RtaMode | None = None
    rta_margin_m: float = math.nan


@dataclass(slots=True)
class TickCommand:
    """What the command step of a tick decided: the command (zeros unless the fans may run), the controller's
    nominal command and tracking error, the reference, and what the safety filter or the solver did."""

    u: np.ndarray = field(default_factory=lambda: ZERO)  # the shared zero: no allocation on a disarmed tick
    u_nominal: np.ndarray = field(default_factory=lambda: ZERO)
    ref: Reference | None = None
    error: np.ndarray | None = None
    status: CbfStatus = CbfStatus.NONE
    active: tuple[str, ...] = ()
    solver: SolverReport | None = None
    rta_mode: RtaMode | None = None  # which controller the runtime assurance let through (None: it is off or idle)
    rta_margin_m: float = math.nan  # the nominal command's rollout room margin


@dataclass(slots=True)
class _PendingTick:
    """What `begin_act` leaves for `end_act` and `publish`: the release served, the tick's times so far, its
    health and the command being decided."""

    release: float
    k: int
    missed: int
    t_start: float
    t_estimate: float
    t_flight: float
    health: Health
    command: TickCommand
    request: StepRequest | None  # the controller's step to run (None: the fans may not run)
    t_control: float = math.nan


@dataclass(slots=True)
class ActedTick:
    """What `act` leaves for `finish_tick`: the release served, the tick's times, its estimate and health, its
    command and the mocap sample it used."""

    release: float
    k: int
    missed: int
    seq: int
    t_start: float
    t_estimate: float
    t_control: float
    t_publish: float
    t_flight: float
    estimate: Estimate
    health: Health
    command: TickCommand
    mocap: MocapSample | None

    def record(self, safety: SafetyState, controller: str, dt: float) -> TickRecord:
        """The tick's log record (`safety`: the supervisor's state once the tick's events are logged)."""
        c, est, health, last = self.command, self.estimate, self.health, self.mocap
        ref, error = c.ref, c.error
        # tolist(): one call per array for the plain floats a record holds (a generator of float() calls costs ~5x)
        return TickRecord(
            k=self.k, seq=self.seq, t_release=self.release, t_start=self.t_start, t_estimate=self.t_estimate,
            t_control=self.t_control, t_publish=self.t_publish, lateness_s=self.t_start - self.release,
            missed=self.missed, t_flight=self.t_flight if math.isfinite(self.t_flight) else None,
            state=tuple(est.x.tolist()), u=tuple(np.asarray(c.u, dtype=float).tolist()),
            u_nominal=tuple(np.asarray(c.u_nominal, dtype=float).tolist()),
            ref=tuple(ref.y.tolist()) if ref is not None else None,
            ref_dot=tuple(ref.y_dot.tolist()) if ref is not None else None,
            ref_ddot=tuple(ref.y_ddot.tolist()) if ref is not None else None,
            error=tuple(error.tolist()) if error is not None else None,
            compute_s=self.t_control - self.t_estimate, cbf_status=c.status, cbf_active=tuple(c.active), safety=safety,
            controller=controller, dt=dt,
            mocap_exposure=last.t_exposure if last is not None else None,
            mocap_arrival=last.t_arrival if last is not None else None,
            imu_age_s=health.imu_age_s if math.isfinite(health.imu_age_s) else None,
            mocap_age_s=health.mocap_age_s if math.isfinite(health.mocap_age_s) else None,
            rates_source=RatesSource(est.rates_source), coasting=est.coasting, valid=est.valid, solver=c.solver,
            rta_mode=c.rta_mode, rta_margin_m=c.rta_margin_m if math.isfinite(c.rta_margin_m) else None,
        )


class Pilot:
    """One blimp in a flight. Create it, feed it samples, tick it; nothing raises out of `guard(step, ...)`."""

    def __init__(self, config: SystemConfig, plan: FlightPlan, link: StationLink, log: RecordSink,
                 monitor: DeadlineMonitor, *, clock: Clock, on_flight_start: Callable[[float], None] | None = None,
                 trajectory_factory: TrajectoryFactory | None = None, fleet_size: int = 1,
                 controller_faults: tuple[SimFault, ...] = ()) -> None:
        """`trajectory_factory(start NED, yaw)` builds the trajectory at arming (a fleet member's own, e.g. the
        swap's); by default the plan's trajectory from the start pose. `fleet_size`: how many blimps fly together
        (the controller's separation rows, `make_controller`). `controller_faults`: injected into the controller
        (an emulated flight's `emulator.faults`: tests of the runtime assurance)."""
        self.config = config
        self.id = config.blimp.id
        self.trajectory_factory = trajectory_factory
        self.plan = plan
        self.link = link
        self.log = log
        self.monitor = monitor
        self.clock = clock
        self.on_flight_start = on_flight_start
        self.estimator = StateEstimator(config.estimator)
        self.supervisor = SafetySupervisor(config.safety)
        self._gamma = plan.gamma if plan.gamma is not None else cbf_gamma_override(plan.trajectory, config.trajectories)
        self.fleet_size = fleet_size
        self.controller_faults = controller_faults
        self.controller = self._new_controller(plan.rate_hz)
        self._controller_rate = plan.rate_hz
        self.rta = RuntimeAssurance(config, plan.rate_hz, actuator_envelope(config)) if config.rta.enabled else None
        self._rta_logged = 0  # switches logged as events so far
        self.trajectory: Trajectory | None = None
        self.hold_reference: Reference | None = None
        self.t_trajectory = math.nan
        self.flown = False
        self.internal_errors = 0
        self.last = LastTick()
        self.cbf_counts: dict[str, int] = {}
        self.last_mocap: MocapSample | None = None
        self.bridge_status: BridgeStatus | None = None
        self.imu_arrival = -math.inf
        self.status_arrival = -math.inf
        self.mocap_rate, self.imu_rate = ArrivalRate(), ArrivalRate()
        self.estimate: Estimate = self.estimator.estimate(clock())
        self._untracked_since = math.nan
        self._events_logged = 0
        self._deferred: list[tuple[LogRecordBase, float]] = []
        self._fresh_sample = False
        self._sensed: tuple[float, float] | None = None  # (t_start, t_estimate) of a `sense` the tick has not used
        self._acted: ActedTick | None = None  # what `act` leaves for `finish_tick`
        self._pending: _PendingTick | None = None  # what `begin_act` leaves for `end_act` and `publish`
        self.link_health = LinkHealth(config.link_health, config.bridge.imu_rate_hz, config.bridge.status_rate_hz)
        self.link_figures = LinkFigures()  # the newest, for the telemetry
        self._link_inputs: list[LinkInputs] = []  # polled, for the link health once the command is out
        self._next_link_health = -math.inf

    def retime(self, rate_hz: float) -> None:
        """The ticks run at `rate_hz` (frame-triggered: the camera's measured rate / divisor). Before the flight only:
        a controller whose kind uses the rate (LQR's discretisation, the NMPC's plan step; not RATE_FREE's) is rebuilt
        when it was built for a rate more than 1 % away; the runtime assurance's one-tick prediction follows."""
        self.plan = dataclasses.replace(self.plan, rate_hz=rate_hz)
        if abs(rate_hz - self._controller_rate) > 0.01 * rate_hz and self.trajectory is None:
            if self.plan.controller not in RATE_FREE:
                self.controller = self._new_controller(rate_hz)
            self._controller_rate = rate_hz
            if self.rta is not None:
                self.rta.retime(rate_hz)

    def _new_controller(self, rate_hz: float) -> Controller:
        controller = make_controller(self.plan.controller, self.config, rate_hz, gamma=self._gamma,
                                     fleet_size=self.fleet_size)
        return FaultyController(controller, self.controller_faults) if self.controller_faults else controller

    # ============================================================================================ inputs
    def on_mocap(self, sample: MocapSample) -> None:
        """Every accepted mocap sample of this blimp's rigid body (between ticks)."""
        self.mocap_rate.add(sample.t_arrival)
        if sample.tracking_valid:
            self._untracked_since = math.nan
        elif math.isnan(self._untracked_since):
            self._untracked_since = sample.t_arrival
        self.estimator.add_mocap(MocapMeasurement(sample.t_exposure, sample.position, sample.quaternion,
                                                  sample.tracking_valid))
        self.last_mocap = sample
        self._fresh_sample = True
        # Logged after the next command is out, with the link's records (in arrival order: replay feeds the
        # estimator in the order of the log): the datagram -> command path does no serialisation.
        self._deferred.append((MocapRecord(sample.frame_number, sample.t_exposure, sample.t_arrival, sample.t_transmit,
                                           sample.position, sample.quaternion, sample.euler, sample.tracking_valid,
                                           sample.mean_error), sample.t_arrival))

    def _take_link_inputs(self, now: float) -> LinkInputs:
        """Everything the link brought since the last tick. Its records wait in `_deferred` until the command is
        out: serialising them is not on the path from datagram to command."""
        inputs = self.link.poll(now)
        self._link_inputs.append(inputs)  # taken by _measure_link after the command (kept bounded if none follows)
        if len(self._link_inputs) > 64:
            del self._link_inputs[0]
        deferred = self._deferred
        for imu in inputs.imu:
            p = imu.packet
            self.estimator.add_imu(ImuMeasurement(imu.t_read, p.gyro))
            self.imu_arrival = imu.t_arrival
            self.imu_rate.add(imu.t_arrival)
            deferred.append((ImuRecord(imu.seq, imu.t_read, imu.t_arrival, p.gyro, p.quat, p.accel), imu.t_arrival))
        if inputs.status is not None:
            self.bridge_status = inputs.status
            self.status_arrival = inputs.status_arrival
            deferred.append((BridgeStatusRecord.from_status(inputs.status), now))
        for alive in inputs.bridge_events:
            if alive:
                self.event(now, EventKind.BRIDGE_ALIVE, "bridge liveliness token present")
            else:
                self.event(now, EventKind.BRIDGE_LOST, "bridge liveliness token disappeared")
        for source in inputs.estops:
            self.estop(now, f"Zenoh message from {source}", f"e-stop message on {self.link.keys.estop} ({source})")
        for call in inputs.operator:
            self.operator(now, call.action, call.asker)
        for t_truth, truth in inputs.truth:
            deferred.append((truth, t_truth))
        for timing in inputs.timing:
            deferred.append((BridgeTimingRecord(timing.seq, timing.sender_time_ns * 1e-9, timing.received_ns * 1e-9,
                                                timing.written_ns * 1e-9), now))
        return inputs

    def flush_records(self) -> None:
        """Write the records that wait for the next command (mocap samples and the link's records) now."""
        write = self.log.write_record
        for record, t in self._deferred:
            write(record, t)
        self._deferred.clear()

    # ============================================================================================ operator
    def operator(self, now: float, action: OperatorAction, asker: str = "an operator") -> None:
        """An operator request (from an operator's dashboard): arm, disarm, reset, land; `asker` goes in the event."""
        sup = self.supervisor
        if action == OperatorAction.RESET:
            sup.reset(now)
        elif action == OperatorAction.DISARM:
            sup.disarm(now)
        elif action == OperatorAction.LAND:
            sup.land(now, "landing requested by operator")
        elif action == OperatorAction.ARM and sup.state == SafetyState.DISARMED:
            sup.arm(now, self.health(now))
            after: SafetyState = sup.state  # arm() changes the state: declared so that mypy drops the narrowing above
            if after == SafetyState.ARMED:
                self._armed(now)
        self.event(now, EventKind.OPERATOR, f"operator request: {action} from {asker}")

    def estop(self, now: float, source: str, what: str) -> None:
        """E-stop (latched until an operator reset); `what` is the event's description."""
        self.supervisor.estop(now, source)
        self.event(now, EventKind.ESTOP, what)
        self.log_supervisor_events()

    def abort(self, now: float, reason: str) -> None:
        """Fans off now (the next command is a disarmed zero) and latched."""
        self.supervisor.abort(now, reason)
        self.log_supervisor_events()

    # ============================================================================================ the tick
    def health(self, now: float) -> Health:
        est = self.estimate
        last = self.last_mocap
        return Health(
            t=now,
            mocap_age_s=now - last.t_arrival if last is not None else math.inf,
            untracked_s=0.0 if math.isnan(self._untracked_since) else now - self._untracked_since,
            imu_age_s=now - self.imu_arrival,
            bridge_alive=self.link.bridge_alive,
            bridge_status_age_s=now - self.status_arrival,
            state=est.x if est.valid else None,
            missed_streak=self.monitor.streak,
            command_gap_s=self.link_health.command_gap_s(now),
        )

    def ready_to_arm(self, now: float) -> bool:
        """Disarmed, never flown, and the supervisor would arm now (a fleet arms its blimps together)."""
        sup = self.supervisor
        return sup.state == SafetyState.DISARMED and not self.flown and not sup.arming_problem(self.health(now))

    def set_neighbours(self, neighbours: Sequence[Any]) -> None:
        """The other blimps at this tick (a fleet): (id, estimated 12-state) or (id, NED position, NED velocity)
        tuples (groundstation.control.separation), for the controller's separation barrier; controllers without one
        ignore them."""
        self.controller.set_neighbours(neighbours)
        if self.rta is not None:
            self.rta.set_neighbours(neighbours)

    def _armed(self, now: float) -> None:
        """Capture the start pose; hold it for arm_hold_s, then the trajectory starts."""
        x = self.estimate.x
        start = x[6:9].copy()
        if self.trajectory_factory is not None:
            self.trajectory = self.trajectory_factory(start, float(x[11]))
        else:
            self.trajectory = make_trajectory(self.plan.trajectory, self.config.trajectories, start, float(x[11]),
                                              self.plan.speed)
        self.hold_reference = Reference(np.array([*start, x[11]]), np.zeros(4), np.zeros(4), phase=ReferencePhase.HOLD)
        self.t_trajectory = now + self.config.safety.arm_hold_s
        if self.rta is not None:
            self.rta.reset()

    def prepare(self, t_next: float) -> None:
        """Before the next frame (frame-triggered ticks): take what the link brought, predict the state to `t_next`
        and let the controller work on it (without changing its state), so the tick after the frame has less to do
        and finds its code warm. Nothing here decides anything: the supervisor and the command wait for the tick."""
        now = self.clock()
        self._take_link_inputs(now)
        est = self.estimator.estimate(t_next)
        if not est.valid:
            return
        sup = self.supervisor
        if sup.state == SafetyState.ARMED and self.hold_reference is not None:
            ref = self.hold_reference
        elif sup.state in (SafetyState.FLYING, SafetyState.LANDING) and self.trajectory is not None:
            ref = self.trajectory(t_next - self.t_trajectory)
        else:
            ref = Reference(np.array([*est.x[6:9], est.x[11]]), np.zeros(4), np.zeros(4), phase=ReferencePhase.HOLD)
        try:
            self.controller.prepare(t_next - self.t_trajectory if self.trajectory is not None else math.nan, est.x, ref)
        except ControllerError:
            pass

    def guard(self, step: Callable[P, object], *args: P.args, **kwargs: P.kwargs) -> bool:
        """Run one step of the tick (`sense`, `act`, `finish_tick`, or `tick`); an exception in it aborts this blimp
        (fans off: a disarmed zero goes out at once) instead of reaching the loop. Whether the step completed."""
        try:
            step(*args, **kwargs)
            return True
        except Exception as exc:  # never let the loop die with the fans running: abort, zeros, keep ticking
            self._acted = self._pending = None
            self.internal_errors += 1
            now = self.clock()
            self.abort(now, f"internal error in the control tick: {exc!r}")
            try:
                self.link.send_command(ZERO, armed=False, t_send=now, stop=StopReason.ABORTED)
            except Exception:
                pass
            return False

    def sense(self) -> Estimate:
        """The first step of a tick, alone: what the link brought, then the state estimate now. A fleet senses every
        blimp first, so that each controller sees its neighbours' states of the same frame; the tick that follows
        uses this estimate."""
        clock = self.clock
        t_start = clock()
        self._take_link_inputs(t_start)
        est = self.estimate = self.estimator.estimate(t_start)
        self._sensed = (t_start, clock())
        return est

    def tick(self, release: float, k: int, missed: int, may_arm: bool = True) -> TickRecord:
        """One control tick for release `k` (at `release`, monotonic s); `may_arm`: auto-arming is allowed now."""
        self.act(release, k, missed, may_arm)
        return self.finish_tick()

    def act(self, release: float, k: int, missed: int, may_arm: bool = True) -> None:
        """The tick up to its command published: the supervisor's checks, the command, its publication, the
        monitor's figures; `finish_tick` then logs it. A fleet acts for every blimp first and finishes them after,
        so that the k-th blimp's command does not also wait for k-1 others' logging (docs/fleet.md). A fleet flown
        as one batch (groundstation.flight.flight) runs the three parts of this apart: `begin_act` for every blimp,
        every controller's step at once, `end_act` for every blimp, then `publish` for every blimp."""
        request = self.begin_act(release, k, missed, may_arm)
        self.end_act(step_alone(request) if request is not None else None)
        self.publish()

    def begin_act(self, release: float, k: int, missed: int, may_arm: bool = True) -> StepRequest | None:
        """The tick up to the controller: the supervisor's checks and the reference. The controller's step to run
        (None when the fans may not run: the command is zeros); also `step_request` until `end_act`."""
        if self._sensed is None:
            self.sense()
        assert self._sensed is not None
        (t_start, t_estimate), self._sensed = self._sensed, None
        health = self._supervise(t_start, may_arm)
        t_flight = t_start - self.t_trajectory if self.trajectory is not None else math.nan
        command = TickCommand()
        request = None
        if self.supervisor.fans_may_run:
            command.ref = self._reference(t_start, t_flight)
            request = StepRequest(self.controller, t_flight, self.estimate.x, command.ref)
        self._pending = _PendingTick(release, k, missed, t_start, t_estimate, t_flight, health, command, request)
        return request

    @property
    def step_request(self) -> StepRequest | None:
        """The controller's step `begin_act` asked for, until `end_act` has its result (None: no step pending)."""
        p = self._pending
        return p.request if p is not None and math.isnan(p.t_control) else None

    def end_act(self, result: StepResult | None, check: RolloutCheck | None = None) -> None:
        """The command from the controller's step `result` (None: no step ran): the runtime assurance, the landing
        ramp, the supervisor's verdict. A ControllerError is the controller's failure (the backup takes over, or
        the blimp aborts); any other exception is raised (the pilot's guard aborts this blimp). `check`: the runtime
        assurance's check of `result`'s command, computed already (a fleet's batch: FleetRtaCheck)."""
        assert self._pending is not None, "end_act without begin_act"
        pending = self._pending
        command, sup = pending.command, self.supervisor
        if command.ref is not None:
            failure = ""
            if isinstance(result, ControllerError):
                failure, command.status = str(result), CbfStatus.CONTROLLER_ERROR
            elif isinstance(result, Exception):
                raise result
            elif result is not None:
                command.u, command.u_nominal, command.error = result.u, result.u_nominal, result.error
                command.solver = result.solver  # optimisation-based controllers: ladder rung and solver statistics
                if result.cbf is not None:
                    command.status, command.active = result.cbf.status, result.cbf.active
            t_start = pending.t_start
            if self.rta is not None:
                self._assure(t_start, command, failure, pending.health, check)
                failure = ""  # handed over to the backup
            command.u = command.u * sup.command_scale(t_start)
            sup.command_ok(t_start, command.u, failure)
            if sup.state == SafetyState.LANDING and sup.command_scale(t_start) <= 0.0:
                sup.landed(t_start)
            if not sup.fans_may_run:
                command.u = ZERO
        self.cbf_counts[command.status] = self.cbf_counts.get(command.status, 0) + 1
        pending.t_control = self.clock()

    def publish(self) -> None:
        """The command `end_act` decided, signed and put; the monitor's figures; `finish_tick` then logs it."""
        assert self._pending is not None and not math.isnan(self._pending.t_control), "publish without end_act"
        p, self._pending = self._pending, None
        seq = self.link.send_command(p.command.u, self.supervisor.fans_may_run, p.t_control, self.stop_reason())
        t_publish = self.clock()
        self._report_timing(p.t_estimate, p.t_control, t_publish)
        self._acted = ActedTick(p.release, p.k, p.missed, seq, p.t_start, p.t_estimate, p.t_control, t_publish,
                                p.t_flight, self.estimate, p.health, p.command, self.last_mocap)

    def _supervise(self, t_start: float, may_arm: bool) -> Health:
        """The supervisor's checks at the tick's start, then auto-arming and the end of the hold."""
        sup = self.supervisor
        health = self.health(t_start)
        sup.check(health, None if self.rta is None else self.config.rta.abort_streak)  # shorter streaks: the backup
        if (sup.state == SafetyState.DISARMED and self.config.safety.auto_arm and not self.flown and may_arm
                and sup.arm(t_start, health)):
            self._armed(t_start)
        if sup.state == SafetyState.ARMED and t_start >= self.t_trajectory:
            sup.start_flying(t_start)
            self.flown = True
            if self.on_flight_start is not None:
                self.on_flight_start(self.t_trajectory)
        return health

    def _reference(self, t_start: float, t_flight: float) -> Reference:
        """The reference of a tick whose fans may run: the hold while armed, else the trajectory's (its end lands)."""
        sup = self.supervisor
        if sup.state == SafetyState.ARMED:
            ref = self.hold_reference
        else:
            assert self.trajectory is not None  # flying or landing: armed before, so the trajectory exists
            ref = self.trajectory(t_flight)
            if ref.phase == ReferencePhase.DONE and sup.state == SafetyState.FLYING:
                sup.land(t_start)
        assert ref is not None
        return ref

    def _assure(self, t: float, command: TickCommand, failure: str, health: Health,
                check: RolloutCheck | None = None) -> None:
        """The runtime assurance's choice for this tick, into `command` (docs/safety.md): a recoverable fault (the
        controller's `failure` among them) or a command the monitor rejects hands over to the backup. `check`: the
        monitor's check of command.u, computed already (None: `decide` computes it)."""
        assert self.rta is not None
        fault = recoverable_fault(self.config, failure, command.status, command.solver, health.mocap_age_s,
                                  health.missed_streak, health.command_gap_s)
        decision = self.rta.decide(t, self.estimate.x, None if fault else command.u, fault, check)
        command.u, command.rta_mode, command.rta_margin_m = decision.u, decision.mode, decision.margin_m

    def _report_timing(self, t_estimate: float, t_control: float, t_publish: float) -> None:
        """The command's time (its deadline is judged by it), the sample's age, and the stages up to it."""
        monitor = self.monitor
        monitor.report_command_out(t_publish)
        last = self.last_mocap
        if last is not None:
            monitor.report_sample_age(t_publish - last.t_exposure)
            if self._fresh_sample:  # the first command computed from this datagram
                monitor.report_stage("arrival_to_publish", t_publish - last.t_arrival)
        self._fresh_sample = False
        monitor.report_stage("controller", t_control - t_estimate)

    def finish_tick(self) -> TickRecord:
        """The rest of the tick `act` began: the records that waited for the command, the supervisor's events, the
        tick record."""
        assert self._acted is not None, "finish_tick without act"
        acted, self._acted = self._acted, None
        self.flush_records()
        self._measure_link(acted.seq, acted.t_control, self.supervisor.fans_may_run)
        self.log_supervisor_events()
        self._log_rta_switches()
        record = acted.record(self.supervisor.state, self.controller.name, 1.0 / self.plan.rate_hz)
        self.log.write_record(record, acted.t_start)
        c, est = acted.command, acted.estimate
        self.last = LastTick(acted.t_start, est.x, est.valid, est.rates_source, c.u, c.u_nominal, c.ref, c.error, c.status,
                             tuple(c.active), acted.t_flight, c.rta_mode, c.rta_margin_m)
        return record

    def stop_reason(self) -> StopReason:
        """Why this blimp's fans are stopped, for its disarmed commands (NONE while they may run): the bridge tells a
        deliberate stop from a lost link by it."""
        sup = self.supervisor
        if sup.fans_may_run:
            return StopReason.NONE
        if sup.state == SafetyState.ABORTED:
            return StopReason.ESTOP if sup.estop_latched else StopReason.ABORTED
        if sup.reason.startswith("landed"):
            return StopReason.LANDED
        return StopReason.DISARMED if self.flown or "operator" in sup.reason else StopReason.IDLE

    def _measure_link(self, seq: int, t_sent: float, armed: bool) -> None:
        """The link's health from what the ticks polled and this command (after it is out); logged once a period."""
        health = self.link_health
        for inputs in self._link_inputs:
            health.observe(inputs)
        self._link_inputs.clear()
        health.command_sent(seq, t_sent, armed)
        if t_sent >= self._next_link_health:
            self._next_link_health = t_sent + self.config.link_health.period_s
            mocap = self.mocap_rate.rate(t_sent) if self.last_mocap is not None else None
            self.link_figures = health.figures(t_sent, mocap)
            self.log.write_record(self.link_figures, t_sent)

    # ============================================================================================ events
    def event(self, t: float, kind: EventKind, reason: str) -> None:
        self.log.write_record(EventRecord(kind, self.supervisor.state, reason), t)

    def _log_rta_switches(self) -> None:
        """Every runtime-assurance switch not logged yet, as an rta event (after the command is out)."""
        if self.rta is None:
            return
        switches = self.rta.switches
        while self._rta_logged < len(switches):
            sw = switches[self._rta_logged]
            self._rta_logged += 1
            self.log.write_record(EventRecord(EventKind.RTA, self.supervisor.state, f"{sw.mode}: {sw.reason}"), sw.t)

    def log_supervisor_events(self) -> None:
        """Every supervisor transition not logged yet, as a transition event."""
        events = self.supervisor.events
        while self._events_logged < len(events):
            ev = events[self._events_logged]
            self._events_logged += 1
            self.log.write_record(EventRecord(EventKind.TRANSITION, ev.state, ev.reason), ev.t)
