"""HOCBF safety filter: Lie derivatives against the dynamics, OSQP against an exact QP solver, the fallbacks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import quadprog

from groundstation.config import CbfSettings, SystemConfig, YawBarrierSettings
from groundstation.control import actuator_envelope, make_controller
from groundstation.control.hocbf import BarrierRow, HocbfFilter
from groundstation.model import BlimpModel
from groundstation.rotations import wrap_pi
from groundstation.trajectory import Reference

CONFIG = SystemConfig()
_BIG = 1e9  # a row's bound no input is near
MODEL = BlimpModel(CONFIG.vehicle)
ENVELOPE = actuator_envelope(CONFIG)


def _psi_of(name, x, t, ref0, settings, quartic):
    """Psi_i(x, t) straight from its definition: h_dot + gamma h, with y_dot from the kinematics."""
    eta_dot = np.asarray(MODEL.derivative(x, np.zeros(4))[9:12])
    if name == "cbf_phi":
        y, yd, lim, g = x[9], eta_dot[0], math.radians(settings.phi_limit_deg), settings.gamma_phi
    elif name == "cbf_theta":
        y, yd, lim, g = x[10], eta_dot[1], math.radians(settings.theta_limit_deg), settings.gamma_theta
    else:
        y_ref = ref0.y[3] + ref0.y_dot[3] * t + 0.5 * ref0.y_ddot[3] * t * t
        y = wrap_pi(x[11] - y_ref)
        yd = eta_dot[2] - (ref0.y_dot[3] + ref0.y_ddot[3] * t)
        lim, g = math.radians(settings.yaw.limit_deg), settings.yaw.gamma
    if quartic:
        return -(y**3) * yd + g * 0.25 * (lim**4 - y**4)
    return -y * yd + g * 0.5 * (lim**2 - y**2)


@pytest.mark.parametrize("quartic", [False, True])
def test_lie_derivatives_match_the_dynamics_for_roll_pitch_and_yaw(quartic):
    settings = dataclasses.replace(CbfSettings(), barrier="quartic" if quartic else "quadratic",
                                   yaw=YawBarrierSettings(enabled=True, limit_deg=10, gamma=3))
    filt = HocbfFilter(settings, None)
    rng = np.random.default_rng(11)
    for _ in range(200):
        x = np.zeros(12)
        x[0:3] = rng.uniform(-0.2, 0.2, 3)
        x[3:6] = rng.uniform(-0.4, 0.4, 3)
        x[9:12] = rng.uniform(-0.3, 0.3, 3)
        u = rng.normal(size=4) * np.array([0.03, 0.03, 0.03, 1e-3])
        ref = Reference(y=np.array([0, 0, 0, rng.uniform(-0.2, 0.2)]), y_dot=np.array([0, 0, 0, rng.uniform(-0.1, 0.1)]),
                        y_ddot=np.array([0, 0, 0, rng.uniform(-0.05, 0.05)]))
        a, b, eta_dot = MODEL.output_dynamics(x)
        rows = filt.rows(x, a, b, eta_dot[3:6], ref)
        h = 1e-5
        xp, xm = MODEL.rk4_step(x, u, h), MODEL.rk4_step(x, u, -h)
        for row in rows:
            gamma = filt.gamma[row.name]
            psi_dot_numeric = (_psi_of(row.name, xp, h, ref, settings, quartic)
                               - _psi_of(row.name, xm, -h, ref, settings, quartic)) / (2 * h)
            lf_psi = -gamma * row.psi - row.rhs
            assert row.lg @ u + lf_psi == pytest.approx(psi_dot_numeric, rel=1e-5, abs=1e-8)
            assert row.psi == pytest.approx(_psi_of(row.name, x, 0.0, ref, settings, quartic), rel=1e-12, abs=1e-15)


def _exact(u_nom, lg, rhs, env_a, env_b, weights):
    """min (mu - u)' W (mu - u) s.t. lg mu >= rhs, env_a mu <= env_b, by Goldfarb-Idnani (quadprog); None if infeasible."""
    c = np.vstack([lg, -env_a]).T
    bnd = np.concatenate([rhs, -env_b])
    try:
        w = np.asarray(weights, float)
        return quadprog.solve_qp(2.0 * np.diag(w), 2.0 * w * u_nom, c, bnd)[0]
    except ValueError:
        return None


