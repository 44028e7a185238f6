"""A whole flight in one process, with fakes for the mocap source, the link, the log and the release timer, and a
fake clock: the run loop, the end of a flight, the phase lock to the camera, telemetry and the status output."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from pathlib import Path
from typing import ClassVar

import pytest
from flight_fakes import FakeClock, FakeLab, FakeLink, FakeLog, FakeMocap

from firmware_bridge.shared.keys import blimp_keys
from groundstation.config import SystemConfig
from groundstation.flight.flight import Flight, FlightPlan, Seat, SyncState
from groundstation.records import (
    ControllerKind,
    DeadlineRecord,
    EventKind,
    EventRecord,
    SafetyState,
    Telemetry,
    TickRecord,
    TrajectoryKind,
)

RATE = 50.0


class FakeLoop:
    """A release timer driven by the test's fake world: each release advances the clock by one period, lets the lab
    produce its inputs, and runs the tick (what FixedRateLoop does on a timerfd)."""

    made: ClassVar[list[FakeLoop]] = []

    def __init__(self, rate_hz, tick, *, timer=None, monitor=None, anchor=None, world=None) -> None:
        self.rate_hz, self.tick, self.monitor, self.anchor = rate_hz, tick, monitor, anchor
        self.world = world
        self.running = False
        self.task: asyncio.Task | None = None
        FakeLoop.made.append(self)

    def start(self) -> None:
        self.running = True
        if self.world is not None:
            self.task = asyncio.get_running_loop().create_task(self._run())

    def stop(self) -> None:
        self.running = False

    async def _run(self) -> None:
        k = 0
        period = 1.0 / self.rate_hz
        while self.running:
            now = self.world.step(period)
            release_ns = round(now * 1e9)
            self.monitor.begin_tick(release_ns, release_ns, 0)
            self.tick(now, k, 0)
            self.monitor.end_tick(release_ns + 1000)
            k += 1
            await asyncio.sleep(0)


class World:
    """The fake lab around the flight: mocap (queued for the source's poll), IMU and bridge status every period."""

    def __init__(self, clock: FakeClock, link: FakeLink, mocap: FakeMocap) -> None:
        self.clock, self.mocap = clock, mocap
        self.lab = FakeLab(clock, link)
        self.inputs = True

    def step(self, period: float) -> float:
        now = self.clock.advance(period)
        if self.inputs:
            self.mocap.queued.append(self.lab.mocap())
            self.lab.imu()
            self.lab.status()
        return now


def timer_triggered(cfg: SystemConfig) -> SystemConfig:
    return dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, trigger="timer"))


def make_flight(cfg: SystemConfig | None = None, world_inputs: bool = True, status=None):
    """A flight on the fixed-rate loop (loop.trigger: timer), released by the fake world's FakeLoop."""
    cfg = timer_triggered(cfg or SystemConfig())
    clock, link, log, mocap = FakeClock(), FakeLink(), FakeLog(), FakeMocap()
    world = World(clock, link, mocap)
    world.inputs = world_inputs
    FakeLoop.made.clear()

    def factory(rate_hz, tick, **kw):
        return FakeLoop(rate_hz, tick, world=world, **kw)

    plan = FlightPlan(ControllerKind.FBL_CBF, TrajectoryKind.LINE, 20.0, RATE)
    flight = Flight(cfg, plan, mocap=mocap, seats=[Seat(cfg, link, log)], status=status, clock=clock, loop_factory=factory)
    return flight, clock, link, log, mocap, world


def short_line(cfg: SystemConfig) -> SystemConfig:
    line = dataclasses.replace(cfg.trajectories.line, settle_s=0.5)
    return dataclasses.replace(cfg, trajectories=dataclasses.replace(cfg.trajectories, line=line))


