"""The separation barrier: its rows against the dynamics, shared responsibility, the fixed-capacity QP, the swerve,
which rows give way when the QP is infeasible, and the fleet's references (swap)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import quadprog

from groundstation.config import SystemConfig
from groundstation.control import ControlOutput, make_controller, neighbour_from_state
from groundstation.control.fbl_cbf import FblCbfController
from groundstation.control.separation import Neighbour, SeparationBarrier
from groundstation.fleet import fleet_members, formation_centre, member_trajectory
from groundstation.model import BlimpModel, hover_state
from groundstation.rotations import euler_to_matrix
from groundstation.trajectory import Reference

CONFIG = SystemConfig()
MODEL = BlimpModel(CONFIG.vehicle)
D = CONFIG.fleet.min_separation_m


def random_state(rng: np.random.Generator, position) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = rng.uniform(-0.2, 0.2, 3)
    x[3:6] = rng.uniform(-0.3, 0.3, 3)
    x[6:9] = position
    x[9:12] = rng.uniform(-0.1, 0.1, 3) + np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
    return x


def ned_velocity(x: np.ndarray) -> np.ndarray:
    return euler_to_matrix(float(x[9]), float(x[10]), float(x[11])) @ x[0:3]


def barrier(share: float = 0.5, capacity: int = 3, **fleet) -> SeparationBarrier:
    return SeparationBarrier(dataclasses.replace(CONFIG.fleet, separation_share=share, **fleet), capacity)


def test_row_is_the_hocbf_condition_along_the_dynamics():
    """h, h_dot and h_ddot along the model (RK4, central differences) against the row's terms: with share 1 and a
    neighbour at constant velocity, lg . u - rhs is exactly psi_2 = h_ddot + (g1 + g2) h_dot + g1 g2 h."""
    sep = barrier(share=1.0)
    g1, g2 = CONFIG.fleet.separation_gamma
    rng = np.random.default_rng(3)
    step = 1e-3
    for _ in range(100):
        x = random_state(rng, rng.uniform(-1.0, 1.0, 3))
        p_j, v_j = rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.3, 0.3, 3)
        u = rng.normal(size=4) * np.array([0.03, 0.03, 0.03, 1e-3])
        sep.set_neighbours([("02", p_j, v_j)])
        a, b, eta_dot = MODEL.output_dynamics(x)
        (row,) = sep.rows(x[6:9], eta_dot[:3], a[:3], b[:3])

        def h(tau: float, x=x, u=u, p_j=p_j, v_j=v_j) -> float:
            xs = np.asarray(MODEL.rk4_step(x, u, tau)) if tau else x
            r = xs[6:9] - (p_j + v_j * tau)
            return float(r @ r - D * D)

        h0, hp, hm = h(0.0), h(step), h(-step)
        h_dot = (h(step / 10) - h(-step / 10)) / (step / 5)
        h_ddot = (hp - 2 * h0 + hm) / step**2
        assert row.name == "sep_02"
        assert row.h == pytest.approx(h0, abs=1e-12)
        assert row.psi == pytest.approx(h_dot + g1 * h0, rel=1e-6, abs=1e-8)
        assert row.lg @ u - row.rhs == pytest.approx(h_ddot + (g1 + g2) * h_dot + g1 * g2 * h0, rel=1e-5, abs=1e-6)


def test_shared_rows_of_both_blimps_sum_to_the_pairwise_condition():
    """Each blimp takes half, the neighbour's acceleration taken as zero: the two halves add up to psi_2 of the
    pair with both accelerations (both blimps driven by their own inputs)."""
    g1, g2 = CONFIG.fleet.separation_gamma
    rng = np.random.default_rng(5)
    si, sj = barrier(), barrier()
    for _ in range(50):
        xi = random_state(rng, rng.uniform(-1.0, 1.0, 3))
        xj = random_state(rng, rng.uniform(-1.0, 1.0, 3))
        ui, uj = (rng.normal(size=4) * np.array([0.03, 0.03, 0.03, 1e-3]) for _ in range(2))
        si.set_neighbours([neighbour_from_state("j", xj)])
        sj.set_neighbours([neighbour_from_state("i", xi)])
        ai, bi, ei = MODEL.output_dynamics(xi)
        aj, bj, ej = MODEL.output_dynamics(xj)
        (row_i,) = si.rows(xi[6:9], ei[:3], ai[:3], bi[:3])
        (row_j,) = sj.rows(xj[6:9], ej[:3], aj[:3], bj[:3])
        r, r_dot = xi[6:9] - xj[6:9], ei[:3] - ej[:3]
        acc = (ai[:3] + bi[:3] @ ui) - (aj[:3] + bj[:3] @ uj)
        h = r @ r - D * D
        h_dot = 2 * r @ r_dot
        psi_2 = 2 * r_dot @ r_dot + 2 * r @ acc + (g1 + g2) * h_dot + g1 * g2 * h
        assert (row_i.lg @ ui - row_i.rhs) + (row_j.lg @ uj - row_j.rhs) == pytest.approx(psi_2, rel=1e-9, abs=1e-12)


def test_neighbours_in_every_form_and_nearest_first():
    sep = barrier(capacity=2)
    x_far = hover_state((3.0, 0.0, -1.0))
    x_far[0] = 0.1  # body velocity, rotated into NED by neighbour_from_state
    x_far[11] = math.pi / 2
    sep.set_neighbours([("far", x_far), Neighbour("near", np.array([0.9, 0.0, -1.0]), np.zeros(3)),
                        ("mid", [0.0, 1.5, -1.0], [0.0, 0.0, 0.0]), ("lost", [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0])])
    assert sep.ids == ["far", "near", "mid"]  # the non-finite one is left out
    np.testing.assert_allclose(sep.velocities[0], [0.0, 0.1, 0.0], atol=1e-12)
    x = hover_state((0.0, 0.0, -1.0))
    a, b, eta_dot = MODEL.output_dynamics(x)
    assert [r.name for r in sep.rows(x[6:9], eta_dot[:3], a[:3], b[:3])] == ["sep_near", "sep_mid"]


def _exact(z_nominal, lg, rhs, env_a, env_b):
    """min |z - z_nominal|^2 s.t. lg z >= rhs, env_a z <= env_b (quadprog)."""
    c = np.vstack([lg, -env_a]).T
    return quadprog.solve_qp(2.0 * np.eye(4), 2.0 * z_nominal, c, np.concatenate([rhs, -env_b]))[0]


def test_fixed_capacity_rows_turn_active_and_inactive_across_ticks():
    """One QP set up once with 3 separation rows; ticks with 0, 1, 3, 2, 0 neighbours, some pressing: every answer
    is the exact QP's on the rows of that tick, and the active rows are named."""
    ctl = make_controller("fbl-cbf", CONFIG, 100.0, fleet_size=4)
    assert isinstance(ctl, FblCbfController)
    qp_before = ctl.filter._hard
    x = hover_state((0.0, 0.0, -1.0))
    x[0] = 0.15  # moving north at 0.15 m/s
    ref = Reference(np.array([2.0, 0.0, -1.0, 0.0]), np.zeros(4), np.zeros(4))
    ahead = ("ahead", [0.85, 0.0, -1.0], [-0.1, 0.0, 0.0])
    side = ("side", [0.0, 0.9, -1.0], [0.0, -0.05, 0.0])
    behind = ("behind", [-2.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    ticks = [[], [ahead], [ahead, side, behind], [side, behind], []]
    seen_active = []
    compared = 0
    for neighbours in ticks:
        ctl.set_neighbours(neighbours)
        out: ControlOutput = ctl.step(0.0, x, ref)
        assert out.cbf is not None
        seen_active.append(tuple(n for n in out.cbf.active if n.startswith("sep_")))
        assert {n for n in out.cbf.barrier if n.startswith("sep_")} == {"sep_" + n[0] for n in neighbours}
        if out.cbf.status == "inactive":
            continue
        assert out.cbf.status == "solved"
        # the same QP solved exactly, in the filter's scaled input z = W^(1/2) mu
        u_nom, _e, a, b, eta_dot, sep_rows = ctl._fleet_nominal(x, ref)
        room = ctl.room.rows(x[6:9], eta_dot[:3], a[:3], b[:3]) if ctl.room is not None else []
        rows = ctl.filter.rows(x, a, b, eta_dot[3:6], ref) + room + sep_rows  # the controller's order
        scale = ctl.filter._scale
        lg = np.array([r.lg for r in rows]) * scale
        steer = np.linalg.norm(lg, axis=1) > 1e-6
        env = ctl.filter._qp_envelope
        z = _exact(u_nom / scale, lg[steer], np.array([r.rhs for r in rows])[steer], env.A, env.b)
        np.testing.assert_allclose(out.u, z * scale, atol=2e-6)
        compared += 1
    assert compared >= 3
    assert ctl.filter._hard is qp_before  # never set up again
    assert seen_active[0] == () and seen_active[-1] == ()
    assert "sep_ahead" in seen_active[1] and "sep_ahead" in seen_active[2]
    assert "sep_behind" not in seen_active[2]
    assert seen_active[3] != seen_active[2]


def test_more_rows_than_the_capacity_is_an_error():
    ctl = make_controller("fbl-cbf", CONFIG, 100.0, fleet_size=2)
    x = hover_state((0.0, 0.0, -1.0))
    a, b, eta_dot = MODEL.output_dynamics(x)
    ref = Reference(np.array([0.5, 0.0, -1.0, 0.0]), np.zeros(4), np.zeros(4))
    sep = barrier(capacity=2)
    sep.set_neighbours([("a", [0.5, 0.0, -1.0], [-0.3, 0.0, 0.0]), ("b", [0.0, 0.5, -1.0], [0.0, -0.3, 0.0])])
    assert isinstance(ctl, FblCbfController) and ctl.room is not None
    room = ctl.room.rows(x[6:9], eta_dot[:3], a[:3], b[:3])
    rows = ctl.filter.rows(x, a, b, eta_dot[3:6], ref) + room + sep.rows(x[6:9], eta_dot[:3], a[:3], b[:3])
    with pytest.raises(ValueError, match="separation rows"):
        ctl.filter.filter(np.array([0.05, 0.0, 0.0, 0.0]), rows)


def test_without_neighbours_a_fleet_controller_is_the_single_blimp_controller():
    """Padding rows change nothing: over 400 ticks of a lab flight (QP active on some), the same commands."""
    from groundstation.analysis.sim import simulate

    res = simulate(CONFIG, controller="fbl-cbf", trajectory="line", speed=3.0, rate_hz=100.0, realism="lab", duration_s=4.0)
    single = make_controller("fbl-cbf", CONFIG, 100.0)
    fleet = make_controller("fbl-cbf", CONFIG, 100.0, fleet_size=4)
    fleet.set_neighbours([])
    ran_qp = 0
    for k, (x, ref) in enumerate(zip(res.estimate, res.references)):
        a, b = single.step(k / 100.0, x, ref), fleet.step(k / 100.0, x, ref)
        assert a.cbf is not None and b.cbf is not None
        assert a.cbf.status == b.cbf.status and a.cbf.active == b.cbf.active
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.u_nominal, a.u_nominal, rtol=0, atol=1e-12)
        ran_qp += a.cbf.status != "inactive"
    assert ran_qp > 20


def test_a_single_blimp_controller_builds_its_barrier_when_neighbours_arrive():
    ctl = make_controller("fbl-cbf", CONFIG, 100.0, gamma=3.0)
    assert isinstance(ctl, FblCbfController) and ctl.separation is None
    ctl.set_neighbours([])  # nothing yet
    assert ctl.separation is None
    ctl.set_neighbours([("02", hover_state((0.85, 0.0, -1.0)))])
    assert ctl.separation is not None and ctl.separation.capacity == CONFIG.fleet.max_neighbours
    assert ctl.filter.separation_rows == CONFIG.fleet.max_neighbours
    assert ctl.filter.gamma["cbf_phi"] == 3.0
    x = hover_state((0.0, 0.0, -1.0))
    x[0] = 0.15
    out = ctl.step(0.0, x, Reference(np.array([2.0, 0.0, -1.0, 0.0]), np.zeros(4), np.zeros(4)))
    assert out.cbf is not None and "sep_02" in out.cbf.active
    off = make_controller("fbl-cbf", dataclasses.replace(CONFIG, fleet=dataclasses.replace(CONFIG.fleet, separation=False)), 100.0)
    off.set_neighbours([("02", hover_state((0.85, 0.0, -1.0)))])
    assert off.separation is None


@pytest.mark.parametrize("kind", ["fbl", "lqr"])
def test_controllers_without_the_barrier_accept_and_ignore_neighbours(kind):
    x = hover_state((0.0, 0.0, -1.0))
    ref = Reference(np.array([0.3, 0.0, -1.0, 0.0]), np.zeros(4), np.zeros(4))
    a, b = make_controller(kind, CONFIG, 100.0), make_controller(kind, CONFIG, 100.0, fleet_size=3)
    b.set_neighbours([("02", hover_state((0.5, 0.0, -1.0)))])
    np.testing.assert_array_equal(a.step(0.0, x, ref).u, b.step(0.0, x, ref).u)


def test_nmpc_controllers_accept_neighbours():
    pytest.importorskip("casadi")
    from groundstation.control.nmpc import _LadderController

    assert callable(_LadderController.set_neighbours)


def test_when_attitude_and_separation_cannot_both_hold_the_attitude_gives_way():
    """Rolled at the limit and rolling on, a neighbour closing fast on the side the roll must push towards: the
    hard QP is infeasible; the relaxed QP keeps the separation row (far costlier slack) and gives up roll."""
    x = hover_state((0.0, 0.0, -1.0))
    x[9] = math.radians(5.0)   # at the roll limit
    x[3] = 0.3                 # and rolling further
    reports = []
    for weight in (CONFIG.fleet.separation_slack_weight, CONFIG.controller.cbf.qp.slack_weight):
        cfg = dataclasses.replace(CONFIG, fleet=dataclasses.replace(CONFIG.fleet, separation_slack_weight=weight))
        ctl = make_controller("fbl-cbf", cfg, 100.0, fleet_size=2)
        ctl.set_neighbours([("02", [0.0, 0.82, -1.0], [0.0, -0.4, 0.0])])  # closing on +y at 0.4 m/s
        out = ctl.step(0.0, x, Reference(np.array([0.0, 0.0, -1.0, 0.0]), np.zeros(4), np.zeros(4)))
        assert out.cbf is not None and out.cbf.status == "infeasible_relaxed", out.cbf
        assert ctl.filter.envelope is not None and ctl.filter.envelope.contains(out.u, 1e-6)  # the fans' limits hold
        reports.append(out.cbf)
    default, equal = reports
    assert default.slack > 0.9 * equal.slack  # the roll barrier takes (nearly) all of the violation ...
    assert default.separation_slack < 0.1 * equal.separation_slack  # ... which equal weights would have shared


def test_swerve_turns_head_on_blimps_to_their_right_and_leaves_formations_alone():
    sep = barrier()
    q0 = np.zeros(3)
    # head-on along north: blimp at the origin going north, the neighbour 1.5 m north coming south
    sep.set_neighbours([("02", [1.5, 0.0, -1.0], [-0.1, 0.0, 0.0])])
    dq = sep.swerve(np.array([0.0, 0.0, -1.0]), np.array([0.1, 0.0, 0.0]), q0)
    assert dq is not None and dq[1] > 0 and abs(dq[0]) < 1e-12 and dq[2] == 0  # east: right of north
    sep.set_neighbours([("01", [0.0, 0.0, -1.0], [0.1, 0.0, 0.0])])
    dq2 = sep.swerve(np.array([1.5, 0.0, -1.0]), np.array([-0.1, 0.0, 0.0]), q0)
    assert dq2 is not None and dq2[1] < 0  # west: right of south; the pair rolls around its midpoint
    np.testing.assert_allclose(dq2, -dq)
    # a formation: same velocity, 1.5 m apart, nominal acceleration small: nothing
    sep.set_neighbours([("02", [0.0, 1.5, -1.0], [0.1, 0.0, 0.0])])
    assert sep.swerve(np.array([0.0, 0.0, -1.0]), np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.01, 0.0])) is None
    # stopped face to face at the barrier, the nominal pressing on: the push keeps turning it
    sep.set_neighbours([("02", [D, 0.0, -1.0], [0.0, 0.0, 0.0])])
    dq3 = sep.swerve(np.array([0.0, 0.0, -1.0]), np.zeros(3), np.array([0.2, 0.0, 0.0]))
    assert dq3 is not None and dq3[1] == pytest.approx(CONFIG.fleet.swerve_push)


