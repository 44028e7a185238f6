"""Lock-step simulator: the plant (RK4, steps of at most 5 ms), the controller at its own rate with zero-order hold.

`ideal` realism: the controller's own model is the plant, the controller sees the true state, its command reaches
the plant at once and unbounded.
`lab` realism adds what the real blimp has and the model lacks, through the same code that flies:
- mocap: samples at `realism.mocap_rate_hz` with position and attitude noise, arriving `mocap_latency_s` (+ jitter)
  after exposure; the BNO055 gyro at `imu_rate_hz` with noise and bias; the ground station's estimator
  (groundstation.estimator) turns them into the state the controller sees;
- the command is delayed by `command_latency_s`, mixed and saturated by the bridge's mixer
  (firmware_bridge.shared.mixer), quantized to 1/250 throttle in a real motor packet (firmware_bridge.shared.motor_packet),
  decoded by the emulated motor board with its first-order fan lag (groundstation.emulator.motor_board);
- the plant is heavier than neutral (`net_weight_n`) and its parameters differ from the controller's model
  (`realism.mismatch`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.config import Realism, RoomSettings, SystemConfig, VehicleSettings
from groundstation.control import Controller, ControllerError, actuator_envelope, make_controller
from groundstation.control.faults import FaultyController, SimFault, active
from groundstation.control.fbl import tracking_error
from groundstation.control.room import room_margins
from groundstation.control.rta import RuntimeAssurance, recoverable_fault
from groundstation.emulator.plant import Plant
from groundstation.estimator import ImuMeasurement, MocapMeasurement, StateEstimator
from groundstation.metrics import tracking_metrics
from groundstation.records import (
    ENGAGED_STATUSES,
    CbfStatus,
    ControllerKind,
    EventKind,
    EventRecord,
    RtaMode,
    SafetyState,
    SolverReport,
    TickRecord,
    TrajectoryKind,
    TruthRecord,
    finite_or_none,
)
from groundstation.rotations import quat_from_rotation_vector, quat_multiply
from groundstation.safety import Health, SafetySupervisor
from groundstation.trajectory import Reference, cbf_gamma_override, make_trajectory


@dataclass(frozen=True)
class SimOptions:
    controller: ControllerKind = ControllerKind.FBL_CBF
    trajectory: TrajectoryKind = TrajectoryKind.HELIX
    speed: float = 1.0
    rate_hz: float | None = None      # None: config.loop.rate_hz
    realism: Realism | None = None    # None: config.sim.realism
    duration_s: float | None = None   # None: the whole trajectory, settle included
    gamma: float | None = None        # override of the CBF gammas (None: the trajectory's as-flown value, if any)
    # The plant's vehicle when it is not the controller's (None: config.vehicle). Re-flying with an identified overlay:
    # the controller gets the overlay, the plant stays the blimp that was flown (lab realism still applies its mismatch).
    plant_vehicle: VehicleSettings | None = None
    rta: bool | None = None           # runtime assurance (None: config.rta.enabled)
    faults: tuple[SimFault, ...] = ()  # injected faults (groundstation.control.faults)


@dataclass
class SimResult:
    """Per-tick time series and the summary of one simulated flight."""

    options: SimOptions
    rate_hz: float
    t: np.ndarray
    state: np.ndarray          # true state at each tick
    estimate: np.ndarray       # what the controller saw
    u: np.ndarray
    u_nominal: np.ndarray
    reference: np.ndarray      # (x, y, z, psi) reference
    cbf_status: list[CbfStatus]
    compute_s: np.ndarray
    controller_errors: int
    wall_time_s: float
    extra: dict = field(default_factory=dict)
    references: list[Reference] = field(default_factory=list)  # the reference at each tick, with its derivatives
    errors: list[np.ndarray] = field(default_factory=list)  # the controller's tracking error at each tick
    cbf_active: list[tuple[str, ...]] = field(default_factory=list)
    solver: list[SolverReport | None] = field(default_factory=list)  # per tick: NMPC ladder and solver statistics
    rta_mode: list[RtaMode | None] = field(default_factory=list)  # per tick (None: runtime assurance off)
    rta_margin: list[float] = field(default_factory=list)  # per tick: the nominal command's rollout room margin (m)
    rta_switches: list[tuple[float, RtaMode, str]] = field(default_factory=list)
    abort_reason: str = ""            # why the supervisor aborted the flight ('' when it did not; fans off after)
    abort_t: float = math.nan

    def room_margins(self, room: RoomSettings) -> dict[str, float]:
        """The closest approach of the blimp's surface to each wall over the flight (true states; m)."""
        out: dict[str, float] = {}
        for p in self.state[:, 6:9]:
            for name, h in room_margins(room, p).items():
                out[name] = min(out.get(name, math.inf), h)
        return out

    def rta_metrics(self, room: RoomSettings) -> dict[str, Any]:
        """room_min_margin_m, the closest approach per wall, rta (on/off), rta_switches, rta_backup_fraction,
        aborted and reason."""
        walls = self.room_margins(room)
        modes = [m for m in self.rta_mode if m is not None]
        return {"room_min_margin_m": min(walls.values()) if walls else math.nan, "room_margins_m": walls,
                "rta": bool(modes), "rta_switches": sum(1 for _t, mode, _r in self.rta_switches if mode == RtaMode.BACKUP),
                "rta_backup_fraction": (sum(1 for m in modes if m == RtaMode.BACKUP) / len(modes)) if modes else 0.0,
                "rta_events": [{"t": t, "mode": str(mode), "reason": r} for t, mode, r in self.rta_switches],
                "aborted": bool(self.abort_reason), "reason": self.abort_reason or None}

    def metrics(self) -> dict:
        """The paper's metrics plus RMS error, CBF activity and compute-time percentiles."""
        s = self.state
        m: dict[str, Any] = tracking_metrics(s[:, 6:9], self.reference[:, :3], s[:, 11], self.reference[:, 3], s[:, 9], s[:, 10]).as_dict()
        statuses = self.cbf_status
        n = max(len(statuses), 1)
        modified = sum(1 for st in statuses if st in ENGAGED_STATUSES)
        m.update(
            {
                "controller": self.options.controller,
                "trajectory": self.options.trajectory,
                "speed": self.options.speed,
                "rate_hz": self.rate_hz,
                "realism": self.options.realism,
                "ticks": len(statuses),
                "cbf_active_fraction": modified / n,
                "cbf_infeasible": sum(1 for st in statuses if st == CbfStatus.INFEASIBLE_RELAXED),
                "cbf_solver_failed": sum(1 for st in statuses if st == CbfStatus.SOLVER_FAILED),
                "controller_errors": self.controller_errors,
                "compute_p50_us": float(np.percentile(self.compute_s, 50) * 1e6) if len(self.compute_s) else 0.0,
                "compute_p99_us": float(np.percentile(self.compute_s, 99) * 1e6) if len(self.compute_s) else 0.0,
                "compute_max_us": float(np.max(self.compute_s) * 1e6) if len(self.compute_s) else 0.0,
                "simulated_s": float(self.t[-1]) if len(self.t) else 0.0,
                "wall_time_s": self.wall_time_s,
            }
        )
        reports = [r for r in self.solver if r is not None]
        if reports:  # NMPC: how often each rung of the deadline ladder ran, and the solver's own figures
            counts: dict[str, int] = {}
            for r in reports:
                counts[str(r.status)] = counts.get(str(r.status), 0) + 1
            m.update({"solver_status": counts, "solver_iterations_mean": float(np.mean([r.iterations for r in reports])),
                      "solver_budget_s": reports[0].budget_s})
        return m


    def tick_records(self, t0: float) -> list[tuple[float, TickRecord]]:
        """The ticks as flight-log records (the same record a flight writes), at monotonic times t0 + sim time.

        The lock-step clock has no release, compute or publish delays: those times are the tick's own instant.
        """
        dt = 1.0 / self.rate_hz
        out = []
        for k, t_sim in enumerate(self.t):
            t = t0 + float(t_sim)
            ref = self.references[k]
            out.append((t, TickRecord(
                k=k, t_release=t, t_start=t, t_publish=t, t_flight=float(t_sim), state=tuple(self.estimate[k].tolist()),
                u=tuple(self.u[k].tolist()), u_nominal=tuple(self.u_nominal[k].tolist()), ref=tuple(ref.y.tolist()),
                ref_dot=tuple(ref.y_dot.tolist()), ref_ddot=tuple(ref.y_ddot.tolist()), error=tuple(self.errors[k].tolist()),
                compute_s=float(self.compute_s[k]), cbf_status=self.cbf_status[k], cbf_active=self.cbf_active[k],
                safety=SafetyState.FLYING, controller=str(self.options.controller), dt=dt,
                solver=self.solver[k] if self.solver else None,
                rta_mode=self.rta_mode[k] if self.rta_mode else None,
                rta_margin_m=finite_or_none(self.rta_margin[k]) if self.rta_margin else None)))
        return out

    def event_records(self, t0: float) -> list[tuple[float, EventRecord]]:
        """The runtime assurance's switches and the abort (if any), as the flight's event records."""
        out = [(t0 + t, EventRecord(EventKind.RTA, SafetyState.FLYING, f"{mode}: {reason}"))
               for t, mode, reason in self.rta_switches]
        if self.abort_reason:
            out.append((t0 + self.abort_t, EventRecord(EventKind.TRANSITION, SafetyState.ABORTED, self.abort_reason)))
        return sorted(out, key=lambda item: item[0])

    def truth_records(self, t0: float) -> list[tuple[float, TruthRecord]]:
        """The true state at each tick, as flight-log records."""
        return [(t0 + float(t_sim), TruthRecord(tuple(self.state[k].tolist()))) for k, t_sim in enumerate(self.t)]