def test_a_whole_flight_lands_and_leaves_its_records():
    shown: list[Telemetry] = []
    flight, _clock, link, log, mocap, _ = make_flight(short_line(SystemConfig()), status=shown.append)
    outcome = asyncio.run(flight.run())
    assert outcome.final_state == SafetyState.DISARMED and outcome.flown
    assert outcome.reason == "landed (commands ramped to zero)"
    assert mocap.started and mocap.stopped and mocap.polls > 100
    assert [c.armed for c in link.commands[-5:]] == [False] * 5  # the tail of disarmed zeros
    deadline = log.of(DeadlineRecord)
    assert [b.id for b in outcome.blimps] == ["01"]  # a blimp is a fleet of one
    assert len(deadline) == 1 and deadline[0].summary["ticks"] == outcome.blimps[0].deadline.ticks > 100
    assert outcome.closest is None  # nobody to come close to
    telemetry = [Telemetry.from_wire(p) for p in link.telemetry]
    assert len(telemetry) > 10 and [t.seq for t in telemetry] == sorted({t.seq for t in telemetry})
    assert {t.safety.state for t in telemetry} >= {SafetyState.ARMED, SafetyState.FLYING}
    assert shown and all(isinstance(t, Telemetry) for t in shown)  # once a second, typed
    flying = [t for t in telemetry if t.safety.state == SafetyState.FLYING]
    assert flying[-1].state is not None and flying[-1].flight_plan.trajectory == "line"


def test_a_flight_that_never_arms_gives_up_after_the_arm_timeout():
    cfg = dataclasses.replace(SystemConfig(), safety=dataclasses.replace(SystemConfig().safety, arm_timeout_s=2.0))
    flight, clock, _link, log, _, _ = make_flight(cfg, world_inputs=False)
    start = clock()
    outcome = asyncio.run(flight.run())
    assert not outcome.flown and outcome.final_state == SafetyState.DISARMED
    assert outcome.reason.startswith("gave up: cannot arm: no fresh mocap after 2 s")
    assert clock() - start == pytest.approx(2.0, abs=0.05)
    assert [e.kind for e in log.of(EventRecord)][-1] == EventKind.ARM_TIMEOUT


def test_interrupt_aborts_and_ends_the_flight():
    flight, _clock, link, _log, _, _world = make_flight()

    async def main():
        task = asyncio.create_task(flight.run())
        while not flight.pilots[0].flown:  # noqa: ASYNC110 -- a flag of the code under test, which has no event for it
            await asyncio.sleep(0)
        flight.interrupt("operator interrupt (Ctrl-C)")
        return await task

    outcome = asyncio.run(main())
    assert outcome.final_state == SafetyState.ABORTED and outcome.reason == "operator interrupt (Ctrl-C)"
    assert not link.commands[-1].armed


def test_sigusr1_estop_reaches_the_bridge_directly():
    flight, _clock, link, *_ = make_flight()
    flight.estop_signal()
    assert link.estops_sent == 1 and flight.pilots[0].supervisor.estop_latched


def synced_samples(flight, world, camera_hz: float, n: int, latency_s: float = 0.0055) -> float:
    """Feed n samples of a camera at camera_hz (latency latency_s) through the flight's callback; last exposure."""
    period = 1.0 / camera_hz
    for _ in range(n):
        world.clock.advance(period)
        flight._on_mocap(world.lab.mocap(latency_s))
    return world.clock() - latency_s


def tick_on_a_loop(flight, release: float) -> None:
    """One tick, run as the loop runs it: on an event loop (telemetry is scheduled after it with call_soon)."""

    async def main():
        flight._tick(release, 0, 0)

    asyncio.run(main())