def test_osqp_agrees_with_an_exact_solver_on_10000_random_instances():
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE)
    rng = np.random.default_rng(2024)
    limit = math.radians(5)
    statuses = {}
    worst = 0.0
    for i in range(10_000):
        x = np.zeros(12)
        x[0:3] = rng.uniform(-0.15, 0.15, 3)
        x[3:6] = rng.uniform(-0.15, 0.15, 3)
        x[9:11] = rng.uniform(-1.1 * limit, 1.1 * limit, 2)
        x[11] = rng.uniform(-math.pi, math.pi)
        u_nom = rng.normal(size=4) * np.array([0.04, 0.04, 0.03, 1e-3])
        ref = Reference(np.zeros(4), np.zeros(4), np.zeros(4))
        a, b, eta_dot = MODEL.output_dynamics(x)
        rows = filt.rows(x, a, b, eta_dot[3:6], ref)
        u, report = filt.filter(u_nom, rows)
        statuses[report.status] = statuses.get(report.status, 0) + 1
        lg = np.array([r.lg for r in rows])
        rhs = np.array([r.rhs for r in rows])
        norms = np.linalg.norm(lg, axis=1)
        exact = _exact(u_nom, lg / norms[:, None], rhs / norms, filt.envelope.A, filt.envelope.b, filt.weights)
        if report.status in ("inactive", "solved"):
            assert exact is not None, f"instance {i}: OSQP solved a problem the exact solver finds infeasible"
            err = float(np.max(np.abs(u - exact)))
            worst = max(worst, err)
            assert err < 2e-6, f"instance {i}: |u_osqp - u_exact| = {err:.3g}"
            assert np.all(lg @ u >= rhs - 1e-6 * (1 + np.abs(rhs))) and filt.envelope.contains(u, 1e-6)
        else:
            assert report.status == "infeasible_relaxed", report.status
            assert exact is None
            assert filt.envelope.contains(u, 1e-6)  # the fans' limits are never given up
    assert statuses.get("inactive", 0) > 1000 and statuses.get("solved", 0) > 1000 and statuses.get("infeasible_relaxed", 0) > 10, statuses
    assert worst < 2e-6


def test_active_constraints_are_reported():
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE)
    x = np.zeros(12)
    x[10] = math.radians(4.9)   # pitched near the limit...
    x[4] = 0.05                  # ...and pitching further
    a, b, eta_dot = MODEL.output_dynamics(x)
    ref = Reference(np.zeros(4), np.zeros(4), np.zeros(4))
    u, report = filt.filter(np.array([0.05, 0.0, 0.0, 0.0]), filt.rows(x, a, b, eta_dot[3:6], ref))
    assert report.status == "solved" and "cbf_theta" in report.active
    assert u[0] < 0.05  # the forward push (which pitches the nose) is reduced
    u2, report2 = filt.filter(np.array([0.5, 0.0, 0.0, 0.0]), filt.rows(np.zeros(12), *MODEL.output_dynamics(np.zeros(12))[:2],
                                                                        np.zeros(3), ref))
    assert "actuators" in report2.active and ENVELOPE.contains(u2, 1e-6)


def test_infeasible_qp_falls_back_and_is_counted():
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE)
    x = np.zeros(12)
    x[10] = math.radians(6.0)  # beyond the limit and rotating away fast: no admissible input can recover in one tick
    x[4] = 0.8
    a, b, eta_dot = MODEL.output_dynamics(x)
    u, report = filt.filter(np.zeros(4), filt.rows(x, a, b, eta_dot[3:6], Reference(np.zeros(4), np.zeros(4), np.zeros(4))))
    assert report.status == "infeasible_relaxed" and report.slack > 0
    assert filt.counters["infeasible_relaxed"] == 1
    assert ENVELOPE.contains(u, 1e-6) and u[0] < 0  # pushes back as hard as the fans allow


