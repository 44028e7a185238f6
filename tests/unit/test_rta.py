"""Runtime assurance: the room barriers, the brake-and-hold backup, the closed-form rollout, the monitor and the
switch, and the lock-step simulator under adversarial references and injected faults (docs/safety.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.analysis.sim import simulate
from groundstation.config import load_config
from groundstation.control import actuator_envelope
from groundstation.control.backup import BrakeAndHold, hover_eigenvalues
from groundstation.control.faults import SimFault
from groundstation.control.rollout import BackupRollout
from groundstation.control.room import RoomBarrier, room_margins
from groundstation.control.rta import RuntimeAssurance
from groundstation.model import BlimpModel, hover_state
from groundstation.records import RtaMode

CONFIG = load_config()
MODEL = BlimpModel(CONFIG.vehicle)
RATE = 100.0
ATTITUDE_LIMIT_DEG = CONFIG.controller.cbf.theta_limit_deg + 0.5


def worst_states() -> list[np.ndarray]:
    """The envelope's corners: 0.5 m/s in 8 directions, roll and pitch at +-5 deg, climbing and yawing, 2 headings."""
    out = []
    for a in np.linspace(0.0, 2.0 * math.pi, 8, endpoint=False):
        for tilt in (-5.0, 5.0):
            for yaw in (0.0, 2.0):
                x = hover_state((0.0, 0.0, -1.0), yaw)
                x[0], x[1], x[2], x[5] = 0.5 * math.cos(a), 0.5 * math.sin(a), 0.1, 0.05
                x[9], x[10] = math.radians(tilt), math.radians(-tilt)
                out.append(x)
    return out


def nonlinear_backup(x0: np.ndarray, seconds: float, dt: float = 0.01) -> np.ndarray:
    """The saturated backup on the nonlinear model (RK4), states every 0.1 s."""
    backup = BrakeAndHold(CONFIG.rta.backup, actuator_envelope(CONFIG))
    x = list(x0)
    states = [np.array(x)]
    steps_per_sample = round(0.1 / dt)
    for k in range(round(seconds / dt)):
        x = MODEL.rk4_step(x, backup.command(x), dt)
        if (k + 1) % steps_per_sample == 0:
            states.append(np.array(x))
    return np.array(states)


# ------------------------------------------------------------------------------------------------ the backup
def test_backup_is_stable_about_hover():
    ev = hover_eigenvalues(MODEL, CONFIG.rta.backup)
    moving, integrators = ev[:10], ev[10:]
    assert np.all(moving.real < -0.3), moving  # every mode but x, y decays, the slowest (braking) with tau ~3 s
    assert np.all(np.abs(integrators) < 1e-6), integrators  # x and y: integrals of the decaying velocities
    swing = moving[np.abs(moving.imag) > 2.0]
    assert len(swing) == 4 and np.all(-swing.real / np.abs(swing) > 0.4)  # the 0.51 Hz swing, damped (zeta 0.02 open loop)


def test_backup_from_the_worst_states_brakes_holds_and_keeps_attitude():
    envelope = actuator_envelope(CONFIG)
    backup = BrakeAndHold(CONFIG.rta.backup, envelope)
    for x0 in worst_states():
        states = nonlinear_backup(x0, 15.0)
        speed = np.linalg.norm(states[:, :3], axis=1)
        assert speed[-1] < 0.01, speed[-1]
        assert np.degrees(np.abs(states[:, 9:11])).max() <= ATTITUDE_LIMIT_DEG
        assert np.abs(states[:, 8] - x0[8]).max() < 0.15 and abs(states[-1, 8] - x0[8]) < 0.01  # from 0.1 m/s climbing: held
        assert abs(math.remainder(states[-1, 11] - x0[11], math.tau)) < math.radians(1.0)  # heading held
        u = np.array(backup.law(x0, x0[8], x0[11]))
        assert envelope.contains(u), u  # the worst states stay in the linear region: no saturation


def test_closed_form_rollout_matches_the_nonlinear_model_within_the_model_margin():
    rollout = BackupRollout(MODEL, CONFIG.rta.backup, 8.0, 0.1)
    for x0 in worst_states():
        ro = rollout.run(x0, x0[8], x0[11])
        states = nonlinear_backup(x0, 8.0)
        err = np.hypot(states[:, 6] - ro.x[:-1], states[:, 7] - ro.y[:-1]).max()
        assert err < CONFIG.rta.model_margin_m, err
        assert np.abs(states[:, 8] - ro.z[:-1]).max() < CONFIG.rta.model_margin_m
        rest = nonlinear_backup(x0, 30.0)[-1]
        assert math.hypot(rest[6] - ro.x[-1], rest[7] - ro.y[-1]) < CONFIG.rta.model_margin_m