def test_phase_lock_places_releases_just_after_the_frames_arrive():
    cfg = SystemConfig()
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, sync="mocap", sync_margin_s=0.0005))
    flight, clock, _link, log, _mocap, world = make_flight(cfg)
    flight.plan = dataclasses.replace(flight.plan, rate_hz=100.0)
    assert flight.sync_state == SyncState.WAITING
    last_exposure = synced_samples(flight, world, 100.0, 70)
    tick_on_a_loop(flight, clock())
    assert flight.sync_state == SyncState.LOCKED and len(FakeLoop.made) == 2
    anchor = FakeLoop.made[-1].anchor
    base = last_exposure + 0.0055 + 0.0005  # exposure + the latency (p99 of a constant) + the margin
    phase = (anchor - base) / 0.01
    assert abs(phase - round(phase)) < 1e-6 and anchor > clock()
    sync = [e for e in log.of(EventRecord) if e.kind == EventKind.SYNC]
    assert "phase-locked to the camera" in sync[-1].reason


def test_phase_lock_refuses_rates_that_do_not_divide():
    cfg = SystemConfig()
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, sync="mocap"))
    flight, clock, _link, log, _mocap, world = make_flight(cfg)
    flight.plan = dataclasses.replace(flight.plan, rate_hz=100.0)
    synced_samples(flight, world, 120.0, 70)
    tick_on_a_loop(flight, clock())
    assert flight.sync_state == SyncState.IMPOSSIBLE and len(FakeLoop.made) == 1
    sync = [e for e in log.of(EventRecord) if e.kind == EventKind.SYNC]
    assert "not commensurate" in sync[-1].reason


# ---------------------------------------------------------------------------------------------- frame-triggered
class FrameWorld:
    """A camera at `camera_hz` on the fake clock: each frame queues IMU and status, delivers the sample through the
    flight's source callback and ends the frame (what NatNetClient does), which releases the tick."""

    def __init__(self, flight, clock, link, camera_hz: float) -> None:
        self.flight, self.clock = flight, clock
        self.lab = FakeLab(clock, link)
        self.period = 1.0 / camera_hz
        self.frame = 0
        self.frames_on = True

    def step(self, coalesced: int = 0) -> None:
        now = self.clock.advance(self.period * (1 + coalesced))
        self.frame += 1 + coalesced
        self.lab.imu()
        self.lab.status()
        if self.frames_on:
            sample = self.lab.mocap()
            sample = dataclasses.replace(sample, frame_number=self.frame)
            self.flight._on_mocap(sample)
            self.flight.mocap.on_frame_end(self.frame, now, coalesced)


def make_frame_flight(cfg: SystemConfig, camera_hz: float, controller: ControllerKind = ControllerKind.LQR):
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, trigger="frame", timer="asyncio",
                                                            watchdog_intervals=100.0))
    clock, link, log, mocap = FakeClock(), FakeLink(), FakeLog(), FakeMocap()
    plan = FlightPlan(controller, TrajectoryKind.LINE, 20.0, 100.0)
    flight = Flight(cfg, plan, mocap=mocap, seats=[Seat(cfg, link, log)], clock=clock)
    return flight, clock, link, log, FrameWorld(flight, clock, link, camera_hz)


def run_frames(flight, world, until, limit: int = 20000) -> object:
    async def main():
        task = asyncio.create_task(flight.run())
        await asyncio.sleep(0)
        for _ in range(limit):
            if flight.done.is_set() or until():
                break
            world.step()
            await asyncio.sleep(0)
        return await task if flight.done.is_set() else None

    return asyncio.run(main())


def test_frames_release_the_ticks_which_follow_the_cameras_rate_and_land():
    flight, _clock, _link, log, world = make_frame_flight(short_line(SystemConfig()), camera_hz=120.0)
    outcome = run_frames(flight, world, until=lambda: False)
    assert outcome is not None and outcome.flown and outcome.final_state == SafetyState.DISARMED
    sync = [e.reason for e in log.of(EventRecord) if e.kind == EventKind.SYNC]
    assert sync and "camera 120.00 Hz" in sync[0] and "120.00 Hz;" in sync[0]
    assert flight.pilots[0].plan.rate_hz == pytest.approx(120.0) and flight.pilots[0].controller.rate_hz == pytest.approx(120.0)
    ticks = log.of(TickRecord)
    # one tick per frame, at the frame: release = the frame's arrival, the command out at once (fake clock)
    assert abs(len(ticks) - world.frame) <= 1
    assert all(abs(t.t_release - t.mocap_arrival) < 1e-6 for t in ticks if t.mocap_arrival is not None and t.valid)
    releases, blimp = flight.schedule.monitor, flight.pilots[0].monitor
    assert releases.deadline_misses == 0 and releases.watchdog_releases == 0 and blimp.deadline_misses == 0
    assert releases.summary().trigger == blimp.summary().trigger == "frame"
    assert flight.sync_state == SyncState.FRAMED


