"""The fleet's batched FBL + HOCBF step (groundstation.control.fleet_batch) equals each blimp's own step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from groundstation.config import SystemConfig
from groundstation.control import ControllerError, make_controller
from groundstation.control.fleet_batch import FleetBatch, StepRequest
from groundstation.control.separation import plain_neighbour
from groundstation.records import CbfStatus, ControllerKind, ReferencePhase
from groundstation.trajectory import Reference

# The batch computes the same arithmetic in another arrangement (numpy over the blimp axis): the nominal command,
# the tracking error and every row's h and psi agree to rounding. A QP's answer is OSQP's, stopped at its eps (1e-8
# on the residuals): two solves from rows that differ by rounding stop at different iterations, their answers up
# to ~1e-6 N apart (either is as far from the exact optimum). Statuses and active sets must be the same.
TOLERANCE_NOMINAL = 1e-12  # N (torque: N m)
TOLERANCE_QP = 1e-5  # measured: at most 1.2e-6 N apart on these states (forces of ~0.05 N)
TOLERANCE_RELAXED = 1e-4  # the relaxed QP may stop at its iteration cap (hocbf.py, _beats_fallback): ~1e-5 apart


def fleet(n: int, config: SystemConfig | None = None) -> list:
    config = config or SystemConfig()
    return [make_controller(ControllerKind.FBL_CBF, config, 100.0, fleet_size=n) for _ in range(n)]


def random_states(rng: np.random.Generator, n: int, spread_m: float, scale: float = 1.0) -> list[np.ndarray]:
    """States near hover: tilts up to ~12 deg x scale (the barrier binds at 10), velocities up to 0.5 m/s x scale."""
    out = []
    for _ in range(n):
        x = np.zeros(12)
        x[0:3] = rng.uniform(-0.5, 0.5, 3) * scale
        x[3:6] = rng.uniform(-0.4, 0.4, 3) * scale
        x[6:9] = rng.uniform(-spread_m, spread_m, 3) * np.array([1.0, 1.0, 0.3]) + np.array([0.0, 0.0, -1.5])
        x[9:11] = rng.uniform(-0.2, 0.2, 2) * scale
        x[11] = rng.uniform(-3.0, 3.0)
        out.append(x)
    return out


def random_reference(rng: np.random.Generator, x: np.ndarray, scale: float = 1.0) -> Reference:
    y = np.array([*(x[6:9] + rng.uniform(-0.6, 0.6, 3) * scale), x[11] + rng.uniform(-0.5, 0.5) * scale])
    return Reference(y, rng.uniform(-0.3, 0.3, 4) * scale, rng.uniform(-0.2, 0.2, 4) * scale,
                     phase=ReferencePhase.TRACK)


def set_fleet_neighbours(controllers: list, states: list[np.ndarray]) -> None:
    plain = [plain_neighbour(f"{i:02d}", x) for i, x in enumerate(states)]
    for i, c in enumerate(controllers):
        c.set_neighbours([p for j, p in enumerate(plain) if j != i])


def assert_same(single, batched) -> None:
    assert not isinstance(batched, Exception), batched
    np.testing.assert_allclose(batched.u_nominal, single.u_nominal, rtol=0, atol=TOLERANCE_NOMINAL)
    tolerance = {CbfStatus.INACTIVE: TOLERANCE_NOMINAL, CbfStatus.SOLVED: TOLERANCE_QP}.get(single.cbf.status,
                                                                                            TOLERANCE_RELAXED)
    np.testing.assert_allclose(batched.u, single.u, rtol=0, atol=tolerance, err_msg=str(single.cbf.status))
    np.testing.assert_allclose(batched.error, single.error, rtol=0, atol=1e-12)
    assert batched.cbf.status == single.cbf.status
    assert batched.cbf.active == single.cbf.active
    assert batched.cbf.barrier.keys() == single.cbf.barrier.keys()
    for name, h in single.cbf.barrier.items():
        assert batched.cbf.barrier[name] == pytest.approx(h, rel=1e-12, abs=1e-12)
        assert batched.cbf.psi[name] == pytest.approx(single.cbf.psi[name], rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("n, spread_m", [(1, 1.0), (3, 0.8), (8, 1.2), (16, 2.0)])
def test_batch_equals_each_blimps_step(n: int, spread_m: float) -> None:
    """Random fleets, close enough that separation rows bind and blimps swerve, over several ticks (the QPs' warm
    starts carry over alike): every output field the per-blimp step gives."""
    rng = np.random.default_rng(20 + n)
    alone, together = fleet(n), fleet(n)
    batch = FleetBatch(together[0])
    statuses: set[str] = set()
    for k in range(30):
        scale = (1.0, 0.05)[k % 2]  # every other tick gentle: the nominal commands then mostly pass the rows
        states = random_states(rng, n, spread_m, scale)
        refs = [random_reference(rng, x, scale) for x in states]
        if n > 1:
            set_fleet_neighbours(alone, states)
            set_fleet_neighbours(together, states)
        singles = [c.step(0.0, x, r) for c, x, r in zip(alone, states, refs)]
        batched = batch.step([StepRequest(c, 0.0, x, r) for c, x, r in zip(together, states, refs)])
        for s, b in zip(singles, batched):
            assert_same(s, b)
            statuses.add(s.cbf.status)
    assert {CbfStatus.INACTIVE, CbfStatus.SOLVED} <= statuses  # both paths of the batch were compared
    for a, t in zip(alone, together):
        assert a.filter.counters == t.filter.counters


def test_another_stations_neighbours_keep_their_margin_and_share_in_the_batch() -> None:
    """Two remote blimps (another station's: a margin for their state's age, a share of their own) beside this
    station's four: the batch, fed as the Flight feeds it (CheckedNeighbours.without(...).plus(remote)), equals
    each blimp's step fed the same neighbours as Neighbour objects, and the margin moves the rows."""
    from groundstation.control.separation import CheckedNeighbours, neighbour_from_state

    rng = np.random.default_rng(7)
    alone, together = fleet(4 + 2), fleet(4 + 2)
    batch = FleetBatch(together[0])
    seen_margin = False
    for k in range(20):
        scale = (1.0, 0.05)[k % 2]
        states = random_states(rng, 6, 0.9, scale)
        own, far = states[:4], states[4:]
        remote = [dataclasses.replace(neighbour_from_state(f"r{i}", x), margin_m=0.2 + 0.1 * i, share=(1.0, None)[i])
                  for i, x in enumerate(far)]
        checked = CheckedNeighbours.of(plain_neighbour(f"{i:02d}", x) for i, x in enumerate(own))
        for i, (a, t) in enumerate(zip(alone[:4], together[:4])):
            a.set_neighbours([neighbour_from_state(f"{j:02d}", x) for j, x in enumerate(own) if j != i] + remote)
            t.set_neighbours(checked.without(f"{i:02d}").plus(remote))
        refs = [random_reference(rng, x, scale) for x in own]
        singles = [c.step(0.0, x, r) for c, x, r in zip(alone, own, refs)]
        batched = batch.step([StepRequest(c, 0.0, x, r) for c, x, r in zip(together, own, refs)])
        for s_, b_ in zip(singles, batched):
            assert_same(s_, b_)
        d = alone[0].separation.d
        seen_margin |= any(dist > d for dist, _ in alone[0].separation.distances)
        assert together[0].separation.distances == alone[0].separation.distances
    assert seen_margin