def test_solver_failure_has_a_defined_fallback():
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE)
    x = np.zeros(12)
    x[10] = math.radians(4.9)
    x[4] = 0.05
    a, b, eta_dot = MODEL.output_dynamics(x)
    u_nom = np.array([0.2, 0.0, 0.0, 0.0])
    rows = filt.rows(x, a, b, eta_dot[3:6], Reference(np.zeros(4), np.zeros(4), np.zeros(4)))
    failed = ("problem non convex", 0, np.full(4 + len(rows), np.nan))  # OsqpProblem.solve: status, iterations, x
    filt._hard.solve = filt._soft.solve = lambda: failed  # both solvers fail (OSQP gives no answer)
    filt.exact = False  # and no exact answer first (else OSQP is not asked)
    u, report = filt.filter(u_nom, rows)
    assert report.status == "solver_failed" and filt.counters["solver_failed"] == 1
    assert ENVELOPE.contains(u, 1e-9)
    assert np.allclose(u / np.linalg.norm(u), u_nom / np.linalg.norm(u_nom))  # nominal direction, scaled into the envelope


# The rows of a sawtooth x8 tick (lab, 100 Hz, t = 11.74 s): zero pitch at a large pitch rate asks for more than the
# fans give, and the x_max wall's row, 2.1 m away but approached fast, is active: the relaxed QP reached OSQP's
# iteration cap, and the fallback (the nominal command, unfiltered) used to go out.
CONFLICT_U = [-0.0114914, -0.0271911, -0.197652, 9.03674e-05]
CONFLICT_ROWS = [
    ("cbf_phi", [4.09105e-05, 1.07913, -0.0, 0.00651072], -0.0119785),
    ("cbf_theta", [0.0438086, 0.0, 0.0, -0.00651274], 0.0675991),
    ("room_x_min", [4.54479, -0.0128548, -0.00643862, 0.0], -0.494728),
    ("room_x_max", [-4.54479, 0.0128548, 0.00643862, -0.0], -0.337272),
    ("room_y_min", [0.0126884, 4.54267, -0.170305, 0.0], -0.529286),
    ("room_y_max", [-0.0126884, -4.54267, 0.170305, -0.0], -0.302714),
    ("room_ceiling", [0.00563994, 0.138841, 5.57153, 0.0], -3.53406),
    ("room_floor", [-0.00563994, -0.138841, -5.57153, -0.0], -1.41594),
]


def test_a_relaxed_answer_at_the_iteration_cap_is_used_when_it_beats_the_fallback():
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE, room_rows=6, room_slack_weight=CONFIG.room.slack_weight)
    filt.exact = False  # OSQP's relaxed solve, as before the exact answers (which answer it: the test below)
    rows = [BarrierRow(name, np.array(lg), rhs, 0.0, 0.0) for name, lg, rhs in CONFLICT_ROWS]
    u_nom = np.array(CONFLICT_U)
    u, report = filt.filter(u_nom, rows)
    assert report.status == "infeasible_relaxed" and report.iterations >= CONFIG.controller.cbf.qp.max_iter
    assert ENVELOPE.contains(u, 1e-5)  # the filter's tolerance for an inexact answer
    lg, rhs = np.array([r.lg for r in rows]), np.array([r.rhs for r in rows])
    weights = np.array([CONFIG.controller.cbf.qp.slack_weight] * 2 + [CONFIG.room.slack_weight] * 6)

    def cost(w):  # the relaxed objective in the filter's own units (rows normalised, inputs scaled by W^(1/2), margins
        scale = 1.0 / np.sqrt(CONFIG.controller.cbf.qp.input_weights)  # clipped to what the envelope can reach)
        norms = np.linalg.norm(lg * scale, axis=1)
        target = np.minimum(rhs / norms, filt._reach)
        return np.sum(((w - u_nom) / scale) ** 2) + np.sum(weights * np.maximum(target - (lg @ w) / norms, 0) ** 2)
    assert cost(u) < 0.5 * cost(ENVELOPE.scale_into(u_nom))
    assert u[0] > 0.05  # pitches back as the theta row asks, where the nominal command pushed on (fx < 0)