# ------------------------------------------------------------------------------------------------ room rows
def test_room_rows_are_the_margins_and_forbid_pushing_into_a_near_wall():
    room = RoomBarrier(CONFIG.room)
    x = hover_state((2.5, 0.0, -1.0))
    x[0] = 0.3  # towards x_max, 0.1 m from the barrier
    a, b, eta_dot = MODEL.output_dynamics(x)
    rows = {r.name: r for r in room.rows(x[6:9], eta_dot[:3], a[:3], b[:3])}
    margins = room_margins(CONFIG.room, x[6:9])
    assert rows["room_x_max"].h == pytest.approx(margins["x_max"]) == pytest.approx(3.0 - 0.4 - 2.5)
    push = np.array([0.02, 0.0, 0.0, 0.0])
    brake = np.array([-0.05, 0.0, 0.0, 0.0])
    row = rows["room_x_max"]
    assert float(row.lg @ push) < row.rhs <= float(row.lg @ brake)  # pushing on violates, braking hard satisfies


# ------------------------------------------------------------------------------------------------ the switch
def make_rta() -> RuntimeAssurance:
    return RuntimeAssurance(CONFIG, RATE, actuator_envelope(CONFIG), MODEL)


def test_monitor_takes_over_on_the_tick_a_breach_is_predicted_and_recovers_with_hysteresis():
    rta = make_rta()
    coast = np.zeros(4)
    far = hover_state((0.0, 0.0, -1.0))
    far[0] = 0.3
    assert rta.decide(0.0, far, coast).mode == RtaMode.NOMINAL
    near = far.copy()
    near[6] = 2.2  # 0.4 m from the barrier at 0.3 m/s: braking takes ~1 m
    d = rta.decide(0.01, near, coast)
    assert d.mode == RtaMode.BACKUP and d.switched.startswith("predicted breach") and d.u[0] < 0.0
    rest = hover_state((1.0, 0.0, -1.0))
    t = 0.02
    while rta.mode == RtaMode.BACKUP and t < 5.0:
        rta.decide(t, rest, coast)
        t += 0.01
    assert rta.mode == RtaMode.NOMINAL
    assert t - 0.02 == pytest.approx(CONFIG.rta.recover_s, abs=0.015)  # recovered after recover_s, not before
    assert rta.counters.engagements == 1 and rta.counters.releases == 1


def test_a_fault_engages_the_backup_on_the_same_tick_and_a_garbage_command_is_a_fault():
    rta = make_rta()
    x = hover_state((0.0, 0.0, -1.0))
    assert rta.decide(0.0, x, None, "controller failure").mode == RtaMode.BACKUP
    rta = make_rta()
    d = rta.decide(0.0, x, np.array([math.nan, 0.0, 0.0, 0.0]))
    assert d.mode == RtaMode.BACKUP and "non-finite" in d.switched and np.all(np.isfinite(d.u))


# ------------------------------------------------------------------------------------------------ lock-step sims
def run(trajectory: str, speed: float = 1.0, config=CONFIG, **options):
    result = simulate(config, trajectory=trajectory, speed=speed, rate_hz=RATE, **options)
    return result, {**result.metrics(), **result.rta_metrics(config.room)}


def test_breakout_is_stopped_before_the_wall_by_the_rta_alone_and_not_without_it():
    bare = load_config(overrides={"room": {"barriers": False}})
    _, off = run("breakout", config=bare, rta=False)
    assert off["room_min_margin_m"] < 0.0 or off["aborted"]
    _, on = run("breakout", config=bare, rta=True)
    assert on["room_min_margin_m"] >= 0.0 and not on["aborted"]
    assert on["rta_switches"] >= 1 and on["peak_pitch_deg"] <= ATTITUDE_LIMIT_DEG
    _, both = run("breakout", rta=True)
    assert both["room_min_margin_m"] >= 0.0 and not both["aborted"]