class SimulatedBlimp:
    """One blimp's plant and what lies between it and its controller: mocap and IMU samples, the estimator, the
    command's delay, mixer, motor packet and fan lag (lab realism), or nothing at all (ideal realism).

    `observe(t)` is what the controller sees at a tick, `command(t, u)` hands it the tick's command, and
    `physics_step(ts, dt)` advances it by one physics step starting at ts. Each blimp has its own random stream.
    """

    def __init__(self, config: SystemConfig, lab: bool, start: np.ndarray, start_yaw: float,
                 rng: np.random.Generator, plant_vehicle: VehicleSettings | None = None) -> None:
        self.config = config
        self.lab = lab
        self.plant = Plant(plant_vehicle or config.vehicle, config.realism if lab else None, start, start_yaw)
        self.rng = rng
        r = config.realism
        self.mocap_period = 1.0 / r.mocap_rate_hz
        self.imu_period = 1.0 / r.imu_rate_hz
        self.next_mocap = 0.0
        self.next_imu = 0.0
        self.pending_cmd: deque[tuple[float, np.ndarray]] = deque()
        self.pending_mocap: deque[tuple[float, MocapMeasurement]] = deque()
        self.pending_imu: deque[tuple[float, ImuMeasurement]] = deque()
        self.frozen = False  # mocap frozen (a fault): no sample reaches the estimator, which coasts
        self.last_mocap_t = 0.0
        self._last_seen: np.ndarray | None = None
        if lab:
            from firmware_bridge.shared.mixer import Mixer
            from firmware_bridge.shared.motor_packet import PacketEncoder
            from groundstation.emulator.motor_board import MotorBoard

            self.mixer = Mixer(config.actuators)
            self.encoder = PacketEncoder(config.actuators)
            self.board = MotorBoard(config.actuators, config.realism.fan_time_constant_s)
            self.estimator = StateEstimator(config.estimator)

    def _mocap_sample(self, t: float) -> MocapMeasurement:
        r = self.config.realism
        pos = np.asarray(self.plant.x[6:9]) + self.rng.normal(0.0, r.position_noise_m, 3)
        noise = self.rng.normal(0.0, math.radians(r.attitude_noise_deg), 3)
        q = quat_multiply(self.plant.quaternion(), quat_from_rotation_vector(noise))
        return MocapMeasurement(t, tuple(pos), tuple(q), True)

    def _imu_sample(self, t: float) -> ImuMeasurement:
        r = self.config.realism
        bias = np.radians(r.gyro_bias_dps)
        gyro = self.plant.body_rates() + bias + self.rng.normal(0.0, math.radians(r.gyro_noise_dps), 3)
        return ImuMeasurement(t, tuple(gyro))

    def observe(self, t: float) -> np.ndarray:
        """The state the controller sees at tick time t: the estimate from the samples that arrived by t (lab), or
        the true state (ideal, and lab before the first mocap sample)."""
        if not self.lab:
            if not self.frozen or self._last_seen is None:
                self._last_seen, self.last_mocap_t = self.plant.state, t
            return self._last_seen
        while self.pending_mocap and self.pending_mocap[0][0] <= t:
            arrival, sample = self.pending_mocap.popleft()
            if not self.frozen:
                self.estimator.add_mocap(sample)
                self.last_mocap_t = arrival
        while self.pending_imu and self.pending_imu[0][0] <= t:
            self.estimator.add_imu(self.pending_imu.popleft()[1])
        est = self.estimator.estimate(t)
        return est.x if est.valid else self.plant.state

    def command(self, t: float, u: np.ndarray) -> None:
        """The tick's command: to the plant at once (ideal), or after command_latency_s through the bridge (lab)."""
        if self.lab:
            self.pending_cmd.append((t + self.config.realism.command_latency_s, np.asarray(u, dtype=float)))
        else:
            self.plant.set_wrench(np.asarray(u, dtype=float))

    def physics_step(self, ts: float, dt: float) -> None:
        """One physics step from time ts: commands due, sensor samples taken, the fans, the plant."""
        if self.lab:
            r = self.config.realism
            while self.pending_cmd and self.pending_cmd[0][0] <= ts + 1e-12:
                _, command = self.pending_cmd.popleft()
                self.board.feed(self.encoder.encode(self.mixer.mix(command.tolist()).duties))
            while self.next_mocap <= ts + 1e-12:
                latency = max(0.0, r.mocap_latency_s + self.rng.normal(0.0, r.mocap_latency_jitter_s))
                self.pending_mocap.append((self.next_mocap + latency, self._mocap_sample(self.next_mocap)))
                self.next_mocap += self.mocap_period
            while self.next_imu <= ts + 1e-12:
                self.pending_imu.append((self.next_imu + r.imu_latency_s, self._imu_sample(self.next_imu)))
                self.next_imu += self.imu_period
            self.board.advance(dt)
            self.plant.set_wrench(self.board.wrench())
        self.plant.step(dt)

    def extra(self) -> dict:
        """What the SimResult carries besides the time series (the estimator's counters, lab)."""
        return {"estimator": dict(self.estimator.counts)} if self.lab else {}