def test_controller_kinds_share_one_interface():
    ref = Reference(np.array([0.1, 0, -1, 0]), np.zeros(4), np.zeros(4))
    x = np.zeros(12)
    x[8] = -1
    for kind in ("fbl-cbf", "fbl", "lqr"):
        out = make_controller(kind, CONFIG, 20).step(0.0, x, ref)
        assert out.u.shape == (4,) and np.all(np.isfinite(out.u))
        assert out.u[0] > 0  # all push towards the reference ahead


@pytest.mark.parametrize("rate", [20, 50, 100, 200, 500])
def test_lqr_gain_exists_and_stabilises_at_every_rate(rate):
    """The discrete LQR on the model's hover linearisation: a solution at every loop rate, a stable closed loop."""
    import scipy.linalg

    from groundstation.control.lqr import linearize, lqr_gain

    gain = lqr_gain(MODEL, CONFIG.controller.lqr, rate)
    a, b = linearize(MODEL)
    n = 12
    block = np.zeros((16, 16))
    block[:n, :n], block[:n, n:] = a, b
    ed = scipy.linalg.expm(block / rate)
    closed = ed[:n, :n] - ed[:n, n:] @ gain
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0


def test_weighted_objective_keeps_roll_corrections_out_of_the_yaw_torque():
    """With the paper's W = I roll corrections are bought with yaw torque; the default W prices torque per 10 cm."""
    import dataclasses

    cbf = CONFIG.controller.cbf
    paper = dataclasses.replace(cbf, qp=dataclasses.replace(cbf.qp, input_weights=(1.0, 1.0, 1.0, 1.0)))
    filters = {"paper": HocbfFilter(paper, ENVELOPE), "default": HocbfFilter(cbf, ENVELOPE)}
    rng = np.random.default_rng(7)
    limit = math.radians(5)
    torque_change = {"paper": [], "default": []}
    force_change = {"paper": [], "default": []}
    ref = Reference(np.zeros(4), np.zeros(4), np.zeros(4))
    while len(torque_change["paper"]) < 200:
        x = np.zeros(12)
        x[0:6] = rng.uniform(-0.1, 0.1, 6)
        x[9] = rng.uniform(0.8, 1.0) * limit * rng.choice([-1, 1])  # rolled near the limit, and pitched: the
        x[10] = rng.uniform(-limit, limit)  # Euler-rate map couples the yaw torque into roll (tan theta r)
        u_nom = rng.normal(size=4) * np.array([0.03, 0.03, 0.02, 1e-3])
        a, b, eta_dot = MODEL.output_dynamics(x)
        out = {}
        for name, filt in filters.items():
            rows = filt.rows(x, a, b, eta_dot[3:6], ref)
            u, report = filt.filter(u_nom, rows)
            if report.status != "solved" or report.active != ("cbf_phi",):
                break
            assert all(r.lg @ u >= r.rhs - 1e-7 * (1 + abs(r.rhs)) for r in rows)  # both keep the barrier
            out[name] = u
        if len(out) < 2:
            continue
        for name, u in out.items():
            torque_change[name].append(abs(u[3] - u_nom[3]))
            force_change[name].append(np.linalg.norm(u[:3] - u_nom[:3]))
    assert np.mean(torque_change["default"]) < 0.1 * np.mean(torque_change["paper"]), torque_change
    assert np.mean(force_change["default"]) > np.mean(force_change["paper"])  # the correction moves to the forces