def test_the_cameras_rate_retimes_the_runtime_assurance_and_keeps_a_rate_free_controller():
    """fbl-cbf ignores the rate (RATE_FREE): the flight keeps the controller it built for 100 Hz when the camera
    turns out to run at 120 Hz (rebuilding it cost 21.5 ms: two releases swallowed before arming), while the runtime
    assurance's one-tick prediction follows the camera; the flight lands."""
    flight, _clock, _link, _log, world = make_frame_flight(short_line(SystemConfig()), 120.0, ControllerKind.FBL_CBF)
    pilot = flight.pilots[0]
    built, rta = pilot.controller, pilot.rta
    assert rta is not None and rta.dt == pytest.approx(1 / 100)
    outcome = run_frames(flight, world, until=lambda: False)
    assert outcome is not None and outcome.flown and outcome.final_state == SafetyState.DISARMED
    assert pilot.plan.rate_hz == pytest.approx(120.0) and pilot.controller is built
    assert pilot.rta is rta and rta.dt == pytest.approx(1 / 120)
    assert rta.lead_s == pytest.approx(1 / 120 + SystemConfig().rta.actuator_lag_s)


def test_frame_divisor_ticks_on_every_nth_frame():
    cfg = SystemConfig()
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, frame_divisor=3))
    flight, _clock, _link, log, world = make_frame_flight(cfg, camera_hz=360.0)
    run_frames(flight, world, until=lambda: world.frame >= 600)
    ticks = log.of(TickRecord)
    assert 190 <= len(ticks) <= 201
    assert flight.pilots[0].plan.rate_hz == pytest.approx(120.0)


def test_coalesced_frames_are_missed_releases_and_lost_frames_are_counted_apart():
    flight, _clock, _link, _log, world = make_frame_flight(SystemConfig(), camera_hz=100.0)

    async def main():
        task = asyncio.create_task(flight.run())
        await asyncio.sleep(0)
        for i in range(300):
            world.step(coalesced=2 if i == 150 else 0)
            await asyncio.sleep(0)
        world.frame += 5  # five frames never arrive
        world.step()
        flight.interrupt("test over")
        return await task

    asyncio.run(main())
    assert flight.schedule.monitor.missed_releases == flight.pilots[0].monitor.missed_releases == 2
    assert flight.schedule.monitor.dropped_frames == 5
    summary = flight.pilots[0].log.of(DeadlineRecord)[0].summary  # the blimp's record carries the schedule's counts
    assert summary["dropped_frames"] == 5 and summary["missed_releases"] == 2