class TickRecorder:
    """The per-tick time series of one blimp, turned into a SimResult at the end."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.state: list[np.ndarray] = []
        self.estimate: list[np.ndarray] = []
        self.u: list[np.ndarray] = []
        self.u_nominal: list[np.ndarray] = []
        self.reference: list[np.ndarray] = []
        self.status: list[CbfStatus] = []
        self.compute: list[float] = []
        self.references: list[Reference] = []
        self.errors: list[np.ndarray] = []
        self.active: list[tuple[str, ...]] = []
        self.solver: list[SolverReport | None] = []
        self.rta_mode: list[RtaMode | None] = []
        self.rta_margin: list[float] = []
        self.controller_errors = 0

    def note_rta(self, mode: RtaMode, margin_m: float, u: np.ndarray) -> None:
        """The runtime assurance's choice for the tick just recorded (the command it let out replaces the nominal one)."""
        self.rta_mode[-1] = mode
        self.rta_margin[-1] = margin_m
        self.u[-1] = np.asarray(u, dtype=float)

    def step(self, controller: Controller, t: float, x_seen: np.ndarray, ref: Reference, true_state: np.ndarray,
             before: Callable[[], None] | None = None) -> np.ndarray:
        """One controller step, timed (`before`, e.g. setting the neighbours, inside the timing) and recorded; the
        command (zeros after a ControllerError, counted)."""
        c0 = time.perf_counter()
        active: tuple[str, ...] = ()
        try:
            if before is not None:
                before()
            out = controller.step(t, x_seen, ref)
            u, un, status = out.u, out.u_nominal, (out.cbf.status if out.cbf else CbfStatus.NONE)
            error, solver = out.error, out.solver
            if out.cbf is not None:
                active = tuple(out.cbf.active)
        except ControllerError:
            self.controller_errors += 1
            u, un, status, error, solver = np.zeros(4), np.zeros(4), CbfStatus.CONTROLLER_ERROR, None, None
        self.compute.append(time.perf_counter() - c0)
        self.references.append(ref)
        self.errors.append(error if error is not None else tracking_error(np.asarray(x_seen, dtype=float), ref))
        self.active.append(active)
        self.t.append(t)
        self.state.append(true_state)
        self.estimate.append(np.asarray(x_seen, dtype=float))
        self.u.append(np.asarray(u, dtype=float))
        self.u_nominal.append(np.asarray(un, dtype=float))
        self.reference.append(ref.y.copy())
        self.status.append(status)
        self.solver.append(solver)
        self.rta_mode.append(None)
        self.rta_margin.append(math.nan)
        return np.asarray(u, dtype=float)

    def result(self, options: SimOptions, rate_hz: float, wall_time_s: float, extra: dict) -> SimResult:
        return SimResult(options, rate_hz, np.array(self.t), np.array(self.state), np.array(self.estimate),
                         np.array(self.u), np.array(self.u_nominal), np.array(self.reference), self.status,
                         np.array(self.compute), self.controller_errors, wall_time_s, extra, self.references,
                         self.errors, self.active, self.solver, self.rta_mode, self.rta_margin)