def test_preparing_between_steps_solves_on_twins_and_changes_no_command_or_counter():
    """fbl-cbf's prepare (before each frame) runs the QP for a predicted state on twin OSQP problems: the flight's
    warm start, its commands, statuses and counters are exactly those of a controller that never prepared."""
    from groundstation.analysis.sim import LockstepSimulator, SimOptions

    sim = LockstepSimulator(CONFIG, SimOptions("fbl-cbf", "line", 8.0, 100.0, "lab", duration_s=6.0))
    res = sim.run()
    refs = [sim.trajectory(float(t)) for t in res.t]
    plain, prepared = (make_controller("fbl-cbf", CONFIG, 100.0) for _ in range(2))
    rng = np.random.default_rng(5)
    statuses = set()
    for k, (x, ref) in enumerate(zip(res.estimate, refs)):
        predicted = x + rng.normal(scale=0.02, size=12)  # a prediction is never the state the tick then sees
        prepared.prepare(k / 100.0, predicted, ref)
        a, b = plain.step(k / 100.0, x, ref), prepared.step(k / 100.0, x, ref)
        np.testing.assert_array_equal(a.u, b.u)
        assert a.cbf.status == b.cbf.status and a.cbf.active == b.cbf.active and a.cbf.iterations == b.cbf.iterations
        statuses.add(a.cbf.status)
    assert plain.filter.counters == prepared.filter.counters
    assert {"solved", "inactive"} <= statuses  # the QP ran, so the twins did too


def _flown_qps(speed=8.0, seconds=8.0):
    """(u_nominal, rows) of every tick of a lab flight of the line whose QP ran (room rows included)."""
    from groundstation.analysis.sim import LockstepSimulator, SimOptions

    sim = LockstepSimulator(CONFIG, SimOptions("fbl-cbf", "line", speed, 100.0, "lab", duration_s=seconds))
    res = sim.run()
    controller = make_controller("fbl-cbf", CONFIG, 100.0)
    captured = []
    solve = controller.filter.solve_active

    def capture(u_nom, lg, rhs, names, *rest):
        captured.append((u_nom.copy(), lg.copy(), rhs.copy(), list(names)))
        return solve(u_nom, lg, rhs, names, *rest)
    controller.filter.solve_active = capture
    for k, x in enumerate(res.estimate):
        controller.step(k / 100.0, x, sim.trajectory(float(res.t[k])))
    return controller.filter, captured


def test_the_exact_answers_are_the_optimum_and_report_what_osqp_would():
    """Every tick of a flight whose QP ran, solved once with the exact answers and once by OSQP alone (the option
    off): the same status, the same active rows, answers within 1e-6 N of each other and of quadprog's; and the
    exact answers answer nearly all of them (else this test would not test them)."""
    flown, qps = _flown_qps()
    exact = HocbfFilter(flown.settings, ENVELOPE, room_rows=flown.room_rows, room_slack_weight=flown.room_slack_weight)
    off = dataclasses.replace(flown.settings, qp=dataclasses.replace(flown.settings.qp, least_distance=False))
    osqp_only = HocbfFilter(off, ENVELOPE, room_rows=flown.room_rows, room_slack_weight=flown.room_slack_weight)
    compared = relaxed = 0
    for u_nom, lg, rhs, names in qps:
        u_a, a = exact.solve_active(u_nom, lg, rhs, list(names), {}, {}, 0.0)
        u_b, b = osqp_only.solve_active(u_nom, lg, rhs, list(names), {}, {}, 0.0)
        assert a.status == b.status
        if a.status == "infeasible_relaxed":
            relaxed += 1
            best = _exact_relaxed(exact, u_nom, lg, rhs)
            assert np.max(np.abs(u_a - best)) < 1e-6, (a.iterations, np.max(np.abs(u_a - best)))
            assert np.max(np.abs(u_b - best)) < 1e-5  # OSQP's relaxed answer, at its eps (1e-8) on worse-scaled rows
        if a.status != "solved":
            continue
        compared += 1
        assert a.active == b.active
        assert np.max(np.abs(u_a - u_b)) < 1e-6
        norms = np.linalg.norm(lg * exact._scale, axis=1)
        best = _exact(u_nom, lg / norms[:, None], rhs / norms, ENVELOPE.A, ENVELOPE.b * CONFIG.controller.cbf.qp.actuator_margin,
                      exact.weights)
        assert best is not None and np.max(np.abs(u_a - best)) < 1e-6
        if a.iterations == 0:
            assert np.all(lg @ u_a >= rhs - 1e-9 * (1 + np.abs(rhs)))  # the exact answer meets every row
    assert compared > 50
    assert exact.exact_solves > 0.95 * compared, (exact.exact_solves, compared)
    assert osqp_only.exact_solves == osqp_only.certified_infeasible == osqp_only.exact_relaxed == 0  # (the option)
    assert exact.certified_infeasible > 0  # conflicting rows were proven so, and relaxed as OSQP would have
    assert relaxed > 20 and exact.exact_relaxed > 0.95 * relaxed, (exact.exact_relaxed, relaxed)
    assert exact.counters == osqp_only.counters


