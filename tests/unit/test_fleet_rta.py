"""The fleet's batched runtime-assurance check (groundstation.control.fleet_rta) equals each blimp's own check, and
`decide` handed it decides what it decides alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.config import SystemConfig
from groundstation.control import actuator_envelope
from groundstation.control.fleet_rta import FleetRtaCheck
from groundstation.control.rta import RolloutCheck, RuntimeAssurance
from groundstation.control.separation import CheckedNeighbours, Neighbour, plain_neighbour
from groundstation.records import RtaMode

# The batch computes the same arithmetic in another arrangement: BatchModel's monomials for the two derivatives, one
# (N, 12) x (12, samples) product for the rollouts, numpy's cos and sin of the heading, one product for the
# neighbours' braking paths. Each differs from the per-blimp path by rounding (seen: at most ~2e-15 on these states).
TOLERANCE = 1e-12  # m (margins, separation), deg (attitude)
CONFIG = SystemConfig()
RATE = 100.0


def monitors(n: int, rate_hz: float = RATE) -> list[RuntimeAssurance]:
    return [RuntimeAssurance(CONFIG, rate_hz, actuator_envelope(CONFIG)) for _ in range(n)]


def random_fleet(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """States in one corner of the room or another (walls near), close together (neighbours within the separation
    limit), up to 0.6 m/s and 0.35 rad (20 deg) of roll and pitch; commands of the fans' size."""
    room_lo, room_hi = np.array(CONFIG.room.min_ned), np.array(CONFIG.room.max_ned)
    centre = rng.uniform(room_lo + 0.8, room_hi - 0.8)
    spread = 0.4 + 0.12 * n
    states, commands = [], []
    for _ in range(n):
        x = np.zeros(12)
        x[0:3] = rng.uniform(-0.6, 0.6, 3)
        x[3:6] = rng.uniform(-0.3, 0.3, 3)
        x[6:9] = np.clip(centre + rng.uniform(-spread, spread, 3) * np.array([1.0, 1.0, 0.4]), room_lo + 0.2,
                         room_hi - 0.2)
        x[9:11] = rng.uniform(-0.35, 0.35, 2) * rng.choice([0.1, 1.0])
        x[11] = rng.uniform(-math.pi, math.pi)
        states.append(x)
        commands.append(np.array([*rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.003, 0.003)]))
    return states, commands


def set_random_neighbours(rng: np.random.Generator, rtas: list[RuntimeAssurance], states: list[np.ndarray]) -> None:
    """Each monitor its own subset of the others (none, some or all), now and then a remote one (a Neighbour)."""
    plain = CheckedNeighbours.of(plain_neighbour(f"{i:02d}", x) for i, x in enumerate(states))
    for i, rta in enumerate(rtas):
        others = [p for j, p in enumerate(plain) if j != i and rng.random() < (0.0, 0.5, 1.0)[(i + len(rtas)) % 3]]
        if rng.random() < 0.3:
            x = states[i]
            others.append(Neighbour("r1", x[6:9] + rng.uniform(-0.7, 0.7, 3), rng.uniform(-0.3, 0.3, 3)))
        rta.set_neighbours(others)


def own_check(rta: RuntimeAssurance, x: np.ndarray, u: np.ndarray) -> RolloutCheck:
    x1 = rta.predict(x, u)
    return rta.check(x1, x1[8], x1[11])


def assert_same(own: RolloutCheck, batched: RolloutCheck | None) -> None:
    assert batched is not None
    assert batched.safe == own.safe
    assert batched.wall == own.wall
    assert batched.room_margin_m == pytest.approx(own.room_margin_m, rel=0, abs=TOLERANCE)
    assert batched.attitude_deg == pytest.approx(own.attitude_deg, rel=0, abs=TOLERANCE)
    if math.isinf(own.separation_m):
        assert batched.separation_m == own.separation_m
    else:
        assert batched.separation_m == pytest.approx(own.separation_m, rel=0, abs=TOLERANCE)


def verdicts(check: RolloutCheck, rta: RuntimeAssurance) -> set[str]:
    """"safe", or every reason the check is not (a wall, the attitude, a neighbour)."""
    bad = {"breach": check.room_margin_m < rta.settings.model_margin_m,
           "attitude": check.attitude_deg > rta.attitude_limit_deg, "separation": check.separation_m < rta.min_distance}
    assert check.safe == (not any(bad.values()))
    return {r for r, b in bad.items() if b} or {"safe"}


@pytest.mark.parametrize("n", [1, 3, 8, 16])
def test_batched_checks_equal_each_blimps_own(n: int) -> None:
    """Random fleets near walls, close together, some steeply tilted: every field of every blimp's check, and every
    verdict (safe, and each reason for not) seen."""
    rng = np.random.default_rng(40 + n)
    rtas = monitors(n)
    batch = FleetRtaCheck(rtas[0])
    seen: set[str] = set()
    for _ in range(60):
        states, commands = random_fleet(rng, n)
        set_random_neighbours(rng, rtas, states)
        for rta, x, u, batched in zip(rtas, states, commands, batch.checks(rtas, states, commands)):
            own = own_check(rta, x, u)
            assert_same(own, batched)
            seen |= verdicts(own, rta)
    assert seen == {"safe", "breach", "attitude", "separation"}


