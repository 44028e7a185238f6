"""One blimp's tick, with fakes and a fake clock: arming, the hold, flying, the landing ramp, every abort path and the
command itself. No processes, no sockets: groundstation.flight.interfaces are the seams."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from flight_fakes import FakeClock, FakeLab, FakeLink, FakeLog

from firmware_bridge.shared.wire import CommandTiming, StopReason
from groundstation.config import SystemConfig
from groundstation.control import Controller, ControllerError, make_controller
from groundstation.flight.pilot import ArrivalRate, FlightPlan, Pilot
from groundstation.realtime.loop import DeadlineMonitor
from groundstation.records import (
    BridgeStatusRecord,
    ControllerKind,
    EventKind,
    EventRecord,
    ImuRecord,
    MocapRecord,
    OperatorAction,
    RtaMode,
    SafetyState,
    TickRecord,
    TrajectoryKind,
)

RATE = 50.0
DT = 1.0 / RATE


def config(rta: bool = True, **safety) -> SystemConfig:
    c = SystemConfig()
    return dataclasses.replace(c, safety=dataclasses.replace(c.safety, **safety),
                               rta=dataclasses.replace(c.rta, enabled=rta))


class Rig:
    """A pilot in a fake world, ticked at RATE on a fake clock."""

    def __init__(self, cfg: SystemConfig | None = None, trajectory=TrajectoryKind.LINE, speed: float = 20.0) -> None:
        self.config = cfg or config()
        self.clock = FakeClock()
        self.link = FakeLink()
        self.log = FakeLog()
        self.lab = FakeLab(self.clock, self.link)
        self.monitor = DeadlineMonitor(RATE)
        self.plan = FlightPlan(ControllerKind.FBL_CBF, trajectory, speed, RATE)
        self.pilot = Pilot(self.config, self.plan, self.link, self.log, self.monitor, clock=self.clock)
        self.k = 0
        self.mocap_on = self.imu_on = self.status_on = True

    def tick(self, n: int = 1) -> TickRecord:
        record = None
        for _ in range(n):
            self.clock.advance(DT)
            if self.mocap_on:
                self.pilot.on_mocap(self.lab.mocap())
            if self.imu_on:
                self.lab.imu()
            if self.status_on:
                self.lab.status()
            self.k += 1
            record = self.pilot.tick(self.clock(), self.k, 0)
        assert record is not None
        return record

    @property
    def state(self) -> SafetyState:
        return self.pilot.supervisor.state

    def transitions(self) -> list[tuple[SafetyState, str]]:
        return [(e.state, e.reason) for e in self.log.of(EventRecord) if e.kind == EventKind.TRANSITION]

    def fly_until(self, state: SafetyState, limit_s: float = 30.0) -> None:
        for _ in range(int(limit_s * RATE)):
            self.tick()
            if self.state == state:
                return
        raise AssertionError(f"never reached {state}; transitions {self.transitions()}")


def flying_rig(rta: bool = True, **safety) -> Rig:
    rig = Rig(config(rta, **safety))
    rig.fly_until(SafetyState.FLYING)
    return rig


# ---------------------------------------------------------------------------------------------- the nominal flight
def test_arms_holds_the_start_pose_then_flies_the_trajectory_and_lands():
    rig = Rig()
    first = rig.tick()
    assert rig.state == SafetyState.ARMED  # mocap, IMU and bridge fresh on the first tick
    assert first.safety == SafetyState.ARMED and first.ref == (0.0, 0.0, -1.0, 0.0)  # the hold reference
    assert rig.link.commands[-1].armed
    hold_ticks = round(rig.config.safety.arm_hold_s * RATE)
    rig.tick(hold_ticks - 1)
    assert rig.state == SafetyState.ARMED
    rig.tick(2)  # the hold ends after arm_hold_s (within a tick: the fake clock adds up floats)
    assert rig.state == SafetyState.FLYING and rig.pilot.flown
    rig.fly_until(SafetyState.LANDING, limit_s=30.0)  # the line at x20: 2 s of motion, then its 20 s settle
    assert rig.transitions()[-1] == (SafetyState.LANDING, "trajectory complete")
    rig.fly_until(SafetyState.DISARMED, limit_s=5.0)
    assert rig.transitions()[-1][1] == "landed (commands ramped to zero)"
    assert not rig.link.commands[-1].armed and rig.link.commands[-1].u == (0.0, 0.0, 0.0, 0.0)
    assert rig.link.commands[-1].stop == StopReason.LANDED  # a deliberate stop, said to the bridge
    assert {c.stop for c in rig.link.commands if c.armed} == {StopReason.NONE}


def test_the_command_is_the_controllers_for_the_estimate_and_reference_of_the_tick():
    rig = flying_rig()
    shadow = make_controller(ControllerKind.FBL_CBF, rig.config, RATE)
    for _ in range(20):
        record = rig.tick()
        ref = rig.pilot.last.ref
        expected = shadow.step(record.t_flight, np.asarray(record.state), ref)
        sent = rig.link.commands[-1]
        assert sent.armed and sent.seq == record.seq
        assert np.allclose(sent.u, expected.u, atol=1e-12) and record.u == sent.u
        assert record.cbf_status == expected.cbf.status


def test_the_landing_ramp_scales_the_command_down_to_zero():
    rig = flying_rig(landing_ramp_s=1.0)
    rig.fly_until(SafetyState.LANDING, limit_s=30.0)
    t_landing = rig.clock()
    scales = []
    shadow = make_controller(ControllerKind.FBL_CBF, rig.config, RATE)
    while rig.state == SafetyState.LANDING:
        record = rig.tick()
        if rig.state != SafetyState.LANDING:
            break
        nominal = shadow.step(record.t_flight, np.asarray(record.state), rig.pilot.last.ref).u
        big = np.argmax(np.abs(nominal))
        if abs(nominal[big]) > 1e-6:
            scales.append(record.u[big] / nominal[big])
    assert scales and all(0.0 <= s <= 1.0 + 1e-9 for s in scales)
    assert scales == sorted(scales, reverse=True)  # it only goes down
    assert rig.clock() - t_landing == pytest.approx(1.0, abs=2 * DT)


def test_records_follow_the_command_and_link_records_precede_the_tick():
    rig = Rig()
    rig.tick(3)
    kinds = [type(r).__name__ for r, _ in rig.log.records]
    tick_at = kinds.index("TickRecord")
    assert "MocapRecord" in kinds[:tick_at] and "ImuRecord" in kinds[:tick_at] and "BridgeStatusRecord" in kinds[:tick_at]
    tick = rig.log.of(TickRecord)[-1]
    assert tick.t_start <= tick.t_estimate <= tick.t_control <= tick.t_publish
    assert tick.valid and tick.rates_source == "imu" and tick.controller == "fbl-cbf"
    assert len(rig.log.of(MocapRecord)) == 3 and len(rig.log.of(ImuRecord)) == 3
    assert rig.log.of(BridgeStatusRecord)[-1].state == "active"


# ---------------------------------------------------------------------------------------------- arming
@pytest.mark.parametrize("missing, reason", [
    ("mocap", "no fresh mocap"),
    ("imu", "no fresh IMU"),
    ("status", "bridge not alive"),
    ("alive", "bridge not alive"),
])
def test_it_does_not_arm_without_fresh_inputs(missing, reason):
    rig = Rig()
    if missing == "alive":
        rig.link.bridge_alive = False
    else:
        setattr(rig, f"{missing}_on", False)
    rig.tick(10)
    assert rig.state == SafetyState.DISARMED
    assert rig.pilot.supervisor.reason == f"cannot arm: {reason}"
    assert all(not c.armed and c.u == (0.0, 0.0, 0.0, 0.0) for c in rig.link.commands)


def test_without_auto_arm_the_operator_arms():
    rig = Rig(config(auto_arm=False))
    rig.tick(5)
    assert rig.state == SafetyState.DISARMED
    rig.lab.operator(OperatorAction.ARM)
    rig.tick()
    assert rig.state == SafetyState.ARMED
    ops = [e for e in rig.log.of(EventRecord) if e.kind == EventKind.OPERATOR]
    assert ops[-1].reason == "operator request: arm from operator-test"


# ---------------------------------------------------------------------------------------------- every abort path
def aborted_with(rig: Rig, text: str) -> None:
    assert rig.state == SafetyState.ABORTED, rig.transitions()
    assert text in rig.pilot.supervisor.reason, rig.pilot.supervisor.reason
    last = rig.link.commands[-1]
    assert not last.armed and last.u == (0.0, 0.0, 0.0, 0.0)
    assert rig.transitions()[-1][0] == SafetyState.ABORTED


@pytest.mark.parametrize("silence, threshold, extra_ticks, reason", [
    (lambda rig: setattr(rig, "mocap_on", False), "mocap_stale_s", 1, "mocap stale"),
    (lambda rig: setattr(rig.lab, "tracking_valid", False), "tracking_lost_s", 2, "tracking lost"),
    (lambda rig: setattr(rig, "imu_on", False), "imu_stale_s", 1, "IMU stale"),
    (lambda rig: setattr(rig, "status_on", False), "bridge_lost_s", 1, "no status for"),
], ids=["stale mocap", "lost tracking", "stale IMU", "bridge status stops"])
def test_abort_when_an_input_stays_away_past_its_threshold(silence, threshold, extra_ticks, reason):
    rig = flying_rig()
    silence(rig)
    rig.tick(int(getattr(rig.config.safety, threshold) * RATE) + extra_ticks)
    aborted_with(rig, reason)


def test_abort_when_the_bridge_liveliness_goes():
    rig = flying_rig()
    rig.link.bridge_alive = False
    rig.tick()
    aborted_with(rig, "liveliness token disappeared")


def test_abort_outside_the_geofence():
    rig = flying_rig()
    rig.lab.position = (0.0, 0.0, 0.5)  # below the floor limit of -0.1 m
    rig.tick(8)  # the outlier gate rejects a jump a few times, then the filter re-initialises on it
    aborted_with(rig, "outside the geofence (z")


def test_abort_beyond_the_hard_attitude_limit():
    rig = flying_rig()
    roll = math.radians(30.0)
    rig.lab.quaternion = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    rig.tick(2)
    aborted_with(rig, "beyond the hard limit")


def test_abort_on_a_streak_of_missed_deadlines():
    rig = flying_rig(rta=False, missed_deadline_streak=5)
    rig.monitor.streak = 5
    rig.tick()
    aborted_with(rig, "5 missed deadlines in a row")


class Failing(Controller):
    name = "failing"

    def step(self, t, x, ref):
        raise ControllerError("singular B")


class NonFinite(Controller):
    """The real controller's output with a NaN in the command."""

    name = "broken"

    def __init__(self, real: Controller) -> None:
        self.real = real

    def step(self, t, x, ref):
        return dataclasses.replace(self.real.step(t, x, ref), u=np.array([math.nan, 0.0, 0.0, 0.0]))