def test_a_failing_blimp_fails_alone() -> None:
    """A non-finite state and a pitch at 90 deg: those two get their ControllerError, the others their commands."""
    rng = np.random.default_rng(3)
    controllers = fleet(4)
    states = random_states(rng, 4, 1.5)
    states[1][7] = np.nan
    states[2][10] = np.pi / 2
    refs = [random_reference(rng, x) for x in states]
    set_fleet_neighbours(controllers, states)
    out = FleetBatch(controllers[0]).step([StepRequest(c, 0.0, x, r) for c, x, r in zip(controllers, states, refs)])
    assert isinstance(out[1], ControllerError) and "non-finite" in str(out[1])
    assert isinstance(out[2], ControllerError) and "90 deg" in str(out[2])
    for i in (0, 3):
        single = fleet(4)[i]
        single.set_neighbours(controllers[i].separation.neighbours)
        assert_same(single.step(0.0, states[i], refs[i]), out[i])


def test_other_controllers_step_alone() -> None:
    """A controller the batch does not take (another kind, other vehicle parameters) steps on its own."""
    config = SystemConfig()
    heavier = dataclasses.replace(config, vehicle=dataclasses.replace(config.vehicle, m_rb=config.vehicle.m_rb * 1.1))
    controllers = [*fleet(2), make_controller(ControllerKind.FBL, config, 100.0),
                   make_controller(ControllerKind.FBL_CBF, heavier, 100.0, fleet_size=4)]
    batch = FleetBatch(controllers[0])
    assert [batch.accepts(c) for c in controllers] == [True, True, False, False]
    rng = np.random.default_rng(5)
    states = random_states(rng, 4, 2.0)
    refs = [random_reference(rng, x) for x in states]
    out = batch.step([StepRequest(c, 0.0, x, r) for c, x, r in zip(controllers, states, refs)])
    for i in (2, 3):
        expected = [make_controller(ControllerKind.FBL, config, 100.0),
                    make_controller(ControllerKind.FBL_CBF, heavier, 100.0, fleet_size=4)][i - 2]
        np.testing.assert_array_equal(out[i].u, expected.step(0.0, states[i], refs[i]).u)