def test_when_frames_stop_the_watchdog_ticks_and_the_supervisor_aborts_on_stale_mocap():
    cfg = SystemConfig()
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, trigger="frame", timer="asyncio", watchdog_intervals=2.0))
    clock, link, log, mocap = FakeClock(), FakeLink(), FakeLog(), FakeMocap()
    # The watchdog waits on asyncio's real clock here, so the fake clock follows the real one.
    import time as _time

    base = _time.monotonic() - clock.now

    def real() -> float:
        return _time.monotonic() - base

    clock_fn = real
    flight = Flight(cfg, FlightPlan(ControllerKind.FBL_CBF, TrajectoryKind.LINE, 1.0, 100.0), mocap=mocap,
                    seats=[Seat(cfg, link, log)], clock=clock_fn)
    lab = FakeLab(type("C", (), {"__call__": lambda self: clock_fn()})(), link)

    async def main():
        task = asyncio.create_task(flight.run())
        frame = 0
        while not flight.pilots[0].flown and not flight.done.is_set():  # an early abort ends it too (asserted below)
            frame += 1
            await asyncio.sleep(0.01)
            lab.imu()
            lab.status()
            sample = dataclasses.replace(lab.mocap(), frame_number=frame)
            flight._on_mocap(sample)
            flight.mocap.on_frame_end(frame, sample.t_arrival, 0)
        while not flight.done.is_set():  # the camera stops; the bridge keeps talking
            await asyncio.sleep(0.01)
            lab.imu()
            lab.status()
        return await task

    outcome = asyncio.run(asyncio.wait_for(main(), 20.0))
    assert flight.pilots[0].flown, outcome.reason
    assert outcome.final_state == SafetyState.ABORTED and "mocap stale" in outcome.reason
    assert flight.schedule.monitor.watchdog_releases >= 5


# ---------------------------------------------------------------------------------------------- a fleet
class FleetWorld:
    """A camera at `camera_hz` seeing N hovering blimps in every frame (each its own lab, link and log)."""

    def __init__(self, flight, clock, links, positions, camera_hz: float = 100.0) -> None:
        self.flight, self.clock = flight, clock
        self.labs = [FakeLab(clock, link, position=p) for link, p in zip(links, positions)]
        self.period = 1.0 / camera_hz
        self.frame = 0
        self.visible = [True] * len(self.labs)
        self.bridges = [True] * len(self.labs)

    def step(self) -> None:
        now = self.clock.advance(self.period)
        self.frame += 1
        for i, lab in enumerate(self.labs):
            if self.bridges[i]:
                lab.imu()
                lab.status()
            if self.visible[i]:
                sample = dataclasses.replace(lab.mocap(), frame_number=self.frame, body=i, rigid_body_id=i + 1)
                self.flight._on_mocap(sample)
        self.flight.mocap.on_frame_end(self.frame, now, 0)


def make_fleet_flight(n: int = 3, cfg: SystemConfig | None = None, spacing: float = 1.5, remote=None):
    from groundstation.fleet import fleet_members, member_config

    cfg = short_line(cfg or SystemConfig())
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, trigger="frame", timer="asyncio",
                                                            watchdog_intervals=100.0))
    members = fleet_members(cfg, n)
    clock = FakeClock()
    links = [FakeLink(keys=blimp_keys(cfg.link, m.id)) for m in members]
    logs = [FakeLog(path=Path(f"fleet-{m.id}.mcap")) for m in members]
    seats = [Seat(member_config(cfg, m), link, log) for m, link, log in zip(members, links, logs)]
    positions = [(m.slot[0], m.slot[1] * spacing / cfg.fleet.spacing_m, -1.0) for m in members]
    plan = FlightPlan(ControllerKind.FBL_CBF, TrajectoryKind.LINE, 20.0, 100.0)
    flight = Flight(cfg, plan, mocap=FakeMocap(), seats=seats, clock=clock, remote=remote)
    return flight, clock, links, logs, FleetWorld(flight, clock, links, positions)