def test_the_batch_does_not_ignore_neighbours() -> None:
    """Two blimps at rest 0.5 m apart mid-room, a third far off: only the pair's checks fail, on their separation,
    each against its own neighbours (the third's list holds no one near)."""
    rtas = monitors(3)
    states = [np.zeros(12) for _ in range(3)]
    states[0][6:9] = (0.0, 0.0, -1.5)
    states[1][6:9] = (0.5, 0.0, -1.5)
    states[2][6:9] = (-2.0, 2.0, -1.5)
    plain = [plain_neighbour(f"{i:02d}", x) for i, x in enumerate(states)]
    rtas[0].set_neighbours([plain[1]])
    rtas[1].set_neighbours([plain[0], plain[2]])
    rtas[2].set_neighbours([])
    commands = [np.zeros(4)] * 3
    checks = FleetRtaCheck(rtas[0]).checks(rtas, states, commands)
    assert [c.safe for c in checks] == [False, False, True]  # type: ignore[union-attr]
    for i in (0, 1):
        assert checks[i].separation_m == pytest.approx(0.5, abs=1e-3)  # type: ignore[union-attr]
        assert checks[i].why(rtas[i].attitude_limit_deg, 0.08).startswith("predicted separation")  # type: ignore[union-attr]
    assert checks[2].separation_m == math.inf  # type: ignore[union-attr]
    for rta, x, u, c in zip(rtas, states, commands, checks):
        assert_same(own_check(rta, x, u), c)


def test_decide_with_the_batched_check_decides_the_same() -> None:
    """Eight blimps over 600 ticks, each in turn rushing at a wall (or a neighbour) and resting mid-room, with faults
    now and then: `decide` handed the batch's check returns the same decisions, engages and releases alike."""
    rng = np.random.default_rng(5)
    n = 8
    alone, together = monitors(n), monitors(n)
    batch = FleetRtaCheck(together[0])
    for k in range(600):
        t = k / RATE
        states, commands = [], []
        for i in range(n):
            x = np.zeros(12)
            rushing = ((k + 37 * min(i, 6)) // 130) % 2 == 0  # 6 and 7 in step
            x[6:9] = (2.0 if rushing else -1.0 + 0.3 * i, -2.4 + 0.65 * i, -1.5)
            x[0] = (0.35 if rushing else 0.0) + rng.normal(0.0, 0.01)
            if i >= 6 and rushing:  # at rest beside each other instead of at the wall
                x[6:9], x[0] = (-2.0, 1.0 + 0.45 * (i - 6), -1.5), 0.0
            x[9:11] = rng.normal(0.0, 0.01, 2)
            states.append(x)
            commands.append(np.array([0.01, 0.0, 0.0, 0.0]) + rng.normal(0.0, 0.002, 4))
        plain = CheckedNeighbours.of(plain_neighbour(f"{i:02d}", x) for i, x in enumerate(states))
        for i in range(n):
            alone[i].set_neighbours(plain.without(f"{i:02d}"))
            together[i].set_neighbours(plain.without(f"{i:02d}"))
        checks = batch.checks(together, states, commands)
        for i in range(n):
            fault = "mocap gap of 60 ms" if (k + 31 * i) % 290 == 0 else ""
            one = alone[i].decide(t, states[i], None if fault else commands[i], fault)
            other = together[i].decide(t, states[i], None if fault else commands[i], fault, checks[i])
            assert other.mode == one.mode and other.switched == one.switched
            np.testing.assert_array_equal(other.u, one.u)
            if math.isnan(one.margin_m):
                assert math.isnan(other.margin_m)
            else:
                assert other.margin_m == pytest.approx(one.margin_m, rel=0, abs=TOLERANCE)
    for a, b in zip(alone, together):
        assert a.counters == b.counters and a.switches == b.switches
        assert a.counters.engagements >= 2 and a.counters.releases >= 1
    reasons = {s.reason for a in alone for s in a.switches if s.mode == RtaMode.BACKUP}
    for kind in ("predicted breach", "predicted separation", "fault: mocap gap"):  # a wall, a neighbour, a fault
        assert any(r.startswith(kind) for r in reasons), kind


def test_a_differing_monitor_or_command_is_checked_alone_and_a_failing_batch_by_every_blimp() -> None:
    """Another rate (another look-ahead) or a non-finite command: no check from the batch (the blimp's `decide`
    checks its own); the others' are still batched. A batch that raises hands every blimp back to its own check."""
    rng = np.random.default_rng(9)
    rtas = [*monitors(2), *monitors(1, rate_hz=50.0), *monitors(1)]
    states, commands = random_fleet(rng, 4)
    commands[3] = np.array([math.nan, 0.0, 0.0, 0.0])
    batch = FleetRtaCheck(rtas[0])
    checks = batch.checks(rtas, states, commands)
    assert checks[2] is None and checks[3] is None
    for i in (0, 1):
        assert_same(own_check(rtas[i], states[i], commands[i]), checks[i])

    def broken(*_args: object) -> list[RolloutCheck]:
        raise RuntimeError("batch bug")

    batch._batch = broken  # type: ignore[method-assign]
    assert batch.checks(rtas, states, commands) == [None] * 4