@pytest.mark.parametrize("kind", ["controller_fail", "controller_garbage"])
def test_a_failing_controller_hands_over_to_the_backup_within_one_tick(kind):
    t_fault = 5.0
    fault = (SimFault(kind, t_fault),)
    _, off = run("line", 3.0, rta=False, faults=fault, duration_s=12.0)
    assert off["aborted"]
    result, on = run("line", 3.0, rta=True, faults=fault, duration_s=12.0)
    k = round(t_fault * RATE)
    assert result.rta_mode[k - 1] == RtaMode.NOMINAL and result.rta_mode[k] == RtaMode.BACKUP
    assert all(m == RtaMode.BACKUP for m in result.rta_mode[k:])  # the controller never recovers
    assert not on["aborted"] and on["room_min_margin_m"] >= 0.0 and on["peak_pitch_deg"] <= ATTITUDE_LIMIT_DEG
    assert np.all(np.isfinite(result.u))


def test_frozen_mocap_for_150_ms_coasts_on_the_backup_and_returns():
    fault = (SimFault("mocap_freeze", 5.0, 0.15),)
    result, on = run("line", 3.0, rta=True, faults=fault, duration_s=10.0, realism="lab")
    assert not on["aborted"]
    modes = result.rta_mode
    gap_tick = next(k for k, t in enumerate(result.t) if t >= 5.0 + CONFIG.rta.mocap_gap_s - 1e-9)
    assert modes[gap_tick - 2] == RtaMode.NOMINAL
    assert RtaMode.BACKUP in modes[gap_tick - 1:gap_tick + 2]  # within a tick of the gap reaching rta.mocap_gap_s
    assert modes[-1] == RtaMode.NOMINAL  # back after the hysteresis
    assert any("mocap gap" in e["reason"] for e in on["rta_events"])


def test_a_deadline_streak_hands_over_instead_of_aborting():
    fault = (SimFault("deadline_streak", 5.0, 0.3),)
    _, off = run("line", 3.0, rta=False, faults=fault, duration_s=9.0)
    assert off["aborted"] and "missed deadlines" in off["reason"]
    result, on = run("line", 3.0, rta=True, faults=fault, duration_s=9.0)
    assert not on["aborted"] and on["rta_switches"] == 1
    k = round(5.0 * RATE) + CONFIG.safety.missed_deadline_streak - 1  # the tick whose streak reaches the threshold
    assert result.rta_mode[k - 1] == RtaMode.NOMINAL and result.rta_mode[k] == RtaMode.BACKUP


@pytest.mark.parametrize(("trajectory", "speed", "realism"), [("line", 3.0, "ideal"), ("helix", 2.0, "ideal"),
                                                              ("sawtooth", 8.0, "ideal"), ("sawtooth", 8.0, "lab")])
def test_rta_stays_out_of_the_way_of_the_aggressive_runs(trajectory, speed, realism):
    _, off = run(trajectory, speed, rta=False, realism=realism)
    _, on = run(trajectory, speed, rta=True, realism=realism)
    change = abs(on["mean_position_error_m"] - off["mean_position_error_m"]) / off["mean_position_error_m"]
    assert change < 0.02, (on["mean_position_error_m"], off["mean_position_error_m"])
    assert on["room_min_margin_m"] >= 0.0 and not on["aborted"]
    assert max(on["peak_roll_deg"], on["peak_pitch_deg"]) <= ATTITUDE_LIMIT_DEG


def test_a_two_blimp_swap_with_the_runtime_assurance():
    """Ideal: it stays out of the way (the separation barrier holds the pair at fleet.min_separation_m, the monitor's
    limit is rta.separation_tolerance_m nearer); lab: attitude and the room kept; without the barrier the monitor
    stops the pair short of fleet.breach_m (and holds them there: the backup does not steer round)."""
    from groundstation.analysis.fleet_sim import simulate_fleet

    def swap(realism, rta):
        return simulate_fleet(CONFIG, 2, "line", trajectory="swap", rate_hz=RATE, realism=realism, rta=rta).metrics()

    off, on = swap("ideal", False), swap("ideal", True)
    for a, b in zip(off["blimps"], on["blimps"]):
        assert abs(b["mean_position_error_m"] - a["mean_position_error_m"]) / a["mean_position_error_m"] < 0.02
        assert b["room_min_margin_m"] >= 0.0
    assert on["min_separation_m"] >= CONFIG.fleet.min_separation_m - 0.01
    lab = swap("lab", True)
    assert lab["min_separation_m"] >= CONFIG.fleet.min_separation_m - CONFIG.rta.separation_tolerance_m
    for b in lab["blimps"]:
        assert b["room_min_margin_m"] >= 0.0 and max(b["peak_roll_deg"], b["peak_pitch_deg"]) <= ATTITUDE_LIMIT_DEG
        assert b["rta_backup_fraction"] < 0.1  # a few attitude hand-overs, never stuck on the backup
    alone = simulate_fleet(CONFIG, 2, "line", separation=False, trajectory="swap", rate_hz=RATE, realism="lab",
                           rta=True).metrics()  # without the separation barrier: the monitor alone stops them
    assert alone["min_separation_m"] > CONFIG.fleet.breach_m
    assert all(b["rta_switches"] >= 1 and "predicted separation" in b["rta_events"][0]["reason"] for b in alone["blimps"])