def test_a_fleet_of_three_arms_together_flies_and_lands_each_with_its_own_records():
    flight, _clock, links, logs, world = make_fleet_flight(3, SystemConfig())
    outcome = run_frames(flight, world, until=lambda: False)
    assert outcome is not None and outcome.final_state == SafetyState.DISARMED and outcome.flown
    assert [b.id for b in outcome.blimps] == ["01", "02", "03"]
    assert all(b.flown and b.final_state == SafetyState.DISARMED for b in outcome.blimps)
    assert [b.log_path for b in outcome.blimps] == ["fleet-01.mcap", "fleet-02.mcap", "fleet-03.mcap"]
    armed_at = []
    for link, log in zip(links, logs):
        ticks = log.of(TickRecord)
        assert len(ticks) > 100 and all(t.controller == "fbl-cbf" for t in ticks)
        assert any(c.armed and any(c.u) for c in link.commands)  # its own commands, on its own link
        armed_at.append(next(t.k for t in ticks if t.safety == SafetyState.ARMED))
        summary = log.of(DeadlineRecord)[0].summary
        assert summary["ticks"] == len(ticks) and summary["trigger"] == "frame"
    assert len(set(armed_at)) == 1  # the same tick: the fleet arms together
    # the slots are 1.5 m apart and the line moves every blimp alike: the closest approach stays near 1.5 m
    assert outcome.closest is not None and outcome.closest.distance_m == pytest.approx(1.5, abs=0.1)
    assert len(set(outcome.closest.ids)) == 2 and math.isfinite(outcome.closest.t)  # flight time (the hold: < 0)


def test_a_fleet_waits_to_arm_until_every_blimp_could():
    flight, _clock, _links, logs, world = make_fleet_flight(2, SystemConfig())
    world.visible[1] = False  # blimp 02 is not seen yet
    disarmed_while_hidden: list[bool] = []

    def reveal_later() -> bool:
        if world.frame == 150:
            disarmed_while_hidden.append(all(t.safety == SafetyState.DISARMED for t in logs[0].of(TickRecord)))
            world.visible[1] = True
        return world.frame >= 300

    run_frames(flight, world, until=reveal_later)
    assert disarmed_while_hidden == [True]  # blimp 01 could have armed, but waited for 02
    first_armed = [next(t.k for t in log.of(TickRecord) if t.safety == SafetyState.ARMED) for log in logs]
    assert first_armed[0] == first_armed[1] >= 150  # together, at the first tick 02 is seen


def bridge_lost_once_flown(flight, links, world, i: int):
    """A `run_frames` stop condition that never stops: it takes blimp i's bridge away once that blimp flies."""

    def lose_bridge() -> bool:
        if flight.pilots[i].flown and world.bridges[i]:
            world.bridges[i] = False
            links[i].bridge_alive = False
        return False

    return lose_bridge


def test_one_blimps_lost_bridge_aborts_that_blimp_only_and_the_others_land():
    flight, _clock, links, _logs, world = make_fleet_flight(3, SystemConfig())
    outcome = run_frames(flight, world, until=bridge_lost_once_flown(flight, links, world, 1))
    states = {b.id: b.final_state for b in outcome.blimps}
    assert states == {"01": SafetyState.DISARMED, "02": SafetyState.ABORTED, "03": SafetyState.DISARMED}
    assert "bridge lost" in outcome.blimps[1].reason
    assert outcome.final_state == SafetyState.ABORTED  # the fleet's: one aborted
    assert outcome.blimps[0].flown and outcome.blimps[2].flown


def test_fleet_on_abort_fleet_aborts_every_blimp():
    cfg = SystemConfig()
    cfg = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, on_abort="fleet"))
    flight, _clock, links, _logs, world = make_fleet_flight(3, cfg)
    outcome = run_frames(flight, world, until=bridge_lost_once_flown(flight, links, world, 1))
    assert [b.final_state for b in outcome.blimps] == [SafetyState.ABORTED] * 3
    assert "fleet.on_abort: fleet: blimp 02 aborted" in outcome.blimps[0].reason