def _exact_relaxed(filt, u_nom, lg, rhs):
    """The relaxed QP solved exactly (quadprog) in the filter's own terms: z = W^(1/2) mu, rows normalised and
    clipped to the envelope's reach, a slack s_i >= 0 per row weighted w_i, the envelope hard; as mu."""
    lg_n, rhs_n, _ = filt._normalised(lg, rhs)
    keep = rhs_n > -1e20  # rows no input can steer have no bound
    g, d, w = lg_n[keep], rhs_n[keep], filt._slack_weights[: len(rhs)][keep]
    n = len(d)
    env = filt._qp_envelope
    p = np.diag(np.concatenate([np.full(4, 2.0), 2.0 * w]))
    q = np.concatenate([2.0 * u_nom / filt._scale, np.zeros(n)])  # quadprog maximises q'x - x'Px/2
    c = np.vstack([np.hstack([g, np.eye(n)]), np.hstack([np.zeros((n, 4)), np.eye(n)]),
                   np.hstack([-env.A, np.zeros((len(env.b), n))])]).T
    b = np.concatenate([d, np.zeros(n), -env.b])
    return quadprog.solve_qp(p, q, c, b)[0][:4] * filt._scale


def test_a_previous_active_set_that_is_not_the_optimum_is_refused():
    """A previous answer's active rows plus an envelope row that does not bind now (holding it would need a negative
    multiplier) are not taken: the answer is the exact one, and its own active rows are the next tick's try."""
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE)
    x = np.zeros(12)
    x[10] = math.radians(4.9)  # pitch row active for a forward push
    x[4] = 0.05
    a, b, eta_dot = MODEL.output_dynamics(x)
    rows = filt.rows(x, a, b, eta_dot[3:6], Reference(np.zeros(4), np.zeros(4), np.zeros(4)))
    u_nom = np.array([0.05, 0.0, 0.0, 0.0])
    filt.filter(u_nom, rows)
    theta_row = filt._last_tight.tolist()
    assert theta_row == [1]  # pitch alone binds
    filt._last_tight = np.array([1, filt._n_rows + 2])  # plus envelope row 2, slack at the answer
    u, report = filt.filter(u_nom, rows)
    steered = [r for r in rows if np.linalg.norm(r.lg) > 0]  # (roll's row is zero at zero roll)
    lg, rhs = np.array([r.lg for r in steered]), np.array([r.rhs for r in steered])
    exact = _exact(u_nom, lg, rhs, filt.envelope.A, filt.envelope.b, filt.weights)
    assert report.status == "solved" and report.active == ("cbf_theta",) and report.iterations == 0
    assert np.max(np.abs(u - exact)) < 1e-6
    assert filt._last_tight.tolist() == theta_row


def test_after_an_exact_answer_osqp_starts_from_it():
    """A tick answered exactly leaves OSQP warm-started at that answer (primal and dual), as if OSQP had solved it:
    the same QP given to OSQP next converges in fewer iterations than from a cold start, to the same answer."""
    flown, qps = _flown_qps()

    def new_filter():
        return HocbfFilter(flown.settings, ENVELOPE, room_rows=flown.room_rows, room_slack_weight=flown.room_slack_weight)
    exact = new_filter()
    for u_nom, lg, rhs, names in qps:
        _, report = exact.solve_active(u_nom, lg, rhs, list(names), {}, {}, 0.0)
        if report.status == "solved" and report.iterations == 0 and exact.exact_solves > 20:
            break
    else:
        pytest.fail("no QP of the flight was answered exactly")
    answered = exact.solve_active(u_nom, lg, rhs, list(names), {}, {}, 0.0)[0]
    exact.exact = False  # the same QP, now to OSQP
    u_warm, warm = exact.solve_active(u_nom, lg, rhs, list(names), {}, {}, 0.0)
    cold_filter = new_filter()
    cold_filter.exact = False
    u_cold, cold = cold_filter.solve_active(u_nom, lg, rhs, list(names), {}, {}, 0.0)
    assert warm.status == cold.status == "solved"
    assert np.max(np.abs(u_warm - answered)) < 1e-6 and np.max(np.abs(u_cold - answered)) < 1e-6
    assert warm.iterations < cold.iterations, (warm.iterations, cold.iterations)


