"""The safety supervisor as pure logic: arming preconditions, every abort condition, latches, landing."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from groundstation import safety as S
from groundstation.config import SafetySettings

SETTINGS = SafetySettings()
HOVER = np.zeros(12)
HOVER[8] = -1.0  # 1 m above the floor (NED), inside the default geofence


def fresh(t: float = 10.0, **changes) -> S.Health:
    """A tick where everything is fresh; `changes` spoil one input."""
    base = S.Health(t=t, mocap_age_s=0.005, untracked_s=0.0, imu_age_s=0.01, bridge_alive=True,
                    bridge_status_age_s=0.1, state=HOVER.copy(), missed_streak=0)
    return dataclasses.replace(base, **changes)


def flying(settings: SafetySettings = SETTINGS) -> S.SafetySupervisor:
    sup = S.SafetySupervisor(settings)
    assert sup.arm(1.0, fresh(1.0)) is not None
    assert sup.start_flying(2.0) is not None
    return sup


def state_with(**values) -> np.ndarray:
    x = HOVER.copy()
    index = {"x": 6, "y": 7, "z": 8, "roll": 9, "pitch": 10}
    for key, v in values.items():
        x[index[key]] = v
    return x


SPOILED = [  # (spoiled input, words the reason must contain)
    ({"mocap_age_s": 0.25}, "mocap stale"),
    ({"mocap_age_s": math.inf}, "mocap stale"),
    ({"untracked_s": 1.5}, "tracking lost"),
    ({"imu_age_s": 2.0}, "IMU stale"),
    ({"bridge_alive": False}, "liveliness"),
    ({"bridge_status_age_s": 0.8}, "no status"),
    ({"missed_streak": 10}, "10 missed deadlines"),
    ({"state": state_with(z=-3.5)}, "geofence (z"),
    ({"state": state_with(x=3.2)}, "geofence (x"),
    ({"state": state_with(z=0.0)}, "geofence (z"),  # on the floor: below max_ned z = -0.1
    ({"state": state_with(roll=math.radians(30))}, "roll 30.0 deg"),
    ({"state": state_with(pitch=math.radians(-26))}, "pitch -26.0 deg"),
    ({"state": state_with(x=math.nan)}, "non-finite state"),
]


def test_arms_only_when_everything_is_fresh():
    sup = S.SafetySupervisor(SETTINGS)
    for change, words in [({"mocap_age_s": 0.3}, "no fresh mocap"), ({"untracked_s": 0.1}, "not tracked"),
                          ({"imu_age_s": math.inf}, "no fresh IMU"), ({"bridge_alive": False}, "bridge not alive"),
                          ({"state": None}, "no state estimate"), ({"state": state_with(z=0.0)}, "geofence")]:
        assert sup.arm(1.0, fresh(1.0, **change)) is None
        assert sup.state == S.DISARMED and words in sup.reason, (change, sup.reason)
        assert not sup.fans_may_run and sup.command_scale(1.0) == 0.0
    event = sup.arm(1.0, fresh(1.0))
    assert event is not None and sup.state == S.ARMED and sup.fans_may_run


def test_imu_check_can_be_disabled():
    sup = S.SafetySupervisor(dataclasses.replace(SETTINGS, imu_stale_s=None))
    assert sup.arm(1.0, fresh(1.0, imu_age_s=math.inf)) is not None
    assert sup.check(fresh(2.0, imu_age_s=math.inf)) is None


@pytest.mark.parametrize("change, words", SPOILED)
def test_each_condition_aborts_a_flight_with_its_reason(change, words):
    sup = flying()
    assert sup.check(fresh(3.0)) is None  # all fresh: flies on
    event = sup.check(fresh(3.01, **change))
    assert event is not None and event.state == S.ABORTED and words in event.reason, (change, event)
    assert not sup.fans_may_run and sup.command_scale(3.02) == 0.0
    assert sup.check(fresh(3.02, **change)) is None  # latched: one event, the first reason kept
    assert sup.state == S.ABORTED and words in sup.reason
    assert sup.arm(4.0, fresh(4.0)) is None  # an aborted supervisor cannot arm before a reset


@pytest.mark.parametrize("change, words", SPOILED)
def test_nothing_aborts_while_disarmed(change, words):
    sup = S.SafetySupervisor(SETTINGS)
    assert sup.check(fresh(3.0, **change)) is None and sup.state == S.DISARMED


def test_deadline_streak_threshold_is_the_configured_one():
    sup = flying(dataclasses.replace(SETTINGS, missed_deadline_streak=30))
    assert sup.check(fresh(3.0, missed_streak=29)) is None
    event = sup.check(fresh(3.01, missed_streak=30))
    assert event is not None and "30 missed deadlines" in event.reason


def test_thresholds_are_strict_at_their_edges():
    sup = flying()
    assert sup.check(fresh(3.0, mocap_age_s=0.199, untracked_s=1.0, bridge_status_age_s=0.499, missed_streak=9)) is None
    assert sup.state == S.FLYING


def test_controller_failure_and_non_finite_command_abort():
    sup = flying()
    assert sup.command_ok(3.0, np.zeros(4)) is None
    event = sup.command_ok(3.01, np.array([0.0, math.inf, 0.0, 0.0]))
    assert event is not None and "non-finite command" in event.reason
    sup = flying()
    event = sup.command_ok(3.0, np.zeros(4), failure="B(x) singular")
    assert event is not None and "controller failure: B(x) singular" in event.reason


def test_estop_latches_until_reset_and_arming_then_needs_fresh_inputs():
    sup = flying()
    event = sup.estop(3.0, "dashboard key")
    assert event is not None and sup.state == S.ABORTED and sup.estop_latched and "e-stop (dashboard key)" in event.reason
    sup.estop(3.1, "SIGUSR1")  # a second e-stop while aborted: no new event, both named
    assert len([e for e in sup.events if e.state == S.ABORTED]) == 1 and "SIGUSR1" in sup.reason
    assert sup.disarm(3.2) is None and sup.state == S.ABORTED  # disarm does not clear an abort
    assert sup.reset(4.0) is not None and sup.state == S.DISARMED and not sup.estop_latched
    assert sup.arm(5.0, fresh(5.0, mocap_age_s=1.0)) is None  # preconditions checked again after a reset
    assert sup.arm(5.1, fresh(5.1)) is not None


def test_estop_while_disarmed_blocks_arming_until_reset():
    sup = S.SafetySupervisor(SETTINGS)
    sup.estop(1.0, "zenoh")
    assert sup.state == S.ABORTED
    sup.reset(1.5)
    sup.estop_latched = True  # e.g. an e-stop that arrived after the reset, before arming
    assert sup.arm(2.0, fresh(2.0)) is None and "e-stop latched" in sup.reason


def test_landing_ramps_the_commands_to_zero_then_disarms():
    settings = dataclasses.replace(SETTINGS, landing_ramp_s=2.0)
    sup = flying(settings)
    assert sup.command_scale(5.0) == 1.0
    assert sup.land(10.0) is not None and sup.state == S.LANDING and sup.fans_may_run
    assert sup.command_scale(10.0) == pytest.approx(1.0)
    assert sup.command_scale(11.0) == pytest.approx(0.5)
    assert sup.command_scale(12.5) == 0.0
    assert sup.check(fresh(11.0, bridge_alive=False)) is not None  # landing is still supervised
    sup = flying(settings)
    sup.land(10.0)
    assert sup.landed(12.0) is not None and sup.state == S.DISARMED and not sup.fans_may_run
    assert [e.state for e in sup.events] == [S.ARMED, S.FLYING, S.LANDING, S.DISARMED]


def test_transitions_out_of_order_are_refused():
    sup = S.SafetySupervisor(SETTINGS)
    assert sup.start_flying(1.0) is None and sup.land(1.0) is None and sup.landed(1.0) is None
    assert sup.reset(1.0) is None and sup.disarm(1.0) is None
    assert sup.state == S.DISARMED and sup.events == []