def test_a_separation_breach_aborts_both_blimps_and_says_why():
    flight, _clock, _links, logs, world = make_fleet_flight(3, SystemConfig())

    def close_in():
        if flight.pilots[0].flown and world.labs[1].position[1] > world.labs[0].position[1] + 0.5:
            p0 = world.labs[0].position
            world.labs[1].position = (p0[0], p0[1] + 0.4, p0[2])  # 0.4 m < fleet.breach_m 0.55
        return False

    outcome = run_frames(flight, world, until=close_in)
    states = [b.final_state for b in outcome.blimps]
    assert states == [SafetyState.ABORTED, SafetyState.ABORTED, SafetyState.DISARMED]
    for log, other in ((logs[0], "02"), (logs[1], "01")):
        events = [e.reason for e in log.of(EventRecord) if e.kind == EventKind.SEPARATION]
        assert events and events[0].startswith("separation breach: 0.4") and f"from blimp {other}" in events[0]
    assert "separation breach" in outcome.blimps[0].reason
    assert outcome.closest is not None and outcome.closest.distance_m < 0.55


def with_batch_from(cfg: SystemConfig, batch_from: int) -> SystemConfig:
    return dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, batch_from=batch_from))


def test_a_fleet_ticked_as_one_batch_commands_what_it_commands_in_turn():
    """The same fleet flight, ticked as one batch (fleet.batch_from 2) and blimp by blimp (0): the same commands
    (to the QP's tolerance, tests/unit/test_fleet_batch.py), armed alike, to the landing."""
    commands = []
    for batch_from in (2, 0):
        flight, _clock, links, _logs, world = make_fleet_flight(3, with_batch_from(SystemConfig(), batch_from))
        assert (flight.batch is not None) == (batch_from == 2)
        outcome = run_frames(flight, world, until=lambda: False)
        assert outcome is not None and all(b.flown and b.final_state == SafetyState.DISARMED for b in outcome.blimps)
        commands.append([[(c.armed, c.u) for c in link.commands] for link in links])
    batched, in_turn = commands
    for one, other in zip(batched, in_turn):
        assert len(one) == len(other) and sum(any(u) for _, u in one) > 100
        for (armed_b, u_b), (armed_t, u_t) in zip(one, other):
            assert armed_b == armed_t
            assert u_b == pytest.approx(u_t, abs=1e-5)


def test_a_fleet_batch_checks_every_blimps_runtime_assurance_at_once(monkeypatch):
    """Every tick of a batch flight with a command to check takes its runtime assurance's check from the fleet's
    FleetRtaCheck (groundstation.control.fleet_rta): no blimp's `decide` checks its own, also after the retime to
    the camera's rate (the monitors rebuilt); the flight lands as it does in turn (the test above)."""
    from groundstation.control.fleet_rta import FleetRtaCheck
    from groundstation.control.rta import RuntimeAssurance

    own, batched = [], []
    check, batch = RuntimeAssurance.check, FleetRtaCheck._batch
    monkeypatch.setattr(RuntimeAssurance, "check", lambda self, *a: own.append(1) or check(self, *a))
    monkeypatch.setattr(FleetRtaCheck, "_batch", lambda self, rtas, *a: batched.append(len(rtas)) or batch(self, rtas, *a))
    flight, _clock, _links, _logs, world = make_fleet_flight(3, SystemConfig())
    world.period = 1.0 / 120.0  # the camera's rate: the pilots' monitors are rebuilt for it before the flight
    assert flight.rta_check is not None
    outcome = run_frames(flight, world, until=lambda: False)
    assert all(b.flown and b.final_state == SafetyState.DISARMED for b in outcome.blimps)
    assert all(p.rta is not None and p.rta.dt == pytest.approx(1 / 120) and p.rta.counters.ticks > 100
               for p in flight.pilots)
    assert len(batched) > 100 and set(batched) == {3} and not own


def test_a_blimp_whose_step_fails_in_the_batch_is_aborted_alone():
    """Blimp 02's QP raises once it flies (inside the batch): 02 aborts with why, 01 and 03 fly on and land."""
    flight, _clock, _links, _logs, world = make_fleet_flight(3, SystemConfig())
    assert flight.batch is not None
    broken = flight.pilots[1]
    solve_active = broken.controller.filter.solve_active

    def fails_once_flown(*args, **kwargs):
        if broken.flown:
            raise RuntimeError("QP exploded")
        return solve_active(*args, **kwargs)

    broken.controller.filter.solve_active = fails_once_flown
    outcome = run_frames(flight, world, until=lambda: False)
    states = {b.id: b.final_state for b in outcome.blimps}
    assert states == {"01": SafetyState.DISARMED, "02": SafetyState.ABORTED, "03": SafetyState.DISARMED}
    assert "QP exploded" in outcome.blimps[1].reason
    assert outcome.blimps[0].flown and outcome.blimps[2].flown


