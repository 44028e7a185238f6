"""Thrust tables, the mixer and its envelope: exact inverse, exact envelope, direction-keeping saturation."""

from __future__ import annotations

import math
import random

import pytest

from firmware_bridge.shared.mixer import Mixer, MixerError, wrench_from_fan_thrusts
from firmware_bridge.shared.settings import ActuatorSettings, ThrustTableSettings
from firmware_bridge.shared.thrust import ThrustTable

G = 9.8e-3


@pytest.fixture(scope="module")
def mixer() -> Mixer:
    return Mixer(ActuatorSettings())


# ----------------------------------------------------------------------------- thrust tables
def test_table_points_and_interpolation(mixer):
    h, v = mixer.horizontal, mixer.vertical
    assert h.thrust(0.0) == 0.0
    assert h.thrust(1.0) == pytest.approx(6.06 * G)
    assert h.thrust(0.25) == pytest.approx((0.33 + 0.5 * (0.771 - 0.33)) * G)
    assert v.thrust(-1.0) == pytest.approx(-1.87 * G)
    assert v.thrust(-0.3) == pytest.approx((-0.11 + 0.5 * (-0.551 + 0.11)) * G)
    assert v.max_thrust == pytest.approx(4.63 * G) and v.min_thrust == pytest.approx(-1.87 * G)
    # clamping at the ends; a one-way fan makes nothing in reverse
    assert h.thrust(1.7) == h.max_thrust and h.thrust(-0.5) == 0.0
    assert v.thrust(-3.0) == v.min_thrust


def test_table_inverse_round_trip(mixer):
    rng = random.Random(4)
    for table in (mixer.horizontal, mixer.vertical):
        for _ in range(500):
            d = rng.uniform(table.min_duty, table.max_duty)
            assert table.duty(table.thrust(d)) == pytest.approx(d, abs=1e-12)
        assert table.duty(0.0) == 0.0
        assert table.duty(10.0) == table.max_duty
        assert table.duty(-10.0) == (table.min_duty if table.reversible else 0.0)


def test_table_flat_stretch_takes_least_effort():
    t = ThrustTable.from_settings(ThrustTableSettings(duty=(0.0, 0.2, 0.5, 1.0), thrust_g=(0.0, 1.0, 1.0, 2.0)), 1.0)
    assert t.duty(1.0) == pytest.approx(0.2)
    assert t.duty(1.5) == pytest.approx(0.75)
    top = ThrustTable.from_settings(ThrustTableSettings(duty=(0.0, 0.5, 1.0), thrust_g=(0.0, 2.0, 2.0)), 1.0)
    assert top.duty(2.0) == pytest.approx(0.5) and top.duty(5.0) == pytest.approx(0.5)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_table_rejects_non_finite(mixer, bad):
    with pytest.raises(ValueError):
        mixer.horizontal.thrust(bad)
    with pytest.raises(ValueError):
        mixer.vertical.duty(bad)


# ----------------------------------------------------------------------------- mixer
def random_wrench(rng: random.Random, scale: float = 1.0):
    return (
        rng.uniform(-0.09, 0.09) * scale,
        rng.uniform(-0.09, 0.09) * scale,
        rng.uniform(-0.1, 0.05) * scale,
        rng.uniform(-2e-3, 2e-3) * scale,
    )


def test_gt_mab_limits(mixer):
    # gt-mab.md section 2: fz in [-0.0908, +0.0366] N, fans 0.0594 N horizontal
    assert mixer.fan_max[0] == pytest.approx(0.0594, abs=1e-4)
    assert -2 * mixer.fan_max[4] == pytest.approx(-0.0908, abs=1e-4)
    assert -2 * mixer.fan_min[4] == pytest.approx(0.0366, abs=1e-4)


def test_mixer_is_exactly_inverted(mixer):
    rng = random.Random(1)
    for _ in range(2000):
        w = random_wrench(rng, 3.0)
        f = mixer.fan_thrusts(w)
        assert min(f[:4]) >= 0.0  # one-way fans never asked to pull
        back = wrench_from_fan_thrusts(f, mixer.fan_spacing_m)
        assert back == pytest.approx(w, abs=1e-15)