# --------------------------------------------------------------------------------------------- swap references
def test_swap_crosses_to_the_reflected_slot_rest_to_rest():
    members = fleet_members(CONFIG, 4, "grid")
    centre = np.array([0.0, 0.0, -1.0])
    swap = CONFIG.trajectories.swap
    for m in members:
        tr = member_trajectory(CONFIG, "swap", m, members, centre)
        start, goal = centre + np.array(m.slot), centre - np.array(m.slot)
        np.testing.assert_allclose(tr(0.0).position, start)
        np.testing.assert_allclose(tr(swap.hold_s).position, start)
        np.testing.assert_allclose(tr(tr.duration + 1).position, goal, atol=1e-12)
        assert tr(tr.duration + 1).phase == "done" and tr(tr.duration - 1).phase == "settle"
        mid = tr(swap.hold_s + swap.move_s / 2)
        np.testing.assert_allclose(mid.position, centre, atol=1e-12)  # through the middle
        for t in (swap.hold_s, swap.hold_s + swap.move_s):  # rest to rest: no steps in the reference
            np.testing.assert_allclose(tr(t).y_dot, 0, atol=1e-12)
            np.testing.assert_allclose(tr(t).y_ddot, 0, atol=1e-12)
        for t in np.linspace(swap.hold_s + 0.5, swap.hold_s + swap.move_s - 0.5, 7):  # derivatives are exact
            e = 1e-4
            np.testing.assert_allclose((tr(t + e).y - tr(t - e).y) / (2 * e), tr(t).y_dot, atol=1e-7)
            np.testing.assert_allclose((tr(t + e).y_dot - tr(t - e).y_dot) / (2 * e), tr(t).y_ddot, atol=1e-7)
    np.testing.assert_allclose(formation_centre(members), 0.0, atol=1e-12)