def test_abort_on_a_controller_failure():
    rig = flying_rig(rta=False)
    rig.pilot.controller = Failing()
    rig.tick()
    aborted_with(rig, "controller failure: singular B")


def test_abort_on_a_non_finite_command():
    rig = flying_rig(rta=False)
    rig.pilot.controller = NonFinite(rig.pilot.controller)
    rig.tick()
    aborted_with(rig, "non-finite command")


def test_an_estop_message_aborts_and_latches_until_a_reset():
    rig = flying_rig()
    rig.lab.estop("dashboard")
    rig.tick()
    aborted_with(rig, "e-stop (Zenoh message from dashboard)")
    assert rig.pilot.supervisor.estop_latched
    assert [e.reason for e in rig.log.of(EventRecord) if e.kind == EventKind.ESTOP] == [
        "e-stop message on blimp/01/estop (dashboard)"]
    rig.lab.operator(OperatorAction.ARM)
    rig.tick()
    assert rig.state == SafetyState.ABORTED  # latched: arming is not even considered
    rig.lab.operator(OperatorAction.RESET)
    rig.tick()
    assert rig.state == SafetyState.DISARMED and not rig.pilot.supervisor.estop_latched


def test_operator_land_and_disarm():
    rig = flying_rig()
    rig.lab.operator(OperatorAction.LAND)
    rig.tick()
    assert rig.transitions()[-1] == (SafetyState.LANDING, "landing requested by operator")
    rig.lab.operator(OperatorAction.DISARM)
    rig.tick()
    assert rig.state == SafetyState.DISARMED and not rig.link.commands[-1].armed
    assert rig.link.commands[-1].stop == StopReason.DISARMED