def assured_command(rta: RuntimeAssurance, config: SystemConfig, recorder: TickRecorder, t: float, x_seen: np.ndarray,
                    u: np.ndarray, mocap_age_s: float, missed_streak: int) -> np.ndarray:
    """The runtime assurance's command for the tick `recorder` just recorded (noted there): the nominal `u` if the
    monitor accepts it, else the backup's (a recoverable fault of the tick hands over at once)."""
    status = recorder.status[-1]
    failure = "ControllerError" if status == CbfStatus.CONTROLLER_ERROR else ""
    fault = recoverable_fault(config, failure, status, recorder.solver[-1], mocap_age_s, missed_streak)
    decision = rta.decide(t, x_seen, None if fault else u, fault)
    recorder.note_rta(decision.mode, decision.margin_m, decision.u)
    return decision.u


def new_assurance(config: SystemConfig, options: SimOptions, rate_hz: float, lab: bool) -> RuntimeAssurance | None:
    """A blimp's runtime assurance when it is on (`options.rta`, default `rta.enabled`); the ideal plant has no fan
    lag for the monitor to allow for."""
    on = config.rta.enabled if options.rta is None else options.rta
    return RuntimeAssurance(config, rate_hz, actuator_envelope(config), actuator_lag_s=None if lab else 0.0) if on else None