def test_other_trajectories_are_offset_by_the_slot_and_a_single_blimp_swaps_out_and_back():
    members = fleet_members(CONFIG, 3, "line")
    centre = np.array([0.5, 0.0, -1.2])
    from groundstation.trajectory import make_trajectory

    base = make_trajectory("helix", CONFIG.trajectories, centre, 0.0, 2.0)
    for m in members:
        tr = member_trajectory(CONFIG, "helix", m, members, centre, speed=2.0)
        for t in (0.0, 7.0, 19.0, 30.0):
            np.testing.assert_allclose(tr(t).y[:3], base(t).y[:3] + np.array(m.slot))
            np.testing.assert_allclose(tr(t).y_dot, base(t).y_dot)
    start = np.array([0.1, 0.2, -1.0])  # where the blimp really is when it arms
    moved = member_trajectory(CONFIG, "swap", members[0], members, centre, start=start)
    np.testing.assert_allclose(moved(0.0).position, start)
    np.testing.assert_allclose(moved(moved.duration).position, centre - np.array(members[0].slot))
    alone = member_trajectory(CONFIG, "swap", members[0], members[:1], centre)
    swap = CONFIG.trajectories.swap
    out = alone(swap.hold_s + swap.move_s / 2).position
    np.testing.assert_allclose(out, centre + np.array(members[0].slot) + [swap.distance_m, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(alone(alone.duration).position, centre + np.array(members[0].slot), atol=1e-12)


def test_checked_neighbours_are_taken_as_they_are_and_give_the_same_rows():
    """A fleet tick converts and checks every state once (CheckedNeighbours.of): the non-finite one is left out,
    and the barrier's rows from them equal those from the raw states."""
    import numpy as np

    from groundstation.config import FleetSettings
    from groundstation.control.separation import CheckedNeighbours, SeparationBarrier, plain_neighbour

    rng = np.random.default_rng(4)
    states = [np.concatenate([rng.uniform(-0.3, 0.3, 6), rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.1, 0.1, 3)])
              for _ in range(4)]
    states[2][7] = np.nan
    raw = [plain_neighbour(f"{i}", x) for i, x in enumerate(states)]
    checked = CheckedNeighbours.of(raw)
    assert [n[0] for n in checked] == ["0", "1", "3"]
    assert [n[0] for n in checked.without("1")] == ["0", "3"]
    a, b = SeparationBarrier(FleetSettings(), 3), SeparationBarrier(FleetSettings(), 3)
    a.set_neighbours(raw)
    b.set_neighbours(checked)
    assert b.neighbours is checked
    p, v, ap, bp = np.zeros(3), np.array([0.1, 0.0, 0.0]), np.zeros(3), rng.uniform(-1, 1, (3, 4))
    assert [(r.name, r.rhs, r.lg.tolist()) for r in a.rows(p, v, ap, bp)] == \
        [(r.name, r.rhs, r.lg.tolist()) for r in b.rows(p, v, ap, bp)]
