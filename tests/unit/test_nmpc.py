"""The NMPC baselines: the CasADi model is BlimpModel, tracking, warm start, the deadline ladder, the fans' envelope,
and the RTI's roll/pitch limits.

The bounds below come from first measurements on the development machine (docs/results.md, section NMPC), with margin:
- paper's NMPC (10 x 50 ms, IPOPT) on the first 10 s of the line at 20 Hz, ideal: mean position error 0.054 m
  (LQR 0.020, FBL 0.011; doing nothing: 0.25 m). Bound 0.08 m.
- warm start: 3.8 IPOPT iterations per tick against 4.8 from a cold start on the same run.
- line x3 at 100 Hz, ideal, first 16 s: FBL pitches to 7.8 deg, nmpc-rti with the 5 deg state limits to 5.03 deg.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("casadi")

from firmware_bridge.shared.typed_config import ConfigError, build, merge, to_plain
from groundstation.analysis.sim import simulate
from groundstation.config import SystemConfig, VehicleSettings, parse_assignment
from groundstation.control import actuator_envelope, make_controller
from groundstation.control.nmpc import SolveResult, reference_horizon, shift_inputs
from groundstation.control.nmpc_model import derivative_function, rk4_function
from groundstation.model import BlimpModel, hover_state
from groundstation.trajectory import make_trajectory

# The closed-loop tests below are about what the solvers plan, not about their deadline (the ladder's tests set tiny
# budgets of their own): a budget of a second keeps a busy machine from turning their solves into overruns. With the
# default (0.8 x the period: 40 ms at 20 Hz) three busy loops beside the suite made 116 of 121 ticks of the sawtooth
# overrun_hold, the LQR's hold, which is not planned inside the fans' envelope (a fresh clone's run failed on it).
UNTIMED = ("controller.nmpc.ipopt.budget_s=1.0", "controller.nmpc.rti.budget_s=1.0")


def config(*assignments: str) -> SystemConfig:
    raw: dict = {}
    for text in assignments:
        raw = merge(raw, parse_assignment(text))
    return build(SystemConfig, merge(to_plain(SystemConfig()), raw))


# ------------------------------------------------------------------------------------------- the model
@pytest.mark.parametrize("vehicle", [VehicleSettings(), VehicleSettings(net_weight_n=0.014, r_z_gb=0.097, inertia=[0.006, 0.007, 0.005])])
def test_casadi_derivative_and_rk4_equal_blimp_model(vehicle):
    model = BlimpModel(vehicle)
    f = derivative_function(model)
    step = rk4_function(model, 0.05, substeps=2)
    rng = np.random.default_rng(12)
    scale_x = np.array([0.3, 0.3, 0.3, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 0.5, 0.5, 3.0])
    scale_u = np.array([0.05, 0.05, 0.05, 1e-3])
    for _ in range(300):
        x = rng.normal(size=12) * scale_x
        u = rng.normal(size=4) * scale_u
        expected = np.array(model.derivative(x, u))
        got = np.array(f(x, u)).ravel()
        assert np.max(np.abs(got - expected)) <= 1e-9 * (1.0 + np.max(np.abs(expected)))
        x_next = model.rk4_step(model.rk4_step(x, u, 0.025), u, 0.025)
        assert np.allclose(np.array(step(x, u)).ravel(), x_next, rtol=0, atol=1e-9)


def test_reference_horizon_extrapolates_the_helix():
    cfg = SystemConfig()
    traj = make_trajectory("helix", cfg.trajectories, np.array([0.0, 0.0, -1.0]), 0.3)
    times = 0.05 * np.arange(1, 11)
    for t in (0.0, 7.3, 21.0):
        rows = reference_horizon(traj(t), 0.3 + 2 * math.pi, times)  # heading one turn away: psi is unwrapped to it
        for tau, row in zip(times, rows):
            ref = traj(t + tau)
            assert np.allclose(row[4:7], ref.y[:3], atol=1e-4)
            assert np.allclose(row[0:3], ref.y_dot[:3], atol=5e-4)  # r w^3 tau^2 / 2 = 3.6e-4 m/s at 0.5 s
            assert row[7] == pytest.approx(0.3 + 2 * math.pi)


def test_shift_inputs_averages_over_the_new_interval():
    u = np.arange(5, dtype=float)[:, None]
    assert shift_inputs(u, 0.05, 0.05).ravel().tolist() == [1, 2, 3, 4, 4]
    assert np.allclose(shift_inputs(u, 0.01, 0.05).ravel(), [0.2, 1.2, 2.2, 3.2, 4.0])


def test_config_section_is_typed_and_rejects_unknown_keys():
    with pytest.raises(ConfigError, match=r"controller\.nmpc\.ipopt\.horizon: unknown key"):
        build(SystemConfig, {"controller": {"nmpc": {"ipopt": {"horizon": 10}}}})
    with pytest.raises(ConfigError, match=r"controller\.nmpc\.rti\.step_s: expected a number > 0"):
        build(SystemConfig, {"controller": {"nmpc": {"rti": {"step_s": 0}}}})


# ------------------------------------------------------------------------------------------- closed loop
def test_nmpc_tracks_a_short_line_in_ideal_sim():
    result = simulate(config(*UNTIMED), controller="nmpc", trajectory="line", rate_hz=20.0, realism="ideal",
                      duration_s=10.0)
    m = result.metrics()
    assert m["controller_errors"] == 0
    assert m["solver_status"].get("solved", 0) >= 0.95 * m["ticks"]
    assert m["mean_position_error_m"] < 0.08  # measured 0.054 m; doing nothing gives 0.25 m


def test_warm_start_reduces_iterations():
    iterations = {}
    for warm in (True, False):
        cfg = config(*UNTIMED, f"controller.nmpc.ipopt.warm_start={'true' if warm else 'false'}")
        result = simulate(cfg, controller="nmpc", trajectory="line", rate_hz=20.0, realism="ideal", duration_s=5.0)
        iterations[warm] = np.mean([r.iterations for r in result.solver if r.status == "solved"])
    assert iterations[True] < 0.9 * iterations[False]  # measured 3.8 against 4.8


# ------------------------------------------------------------------------------------------- deadline ladder
def _run_ticks(controller, n, rate, t0=0.0):
    cfg = SystemConfig()
    traj = make_trajectory("line", cfg.trajectories, np.array([0.0, 0.0, -1.0]), 0.0, speed=3.0)
    model = BlimpModel(cfg.vehicle)
    x = hover_state((0.0, 0.0, -1.0))
    outs = []
    for k in range(n):
        t = t0 + k / rate
        out = controller.step(t, x, traj(t))
        outs.append(out)
        for _ in range(10):
            x = np.array(model.rk4_step(x, out.u, 0.1 / rate))
    return outs, x


def test_tiny_budget_gives_overrun_shifted_with_a_finite_command_in_the_envelope():
    cfg = SystemConfig()
    env = actuator_envelope(cfg)
    controller = make_controller("nmpc", cfg, 20.0)
    outs, _ = _run_ticks(controller, 5, 20.0)
    assert [o.solver.status for o in outs] == ["solved"] * 5
    controller.budget_s = 1e-7  # every solve from now on is late
    for k in range(3):
        plan = controller.plan.u.copy()  # the plan in force before the tick
        late, _ = _run_ticks(controller, 1, 20.0, t0=0.25 + 0.05 * k)
        out = late[0]
        assert out.solver.status == "overrun_shifted"
        assert out.solver.plan_age == 1
        assert np.all(np.isfinite(out.u)) and env.contains(out.u, 1e-12)
        # The previous plan's input for this instant (one 50 ms step per 50 ms tick), not the late solution's.
        assert np.allclose(out.u_nominal, plan[1])
        # The late solve converged: it is the plan in force from the next tick on.
        assert controller.plan is not None and controller.plan.age == 0 and not np.allclose(controller.plan.u, plan)
    assert controller.overruns == 3


def test_ipopt_stopped_by_its_time_limit_holds_without_a_plan():
    cfg = config("controller.nmpc.ipopt.budget_s=0.00002")
    env = actuator_envelope(cfg)
    controller = make_controller("nmpc", cfg, 20.0)
    outs, _ = _run_ticks(controller, 3, 20.0)
    for out in outs:
        assert out.solver.status in ("overrun_hold", "overrun_shifted")
        assert np.all(np.isfinite(out.u)) and env.contains(out.u, 1e-12)
    assert outs[0].solver.status == "overrun_hold"  # no plan yet: the LQR hold command
    assert outs[0].solver.solver_status in ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")


@pytest.mark.parametrize("kind", ["nmpc", "nmpc-rti"])
def test_failed_solves_follow_the_ladder(kind):
    rate = 20.0
    controller = make_controller(kind, SystemConfig(), rate)
    outs, _ = _run_ticks(controller, 4, rate)
    assert all(o.solver.status == "solved" for o in outs)
    plan = controller.plan.u.copy()
    real_solve = controller._solve
    controller._solve = lambda x, refs: SolveResult(False, False, None, "injected failure", 0)
    max_shifted = controller.max_shifted
    failed, _ = _run_ticks(controller, max_shifted + 2, rate, t0=0.2)
    statuses = [o.solver.status for o in failed]
    assert statuses == ["failed_shifted"] * max_shifted + ["failed_hold"] * 2
    steps_per_tick = round(1.0 / (rate * controller.h), 6)
    for age, out in enumerate(failed[:max_shifted], start=1):
        idx = math.floor(age * steps_per_tick + 1e-9)
        assert np.allclose(out.u_nominal, plan[idx])
        assert out.solver.consecutive_failures == age
    assert controller.plan is None
    assert all(np.all(np.isfinite(o.u)) for o in failed)
    controller._solve = real_solve
    recovered, _ = _run_ticks(controller, 2, rate, t0=0.6)
    assert recovered[-1].solver.status == "solved" and controller.failures == 0


def test_non_finite_state_is_a_controller_error():
    from groundstation.control import ControllerError

    controller = make_controller("nmpc-rti", SystemConfig(), 100.0)
    x = hover_state()
    x[3] = math.nan
    traj = make_trajectory("line", SystemConfig().trajectories, np.zeros(3))
    with pytest.raises(ControllerError):
        controller.step(0.0, x, traj(0.0))


# ------------------------------------------------------------------------------------------- envelope, limits
def test_inputs_respect_the_fans_envelope():
    cfg = config(*UNTIMED, "controller.nmpc.ipopt.input_bounds=envelope")
    env = actuator_envelope(cfg)
    for kind, rate in (("nmpc-rti", 100.0), ("nmpc", 20.0)):
        result = simulate(cfg, controller=kind, trajectory="sawtooth", speed=8.0, rate_hz=rate, realism="ideal", duration_s=6.0)
        slack = env.b[None, :] - result.u @ env.A.T
        assert slack.min() >= -1e-12, kind
        # The plans themselves (before any scaling) respect it: the solvers had the envelope as constraints.
        planned = env.b[None, :] - result.u_nominal @ env.A.T
        assert planned.min() >= -1e-6, kind
        # The envelope is really in play on this run (some row within 1 % of its bound).
        assert (slack.min(axis=1) < 0.01 * env.b.min()).any(), kind


def test_rti_state_constraints_hold_roll_and_pitch_where_fbl_does_not():
    limit = 5.0
    runs = {}
    for kind in ("fbl", "nmpc-rti"):
        runs[kind] = simulate(config(*UNTIMED), controller=kind, trajectory="line", speed=3.0, rate_hz=100.0, realism="ideal",
                              duration_s=16.0, rta=False).metrics()  # the paper's controllers, without the station's RTA
    assert runs["fbl"]["peak_pitch_deg"] > limit + 1.0  # measured 7.8 deg: the case needs the limits
    rti = runs["nmpc-rti"]
    assert rti["peak_pitch_deg"] <= limit + 0.25 and rti["peak_roll_deg"] <= limit + 0.25  # measured 5.03 deg
    assert rti["controller_errors"] == 0