def test_an_abort_and_an_estop_say_so_in_the_disarmed_command():
    rig = flying_rig()
    rig.mocap_on = False
    rig.tick(int(rig.config.safety.mocap_stale_s * RATE) + 1)
    assert rig.link.commands[-1].stop == StopReason.ABORTED
    rig = flying_rig()
    rig.lab.estop("dashboard")
    rig.tick()
    assert rig.link.commands[-1].stop == StopReason.ESTOP


def test_an_exception_in_the_tick_aborts_and_sends_a_disarmed_zero():
    rig = flying_rig()

    def broken_estimate(t):
        raise RuntimeError("estimator bug")

    rig.pilot.estimator.estimate = broken_estimate
    rig.clock.advance(DT)
    assert not rig.pilot.guard(rig.pilot.tick, rig.clock(), rig.k + 1, 0)
    aborted_with(rig, "internal error in the control tick: RuntimeError('estimator bug')")
    assert rig.pilot.internal_errors == 1


@pytest.mark.parametrize("step", ["sense", "act", "finish_tick"])
def test_an_exception_in_each_step_of_the_tick_is_guarded_alike(step):
    """sense, act and finish_tick run under one guard: whichever raises, this blimp aborts and a disarmed zero goes out."""
    rig = flying_rig()
    rig.clock.advance(DT)
    rig.pilot.on_mocap(rig.lab.mocap())
    pilot = rig.pilot
    calls = {"sense": (), "act": (rig.clock(), rig.k + 1, 0), "finish_tick": ()}

    def broken(*_args) -> None:
        raise RuntimeError(f"{step} bug")

    if step == "finish_tick":
        assert pilot.guard(pilot.act, rig.clock(), rig.k + 1, 0)
        pilot.flush_records = broken
    else:
        pilot._take_link_inputs = broken
    assert not pilot.guard(getattr(pilot, step), *calls[step])
    aborted_with(rig, f"internal error in the control tick: RuntimeError('{step} bug')")
    assert pilot.internal_errors == 1 and pilot._acted is None


