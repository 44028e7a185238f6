"""The runtime assurance in real flights against the emulator (`fly --emulator`, real processes): the breakout
reference is stopped before the wall by the monitor alone (the room rows off), and flies through it without the
monitor; a controller that fails mid-flight hands over to the backup on the tick it fails, and a 150 ms mocap freeze
on the tick the gap reaches rta.mocap_gap_s, the flight going on (docs/safety.md)."""

from __future__ import annotations

import itertools

import pytest
from flight_harness import fly, short_line

from groundstation.config import SystemConfig
from groundstation.control.room import room_margins
from groundstation.records import CbfStatus, EventKind, MocapRecord, RtaMode, SafetyState, TruthRecord

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

ROOM = SystemConfig().room
BREAKOUT = ["--trajectory", "breakout", "--rate", "100"]


def breakout_overlay(rta: bool) -> dict:
    """At 0.3 m/s from 1.4 m before the x_max wall's barrier to 1 m past it (8 s), the room rows off: the monitor
    and its backup alone keep the blimp inside."""
    return {"room": {"barriers": False}, "rta": {"enabled": rta}, "emulator": {"start_ned": [1.2, 0.0, -1.0]},
            "trajectories": {"breakout": {"settle_s": 1.0, "distance_m": 2.4}}}


def closest_approach(run) -> float:
    """The blimp's surface nearest any wall over the flight, from the emulator's true states."""
    truth = run.records(TruthRecord)
    assert len(truth) > 300, len(truth)
    return min(min(room_margins(ROOM, r.state[6:9]).values()) for r in truth)


def test_breakout_with_the_runtime_assurance_stops_before_the_wall_and_lands(tmp_path):
    run = fly(tmp_path, *BREAKOUT, overlay=breakout_overlay(True))
    assert run.returncode == 0, run.stdout[-3000:]
    assert closest_approach(run) >= 0.0
    rta = [e.reason for e in run.events() if e.kind == EventKind.RTA]
    assert any(r.startswith("backup: predicted breach") for r in rta), rta
    assert not [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    assert run.transitions()[-1].reason == "landed (commands ramped to zero)"
    flying = [t for t in run.ticks() if t.safety == SafetyState.FLYING]
    assert all(t.rta_mode is not None for t in flying)
    assert sum(t.rta_mode == RtaMode.BACKUP for t in flying) > 50  # on the backup for more than half a second


def test_breakout_without_it_leaves_the_room(tmp_path):
    run = fly(tmp_path, *BREAKOUT, overlay=breakout_overlay(False))
    aborted = [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    assert closest_approach(run) < 0.0 or aborted, run.stdout[-3000:]
    assert all(t.rta_mode is None for t in run.ticks())


def test_a_controller_failing_mid_flight_hands_over_on_its_tick_and_the_flight_lands(tmp_path):
    fault = {"kind": "controller_fail", "start_s": 1.0, "duration_s": 0.5}  # from the trajectory's start
    overlay = {**short_line(), "emulator": {"faults": [fault]}}
    run = fly(tmp_path, "--trajectory", "line", "--speed", "4", "--rate", "100", overlay=overlay)
    assert run.returncode == 0, run.stdout[-3000:]
    ticks = [t for t in run.ticks() if t.safety == SafetyState.FLYING]
    failed = [i for i, t in enumerate(ticks) if t.cbf_status == CbfStatus.CONTROLLER_ERROR]
    assert failed, "the fault never hit"
    first = failed[0]
    assert ticks[first - 1].rta_mode == RtaMode.NOMINAL and ticks[first].rta_mode == RtaMode.BACKUP  # the same tick
    assert all(ticks[i].rta_mode == RtaMode.BACKUP for i in failed)
    assert ticks[first].t_flight is not None and 1.0 <= ticks[first].t_flight < 1.05
    # Back on the nominal after the fault and the hysteresis (rta.recover_s, 1 s): the first nominal tick after the
    # last failed one. Not "the flight's last tick is nominal": the whole line at x4 ends with the blimp's surface
    # 0.6 m from the x_max wall, and near there the monitor's backup prediction from 0.2 m/s comes within its model
    # margin (4 of 4 runs: "predicted breach: 0.08 m", ~9.8 s in), its recovery then ending after the last tick on a
    # busy machine (a fresh-clone run of 881126e). This flight's first metre stays clear of that, but what is tested
    # is the hand-back, not where the flight ends.
    recovered = next(i for i in range(failed[-1], len(ticks)) if ticks[i].rta_mode == RtaMode.NOMINAL)
    held = ticks[recovered].t_flight - ticks[failed[-1]].t_flight
    assert 0.95 <= held < 3.0, held
    rta = [e.reason for e in run.events() if e.kind == EventKind.RTA]
    assert rta[0] == "backup: fault: controller failure: injected controller failure", rta
    assert rta[1] == "nominal: margins recovered for 1 s", rta
    assert not [e for e in run.transitions() if e.state == SafetyState.ABORTED]


def test_a_150_ms_mocap_freeze_coasts_on_the_backup_and_the_flight_goes_on(tmp_path):
    freeze = {"kind": "freeze", "start_s": 1.5, "duration_s": 0.15}  # from the flight's start
    overlay = {**short_line(), "emulator": {"faults": [freeze]}}
    run = fly(tmp_path, "--trajectory", "line", "--speed", "4", "--rate", "100", overlay=overlay)
    assert run.returncode == 0, run.stdout[-3000:]
    rta = [e.reason for e in run.events() if e.kind == EventKind.RTA]
    assert any(r.startswith("backup: fault: mocap gap of") for r in rta), rta
    flying = [t for t in run.ticks() if t.safety == SafetyState.FLYING]
    gap = [t for t in flying if t.mocap_age_s is not None and t.mocap_age_s >= 0.05]
    off_backup = [(t.t_flight, t.mocap_age_s, t.rta_mode) for t in gap if t.rta_mode != RtaMode.BACKUP]
    assert gap and not off_backup, (off_backup, rta)  # every tick of the gap on the backup
    assert flying[-1].rta_mode == RtaMode.NOMINAL, (flying[-1].t_flight, rta)
    assert not [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    # The freeze came once, 1.5 s into the flight: fly's emulator counts its faults from the flight's start only
    # (counted from its own start too until 2026-12-24, it froze in the hold as well, 1.0-1.3 s before the flight).
    t_flying = next(e.t for e in run.transitions() if e.state == SafetyState.FLYING)
    samples = run.records(MocapRecord)
    frozen = [(round(b.t_arrival - t_flying, 2), b.frame_number - a.frame_number) for a, b in itertools.pairwise(samples)
              if b.frame_number - a.frame_number > 10]  # 0.15 s: 18 frames of 120 Hz not streamed anew
    assert len(frozen) == 1 and 1.5 < frozen[0][0] < 1.8, frozen