def test_the_recoverable_faults_of_a_tick():
    from groundstation.control.rta import recoverable_fault
    from groundstation.records import CbfStatus, SolverReport, SolverStatus

    gap, streak = CONFIG.rta.mocap_gap_s, CONFIG.safety.missed_deadline_streak

    def fault(failure="", status=CbfStatus.INACTIVE, solver=None, age=0.0, missed=0):
        return recoverable_fault(CONFIG, failure, status, solver, age, missed)

    assert fault() == ""
    assert fault("singular B") == "controller failure: singular B"
    assert fault(status=CbfStatus.SOLVER_FAILED) == "QP failure"
    assert fault(status=CbfStatus.INFEASIBLE_RELAXED) == ""  # a relaxed answer is an answer: the monitor judges it
    for rung in (SolverStatus.OVERRUN_HOLD, SolverStatus.FAILED_HOLD):
        assert fault(solver=SolverReport(status=rung)) == f"NMPC {rung}"
    for rung in (SolverStatus.SOLVED, SolverStatus.OVERRUN_SHIFTED, SolverStatus.FAILED_SHIFTED):
        assert fault(solver=SolverReport(status=rung)) == ""
    assert fault(age=gap - 0.001) == "" and fault(age=gap).startswith("mocap gap of")
    assert fault(missed=streak - 1) == "" and fault(missed=streak) == f"{streak} missed deadlines in a row"
    link_gap = CONFIG.rta.command_gap_s
    assert recoverable_fault(CONFIG, "", CbfStatus.INACTIVE, None, 0.0, 0, link_gap - 0.001) == ""
    assert recoverable_fault(CONFIG, "", CbfStatus.INACTIVE, None, 0.0, 0, link_gap).startswith("command link gap of")
    assert recoverable_fault(CONFIG, "", CbfStatus.INACTIVE, None, gap, 0, link_gap).startswith("mocap gap")  # first


def test_the_separation_check_takes_every_neighbour_at_once_with_each_ones_arithmetic():
    """RuntimeAssurance._separation (all neighbours as arrays) equals the closest approach computed one neighbour at
    a time, bit for bit, on random states and 1-15 neighbours."""
    import numpy as np

    from groundstation.config import SystemConfig
    from groundstation.control.rta import RuntimeAssurance
    from groundstation.control.separation import plain_neighbour

    rta = RuntimeAssurance(SystemConfig(), 100.0, None)
    rng = np.random.default_rng(0)

    def state(spread: float) -> np.ndarray:
        position = rng.uniform(-spread, spread, 3) + np.array([0.0, 0.0, -1.5])
        return np.concatenate([rng.uniform(-0.3, 0.3, 6), position, rng.uniform(-0.1, 0.1, 3)])

    for _ in range(100):
        x = state(1.0)
        rta.set_neighbours([plain_neighbour(str(i), state(1.5)) for i in range(int(rng.integers(1, 16)))])
        ro = rta.rollout.run(list(x), x[8], x[11])
        gh, gv = rta.rollout.neighbour_h, rta.rollout.neighbour_v
        closest = math.inf
        for _nid, (qx, qy, qz), (vx, vy, vz) in rta._neighbours:
            d2 = (ro.x - (qx + gh * vx)) ** 2 + (ro.y - (qy + gh * vy)) ** 2 + (ro.z - (qz + gv * vz)) ** 2
            closest = min(closest, float(d2.min()))
        assert rta._separation(ro) == math.sqrt(closest)