# ---------------------------------------------------------------------------------------------- runtime assurance
def rta_events(rig: Rig) -> list[str]:
    return [e.reason for e in rig.log.of(EventRecord) if e.kind == EventKind.RTA]


def test_with_the_runtime_assurance_a_nominal_flight_records_its_mode_and_margin():
    rig = flying_rig()
    record = rig.tick()
    assert record.rta_mode == RtaMode.NOMINAL and record.rta_margin_m is not None and record.rta_margin_m > 0.5
    assert rig.pilot.last.rta_mode == RtaMode.NOMINAL and rta_events(rig) == []


def test_a_controller_failure_hands_over_to_the_backup_on_its_tick_instead_of_aborting():
    rig = flying_rig()
    rig.tick(5)
    rig.pilot.controller = Failing()
    record = rig.tick()
    assert rig.state == SafetyState.FLYING and record.rta_mode == RtaMode.BACKUP
    sent = rig.link.commands[-1]
    backup = rig.pilot.rta.backup.command(np.asarray(record.state))  # the backup's law at the tick's estimate
    assert sent.armed and np.allclose(sent.u, backup, atol=1e-12) and record.u == sent.u
    assert rta_events(rig) == ["backup: fault: controller failure: singular B"]
    rig.tick(int(RATE))  # the controller never recovers: the backup flies on, nothing aborts
    assert rig.state == SafetyState.FLYING and rig.tick().rta_mode == RtaMode.BACKUP


def test_a_non_finite_command_hands_over_and_the_nominal_controller_returns_after_the_hysteresis():
    rig = flying_rig()
    real = rig.pilot.controller
    rig.pilot.controller = NonFinite(real)
    assert rig.tick().rta_mode == RtaMode.BACKUP and all(math.isfinite(v) for v in rig.link.commands[-1].u)
    rig.pilot.controller = real
    recover = round(rig.config.rta.recover_s * RATE)
    modes = [rig.tick().rta_mode for _ in range(recover + 2)]
    assert modes[recover - 2] == RtaMode.BACKUP and modes[-1] == RtaMode.NOMINAL
    assert rig.state == SafetyState.FLYING
    assert rta_events(rig)[0].startswith("backup: fault: non-finite") and rta_events(rig)[1].startswith("nominal: ")