def test_a_hard_qp_certified_infeasible_relaxes_as_osqp_would_have():
    """Rows that cannot all hold: the filter proves it without OSQP's hard solve (no hard-QP iterations) and
    relaxes; the same QP given to a filter without the certificate is found primal infeasible by OSQP and relaxed to
    the same answer."""
    filt = HocbfFilter(CONFIG.controller.cbf, ENVELOPE, room_rows=6, room_slack_weight=CONFIG.room.slack_weight)
    plain = HocbfFilter(CONFIG.controller.cbf, ENVELOPE, room_rows=6, room_slack_weight=CONFIG.room.slack_weight)
    plain.exact = False
    # Two rows within the fans' reach that cannot both hold (fy >= 5 mN and fy <= -5 mN), the walls far away.
    rows = [BarrierRow("cbf_phi", np.array([0.0, 1.0, 0.0, 0.0]), 0.005, 0.0, 0.0),
            BarrierRow("cbf_theta", np.array([0.0, -1.0, 0.0, 0.0]), 0.005, 0.0, 0.0)]
    rows += [BarrierRow(f"room_{i}", np.zeros(4), -_BIG, 0.0, 0.0) for i in range(6)]
    u, again = filt.filter(np.zeros(4), rows)
    u_plain, plain_report = plain.filter(np.zeros(4), rows)
    assert again.status == plain_report.status == "infeasible_relaxed"
    assert filt.certified_infeasible == 1 and plain.certified_infeasible == 0
    assert again.iterations < plain_report.iterations  # the hard QP's iterations were skipped
    assert np.max(np.abs(u - u_plain)) < 1e-6


def test_after_an_exact_relaxed_answer_osqp_starts_from_it():
    """A relaxed QP answered exactly leaves OSQP's relaxed problem warm-started at that answer (primal, slacks
    and dual): the same QP given to OSQP next converges in fewer iterations than from a cold start, to the same
    answer (left stale, OSQP's relaxed solve of the sawtooth x8 once failed at its cap where it had not before)."""
    def new_filter():
        return HocbfFilter(CONFIG.controller.cbf, ENVELOPE, room_rows=6, room_slack_weight=CONFIG.room.slack_weight)
    rows = [BarrierRow("cbf_phi", np.array([0.0, 1.0, 0.0, 0.0]), 0.005, 0.0, 0.0),
            BarrierRow("cbf_theta", np.array([0.0, -1.0, 0.0, 0.0]), 0.005, 0.0, 0.0)]
    rows += [BarrierRow(f"room_{i}", np.zeros(4), -_BIG, 0.0, 0.0) for i in range(6)]
    u_nom = np.array([0.002, 0.0, 0.0, 0.0])
    filt = new_filter()
    answered, report = filt.filter(u_nom, rows)
    assert report.iterations == 0 and filt.exact_relaxed == 1  # answered exactly
    filt._relaxed_exact = lambda *args: None
    u_warm, warm = filt.filter(u_nom, rows)
    cold_filter = new_filter()
    cold_filter._relaxed_exact = lambda *args: None
    u_cold, cold = cold_filter.filter(u_nom, rows)
    assert warm.status == cold.status == "infeasible_relaxed"
    assert np.max(np.abs(u_warm - answered)) < 1e-6 and np.max(np.abs(u_cold - answered)) < 1e-6
    assert warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