class FakeRemote:
    """Another station's blimp 09 (groundstation.flight.interfaces.RemoteNeighbours), far from this fleet, which
    turns lost once."""

    remote: ClassVar[list[str]] = ["09"]

    def __init__(self) -> None:
        self.on_change = None
        self.observed = 0
        self.serviced: list[list[str]] = []

    def observe(self, sample) -> None:
        self.observed += 1

    def neighbours(self) -> list:
        from groundstation.control.separation import Neighbour

        if self.on_change is not None and self.observed == 50:
            self.on_change("neighbour 09 lost: a test")
        return [Neighbour("09", (20.0, 0.0, -1.0), (0.0, 0.0, 0.0), margin_m=0.5, share=1.0)]

    def service(self, now: float, states) -> None:
        self.serviced.append([s[0] for s in states])


def test_another_stations_blimps_are_every_barriers_neighbours_and_ours_are_handed_out_after_each_tick():
    remote = FakeRemote()
    flight, _clock, _links, logs, world = make_fleet_flight(2, SystemConfig(), remote=remote)
    outcome = run_frames(flight, world, until=lambda: False)
    assert outcome is not None and all(b.flown and b.final_state == SafetyState.DISARMED for b in outcome.blimps)
    assert remote.observed > 100  # every accepted sample (Motive's clock)
    for pilot, other in zip(flight.pilots, ("02", "01")):
        assert sorted(pilot.controller.separation.ids) == sorted([other, "09"])  # a row for it (capacity 2)
    assert len(remote.serviced) > 100 and remote.serviced[-1] == ["01", "02"]  # this station's blimps, each tick
    for log in logs:
        assert [e.reason for e in log.of(EventRecord) if e.kind == EventKind.SEPARATION] == ["neighbour 09 lost: a test"]


def test_a_fleets_preparation_stops_before_the_frame_it_prepares_for():
    """Each blimp's preparation takes 0.4 ms here; with the 1.5 ms lead three fit before the frame, the fourth would
    still run when it arrives (and delay its tick): it and the rest are left unprepared this time."""
    flight, clock, *_ = make_fleet_flight(8)
    prepared = []

    def slow_prepare(pilot):
        def prepare(t_next: float) -> None:
            assert t_next == pytest.approx(start + flight.config.loop.prepare_lead_s)
            prepared.append(pilot.id)
            clock.advance(0.0004)
        return prepare

    for pilot in flight.pilots:
        pilot.prepare = slow_prepare(pilot)
    start = clock()
    flight._prepare()
    assert prepared == ["01", "02", "03"]
    assert clock() - start <= flight.config.loop.prepare_lead_s


def test_a_big_fleets_telemetry_is_capped_all_blimps_together_each_blimp_once_an_interval():
    small, *_ = make_fleet_flight(3)
    assert small.telemetry_rate_hz() == SystemConfig().telemetry.rate_hz  # 3 x 20 Hz: under the fleet's 200
    big, *_ = make_fleet_flight(16)
    assert big.telemetry_rate_hz() == pytest.approx(200.0 / 16)  # 12.5 Hz each
    assert big._telemetry_every == 8  # ticks at 100 Hz
    turns = [i for k in range(big._telemetry_every) for i in big._telemetry_turn.get(k, [])]
    assert sorted(turns) == list(range(16))  # every blimp once an interval, two a tick
    assert max(len(v) for v in big._telemetry_turn.values()) == 2