def test_a_deadline_streak_hands_over_and_only_the_longer_streak_aborts():
    rig = flying_rig(missed_deadline_streak=5)
    rig.monitor.streak = 5
    assert rig.tick().rta_mode == RtaMode.BACKUP and rig.state == SafetyState.FLYING
    assert rta_events(rig) == ["backup: fault: 5 missed deadlines in a row"]
    rig.monitor.streak = rig.config.rta.abort_streak
    rig.tick()
    aborted_with(rig, f"{rig.config.rta.abort_streak} missed deadlines in a row")


def echoing(rig: Rig, ticks: int, echo: bool = True) -> list[RtaMode]:
    """Tick with a bridge that applies every armed command 1 ms after it is sent and echoes its timing (as
    blimp/<id>/bridge/timing), or (echo False) applies nothing while its status still arrives: a degraded link."""
    modes = []
    for _ in range(ticks):
        modes.append(rig.tick().rta_mode)
        sent = rig.link.commands[-1]
        if echo and sent.armed:
            t_ns = int(sent.t * 1e9)
            rig.link.pending.timing.append(CommandTiming(sent.seq, t_ns, t_ns + 1_000_000, t_ns + 1_100_000))
    return modes


def test_a_degraded_link_hands_over_to_the_backup_and_back_a_dead_one_still_aborts():
    """Issue 19 item 4: no command applied at the bridge for rta.command_gap_s while mocap is fresh: the backup
    (brake and hold) flies, the flight goes on, and the nominal controller is back once the link has carried it
    for rta.recover_s. Where the backup cannot help (its commands cross the same link): the bridge's status lost
    too, the station aborts as before."""
    rig = flying_rig()
    assert set(echoing(rig, 50)) == {RtaMode.NOMINAL}
    gap_ticks = math.ceil(rig.config.rta.command_gap_s * RATE)
    modes = echoing(rig, gap_ticks + 2, echo=False)
    assert modes[gap_ticks - 2] == RtaMode.NOMINAL and modes[-1] == RtaMode.BACKUP
    assert rig.state == SafetyState.FLYING and rta_events(rig)[0].startswith("backup: fault: command link gap of")
    modes = echoing(rig, round((rig.config.rta.recover_s + 0.2) * RATE))
    assert modes[-1] == RtaMode.NOMINAL and rta_events(rig)[-1].startswith("nominal: margins recovered")
    rig.status_on = False  # the link dead: no status either
    echoing(rig, round((rig.config.safety.bridge_lost_s + 0.05) * RATE), echo=False)
    assert rta_events(rig)[-1].startswith("backup: fault: command link gap of")
    aborted_with(rig, "bridge lost: no status for")


def test_a_short_mocap_gap_coasts_on_the_backup_and_a_long_one_still_aborts():
    rig = flying_rig()
    rig.mocap_on = False
    gap_ticks = math.ceil(rig.config.rta.mocap_gap_s * RATE)
    modes = [rig.tick().rta_mode for _ in range(gap_ticks + 1)]
    assert modes[gap_ticks - 2] == RtaMode.NOMINAL and modes[-1] == RtaMode.BACKUP
    assert rig.state == SafetyState.FLYING and rta_events(rig)[0].startswith("backup: fault: mocap gap of")
    rig.tick(round(rig.config.safety.mocap_stale_s * RATE))
    aborted_with(rig, "mocap stale")


def test_the_arrival_rate_counts_the_last_second_as_a_scan_of_every_arrival_would():
    rng = np.random.default_rng(3)
    arrivals = np.cumsum(rng.uniform(0.0, 2.0 / 120.0, 1200))  # ~120 Hz with jitter
    arrivals[600:] += 1.5  # and a 1.5 s gap in the middle
    rate = ArrivalRate()
    seen: list[float] = []
    asked = np.maximum.accumulate(arrivals + rng.uniform(0.0, 0.02, len(arrivals)))  # the clock's order
    for t, now in zip(arrivals, asked):
        rate.add(float(t))
        seen.append(float(t))
        kept = seen[-1024:]  # what the deque holds
        assert rate.rate(float(now)) == sum(1 for a in kept if a > now - 1.0)
    after = float(arrivals[-1])
    assert rate.rate(after + 0.5) == sum(1 for a in arrivals if a > after - 0.5)
    assert rate.rate(after + 1.0) == 0.0