def test_axis_examples(mixer):
    s = math.sqrt(2) / 2
    f = mixer.fan_thrusts((0.01, 0.0, 0.0, 0.0))
    assert f == pytest.approx((0, s * 0.01, s * 0.01, 0, 0, 0))
    f = mixer.fan_thrusts((0.0, -0.01, 0.0, 0.0))
    assert f == pytest.approx((0, 0, s * 0.01, s * 0.01, 0, 0))
    f = mixer.fan_thrusts((0.0, 0.0, 0.0, -1e-4))
    assert f == pytest.approx((0, 2e-4 / 0.053, 0, 2e-4 / 0.053, 0, 0))
    # downward thrust goes to the reversed vertical fans (not dropped, as open-blimp's positive_only did)
    r = mixer.mix((0.0, 0.0, 0.02, 0.0))
    assert r.thrusts[4] == r.thrusts[5] == pytest.approx(-0.01)
    assert r.duties[4] < 0 and r.duties[5] < 0
    assert not r.saturated


def test_mix_does_not_mutate_its_input(mixer):
    w = [0.5, -0.3, 0.2, 0.01]
    before = list(w)
    mixer.mix(w)
    mixer.fan_thrusts(w)
    assert w == before


@pytest.mark.parametrize("bad", [(math.nan, 0, 0, 0), (0, 0, math.inf, 0), (0, 0, 0), (0, 0, 0, 0, 0), ("a", 0, 0, 0), None])
def test_mixer_rejects_bad_wrench(mixer, bad):
    with pytest.raises(MixerError):
        mixer.mix(bad)


def test_saturation_keeps_direction_and_respects_tables(mixer):
    rng = random.Random(2)
    n_saturated = 0
    for _ in range(3000):
        w = random_wrench(rng, rng.choice([0.3, 1.0, 5.0, 50.0]))
        r = mixer.mix(w)
        for f, lo, hi in zip(r.thrusts, mixer.fan_min, mixer.fan_max):
            assert lo - 1e-15 <= f <= hi + 1e-15
        for a, b in zip(r.applied, w):
            assert a == pytest.approx(r.scale * b, abs=1e-18)
        assert 0 < r.scale <= 1
        assert wrench_from_fan_thrusts(r.thrusts, mixer.fan_spacing_m) == pytest.approx(r.applied, abs=1e-12)
        assert mixer.envelope.contains(r.applied, tol=1e-12)
        if r.saturated:
            n_saturated += 1
            # the scale is the largest possible: some fan sits at its limit
            at_limit = [abs(f - hi) < 1e-12 or abs(f - lo) < 1e-12 for f, lo, hi in zip(r.thrusts, mixer.fan_min, mixer.fan_max)]
            assert any(at_limit)
            assert not mixer.envelope.contains([c * 1.001 for c in r.applied])
        else:
            assert r.applied == w
    assert n_saturated > 500


# ----------------------------------------------------------------------------- envelope
def test_envelope_is_exactly_the_unsaturated_set(mixer):
    env = mixer.envelope
    rng = random.Random(3)
    inside = outside = 0
    for _ in range(20000):
        w = random_wrench(rng, 1.0)
        f = mixer.fan_thrusts(w)
        fans_ok = all(lo <= x <= hi for x, lo, hi in zip(f, mixer.fan_min, mixer.fan_max))
        assert env.contains(w, tol=0.0) == fans_ok, w
        inside += fans_ok
        outside += not fans_ok
    assert inside > 2000 and outside > 2000
    assert len(env.rows) == len(env.bounds) == len(env.labels) == 18


def test_envelope_rows_are_not_redundant(mixer):
    np = pytest.importorskip("numpy")
    linprog = pytest.importorskip("scipy.optimize").linprog
    a = np.array(mixer.envelope.rows)
    b = np.array(mixer.envelope.bounds)
    for i in range(len(a)):
        keep = np.arange(len(a)) != i
        res = linprog(-a[i], A_ub=a[keep], b_ub=b[keep], bounds=[(None, None)] * 4)
        # without row i, the LP can exceed row i's bound (or is unbounded): row i cuts the polytope
        assert res.status == 3 or -res.fun > b[i] + 1e-9, mixer.envelope.labels[i]


def test_envelope_margin(mixer):
    env = mixer.envelope.scaled(0.8)
    w = (0.0, 0.0, -0.085, 0.0)
    assert mixer.envelope.contains(w) and not env.contains(w)
    with pytest.raises(ValueError):
        mixer.envelope.scaled(0.0)