def test_a_broken_batch_steps_every_blimp_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """Should the batch itself raise, every blimp gets its own step's result."""
    rng = np.random.default_rng(8)
    controllers, alone = fleet(3), fleet(3)
    batch = FleetBatch(controllers[0])

    def broken(*_args: object) -> None:
        raise RuntimeError("a bug in the batch")

    monkeypatch.setattr(batch, "_output_dynamics", broken)
    states = random_states(rng, 3, 2.0)
    refs = [random_reference(rng, x) for x in states]
    out = batch.step([StepRequest(c, 0.0, x, r) for c, x, r in zip(controllers, states, refs)])
    for o, c, x, r in zip(out, alone, states, refs):
        np.testing.assert_array_equal(o.u, c.step(0.0, x, r).u)


def test_a_blimp_whose_qp_raises_gets_its_exception_and_the_others_their_commands() -> None:
    """Blimp 1's QP raises: its result is that exception; the others' results and counters are their own steps'
    (the batch is not redone blimp by blimp)."""
    rng = np.random.default_rng(11)
    controllers, alone = fleet(3), fleet(3)
    states = random_states(rng, 3, 0.6)
    refs = [random_reference(rng, x) for x in states]
    set_fleet_neighbours(controllers, states)
    set_fleet_neighbours(alone, states)

    def exploded(*_args: object) -> None:
        raise RuntimeError("QP exploded")

    controllers[1].filter.solve_active = exploded
    out = FleetBatch(controllers[0]).step([StepRequest(c, 0.0, x, r) for c, x, r in zip(controllers, states, refs)])
    assert isinstance(out[1], RuntimeError)
    for i in (0, 2):
        assert_same(alone[i].step(0.0, states[i], refs[i]), out[i])
        assert controllers[i].filter.counters == alone[i].filter.counters


def test_a_batch_that_raises_after_its_qps_leaves_every_counter_as_each_blimps_own_step() -> None:
    """The batch raises after every QP was solved (a bug in building the reports): every blimp is stepped on its
    own, and its filter's counters are those of its own step alone, not that step's plus the batch's QPs."""
    rng = np.random.default_rng(12)
    controllers, alone = fleet(4), fleet(4)
    states = random_states(rng, 4, 0.6, scale=1.5)  # tilted enough that QPs run
    refs = [random_reference(rng, x) for x in states]
    set_fleet_neighbours(controllers, states)
    set_fleet_neighbours(alone, states)
    batch = FleetBatch(controllers[0])
    filter_rows = batch._filter

    def reports_fail(*args: object) -> None:
        filter_rows(*args)  # every QP solved and counted...
        raise RuntimeError("report bug")  # ...then the batch fails

    batch._filter = reports_fail
    out = batch.step([StepRequest(c, 0.0, x, r) for c, x, r in zip(controllers, states, refs)])
    expected = [c.step(0.0, x, r) for c, x, r in zip(alone, states, refs)]
    assert any(e.cbf.status != CbfStatus.INACTIVE for e in expected)  # not vacuous: a QP ran
    for c, a, e, o in zip(controllers, alone, expected, out):
        assert_same(e, o)
        assert c.filter.counters == a.filter.counters
        assert c.filter.exact_solves == a.filter.exact_solves