def resolved_options(config: SystemConfig, options: SimOptions) -> tuple[SimOptions, float, int, float]:
    """(options with the realism filled in, control rate, physics steps per tick, physics step) of a simulation."""
    realism = options.realism or config.sim.realism
    rate = float(options.rate_hz or config.loop.rate_hz)
    # Whole physics steps per control period (the controller runs on step boundaries).
    steps_per_tick = max(1, round(1.0 / (rate * config.sim.physics_step_s)))
    return SimOptions(**{**options.__dict__, "realism": realism}), rate, steps_per_tick, 1.0 / (rate * steps_per_tick)


def tick_count(options: SimOptions, rate: float, trajectory_duration: float) -> int:
    """Ticks of a run: the whole trajectory (settle included) or `duration_s`, both ends included."""
    duration = options.duration_s if options.duration_s is not None else trajectory_duration
    return math.floor(duration * rate + 1e-9) + 1


class LockstepSimulator:
    """Runs one flight faster than real time; `run()` returns a SimResult.

    The safety supervisor watches it as it would a flight (geofence, attitude, mocap staleness, deadline streaks,
    controller failures): an abort cuts the fans (zero commands) and the plant drifts on to the end. With the runtime
    assurance on (`options.rta`, default `rta.enabled`) the monitor picks each tick's command, and the recoverable
    faults hand over to the backup instead of aborting (docs/safety.md).
    """

    def __init__(self, config: SystemConfig, options: SimOptions) -> None:
        self.config = config
        self.options, self.rate, self.steps_per_tick, self.dt = resolved_options(config, options)
        self.lab = self.options.realism == "lab"
        start = np.asarray(config.sim.start_ned, dtype=float)
        self.blimp = SimulatedBlimp(config, self.lab, start, 0.0, np.random.default_rng(config.sim.seed),
                                    options.plant_vehicle)
        self.plant = self.blimp.plant
        self.trajectory = make_trajectory(options.trajectory, config.trajectories, start, 0.0, options.speed)
        gamma = options.gamma if options.gamma is not None else cbf_gamma_override(options.trajectory, config.trajectories)
        self.controller: Controller = make_controller(options.controller, config, self.rate, gamma=gamma)
        if options.faults:
            self.controller = FaultyController(self.controller, options.faults)
        self.rta = new_assurance(config, self.options, self.rate, self.lab)
        self.supervisor = SafetySupervisor(config.safety, state=SafetyState.FLYING)
        self._streak = 0

    def _supervise(self, t: float, x_seen: np.ndarray, status: CbfStatus, u: np.ndarray) -> None:
        """The supervisor's checks of this tick (with the runtime assurance, a streak aborts only at rta.abort_streak)."""
        sup = self.supervisor
        health = Health(t, t - self.blimp.last_mocap_t, 0.0, 0.0, True, 0.0, x_seen, self._streak)
        sup.check(health, None if self.rta is None else self.config.rta.abort_streak)
        if self.rta is None:
            sup.command_ok(t, u, "controller error" if status == CbfStatus.CONTROLLER_ERROR else "")

    def _command(self, k: int, t: float, recorder: TickRecorder) -> np.ndarray:
        """One tick: observe, the nominal controller, the monitor (if on), the supervisor; the command sent."""
        blimp, faults = self.blimp, self.options.faults
        blimp.frozen = active(faults, "mocap_freeze", t)
        self._streak = self._streak + 1 if active(faults, "deadline_streak", t) else 0
        x_seen = blimp.observe(t)
        u = recorder.step(self.controller, t, x_seen, self.trajectory(t), self.plant.state)
        status = recorder.status[-1]
        if self.rta is not None and self.supervisor.fans_may_run:
            u = assured_command(self.rta, self.config, recorder, t, x_seen, u, t - blimp.last_mocap_t, self._streak)
        self._supervise(t, x_seen, status, u)
        if not self.supervisor.fans_may_run:
            u = np.zeros(4)
            recorder.u[-1] = u
        return u

    def run(self) -> SimResult:
        n_ticks = tick_count(self.options, self.rate, self.trajectory.duration)
        blimp, recorder = self.blimp, TickRecorder()
        wall0 = time.perf_counter()
        step = 0
        for k in range(n_ticks):
            t = k / self.rate
            # ---- control tick at t (the plant is at t)
            blimp.command(t, self._command(k, t, recorder))
            if k == n_ticks - 1:
                break
            # ---- physics until the next tick
            for _ in range(self.steps_per_tick):
                blimp.physics_step(step * self.dt, self.dt)
                step += 1
        result = recorder.result(self.options, self.rate, time.perf_counter() - wall0, blimp.extra())
        if self.rta is not None:
            result.rta_switches = [(sw.t, sw.mode, sw.reason) for sw in self.rta.switches]
        sup = self.supervisor
        if sup.state == SafetyState.ABORTED:
            result.abort_reason = sup.reason
            result.abort_t = next(ev.t for ev in sup.events if ev.state == SafetyState.ABORTED)
        return result


def simulate(config: SystemConfig, **options) -> SimResult:
    """Shortcut: `simulate(config, controller="fbl", trajectory="line", speed=3, rate_hz=100, realism="lab")`."""
    return LockstepSimulator(config, SimOptions(**options)).run()
