"""Several stations, one fleet, without threads or sockets: the margin for a state's age, the staleness rule, the
state's payload, the barrier keeping d + margin, which blimps a shard flies, and the config's errors."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from firmware_bridge.shared.typed_config import ConfigError
from groundstation.config import FleetSharingSettings, SystemConfig, load_config
from groundstation.control.remote_neighbours import (
    RemoteState,
    decode_state,
    encode_state,
    judge,
    lost_margin,
    motion_bound,
)
from groundstation.control.separation import Neighbour, SeparationBarrier
from groundstation.fleet import fleet_members, shard_members

SHARING = FleetSharingSettings(v_max_mps=0.6, a_max_mps2=0.5, stale_s=0.3, drift_m=0.3, lost_share=1.0)
TIMEOUT = 0.25


def test_the_motion_bound_is_the_smaller_of_the_accelerating_and_the_speed_limited_reach():
    # slow: speed x age + a_max age^2 / 2
    assert motion_bound(0.1, 0.2, 0.6, 0.5) == pytest.approx(0.2 * 0.1 + 0.25 * 0.01)
    # fast, old: the speed limit caps it (v_max x age)
    assert motion_bound(2.0, 0.5, 0.6, 0.5) == pytest.approx(1.2)
    assert motion_bound(0.0, 0.5, 0.6, 0.5) == 0.0
    assert motion_bound(-0.05, 0.5, 0.6, 0.5) == 0.0  # a state "from the future" (another station read a newer frame)
    ages = np.linspace(0.0, 1.0, 21)
    bounds = [motion_bound(a, 0.3, 0.6, 0.5) for a in ages]
    assert all(b2 >= b1 for b1, b2 in itertools.pairwise(bounds))  # never shrinks with age


def test_a_random_walk_within_the_bounds_never_leaves_the_margin():
    """Simulated neighbours with |v| <= v_max and |a| <= a_max: their displacement from the published position is
    always within motion_bound(age, |v at publication|)."""
    rng = np.random.default_rng(7)
    dt = 0.005
    for _ in range(200):
        v = rng.uniform(-1, 1, 3)
        v *= rng.uniform(0, SHARING.v_max_mps) / np.linalg.norm(v)
        v0, p = np.linalg.norm(v), np.zeros(3)
        for k in range(1, 121):
            a = rng.uniform(-1, 1, 3)
            a *= SHARING.a_max_mps2 / np.linalg.norm(a)
            v_new = v + a * dt
            if np.linalg.norm(v_new) > SHARING.v_max_mps:
                v_new *= SHARING.v_max_mps / np.linalg.norm(v_new)
            p = p + 0.5 * (v + v_new) * dt  # the velocity linear within a step (exact for a constant acceleration)
            v = v_new
            bound = motion_bound(k * dt, v0, SHARING.v_max_mps, SHARING.a_max_mps2)
            assert np.linalg.norm(p) <= bound + 1e-9


def test_a_fresh_state_keeps_its_velocity_and_gets_the_margin_of_its_age():
    s = RemoteState("03", 100.0, 12000, (1.0, 2.0, -1.5), (0.3, 0.0, 0.0))
    j = judge(s, 100.2, SHARING, TIMEOUT)
    assert not j.lost and j.age_s == pytest.approx(0.2)
    assert tuple(j.neighbour.velocity) == (0.3, 0.0, 0.0) and tuple(j.neighbour.position) == (1.0, 2.0, -1.5)
    assert j.neighbour.margin_m == pytest.approx(0.3 * 0.2 + 0.25 * 0.04)
    assert j.neighbour.share is None  # the fleet's share: that blimp's station avoids too


def test_a_state_older_than_stale_s_is_lost_held_still_with_the_bound_margin_and_the_whole_share():
    s = RemoteState("03", 100.0, 12000, (1.0, 2.0, -1.5), (0.3, 0.0, 0.0))
    assert not judge(s, 100.3, SHARING, TIMEOUT).lost  # at the bound: still fresh
    j = judge(s, 100.31, SHARING, TIMEOUT)
    assert j.lost
    assert tuple(j.neighbour.velocity) == (0.0, 0.0, 0.0) and tuple(j.neighbour.position) == (1.0, 2.0, -1.5)
    assert j.neighbour.margin_m == pytest.approx(lost_margin(SHARING, TIMEOUT)) == pytest.approx(0.6 * 0.55 + 0.3)
    assert j.neighbour.share == 1.0
    # the lost margin covers everything a fresh one could become
    fresh = max(judge(s, 100.0 + a, SHARING, TIMEOUT).neighbour.margin_m for a in np.linspace(0, 0.3, 31))
    assert lost_margin(SHARING, TIMEOUT) > fresh


def test_the_payload_round_trips_and_anything_else_is_refused():
    payload = encode_state(12.5, 1500, (1.0, -2.0, -1.25), (0.1, 0.2, -0.05))
    assert decode_state("02", payload) == RemoteState("02", 12.5, 1500, (1.0, -2.0, -1.25), (0.1, 0.2, -0.05))
    assert decode_state("02", payload[:-1]) is None
    assert decode_state("02", b"\x02" + payload[1:]) is None  # another version
    assert decode_state("02", encode_state(math.nan, 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))) is None
    assert decode_state("02", encode_state(1.0, 1, (0.0, math.inf, 0.0), (0.0, 0.0, 0.0))) is None


def test_the_barrier_keeps_d_plus_the_margin_from_a_remote_neighbour():
    config = SystemConfig()
    d = config.fleet.min_separation_m
    barrier = SeparationBarrier(config.fleet, capacity=2)
    p, v = np.zeros(3), np.zeros(3)
    b_p = np.eye(3, 4)
    barrier.set_neighbours([Neighbour("02", (d + 0.1, 0.0, 0.0), (0.0, 0.0, 0.0)),
                            Neighbour("03", (0.0, d + 0.1, 0.0), (0.0, 0.0, 0.0), margin_m=0.2)])
    rows = {r.name: r for r in barrier.rows(p, v, np.zeros(3), b_p)}
    assert rows["sep_02"].h == pytest.approx((d + 0.1) ** 2 - d ** 2)  # outside d: safe
    assert rows["sep_03"].h == pytest.approx((d + 0.1) ** 2 - (d + 0.2) ** 2)  # inside d + margin: violated
    assert rows["sep_03"].h < 0 < rows["sep_02"].h


def test_a_lost_neighbours_share_is_its_own():
    config = SystemConfig()
    barrier = SeparationBarrier(config.fleet, capacity=1)
    p, v = np.zeros(3), np.array([0.2, 0.0, 0.0])  # approaching it
    at = (2.0, 0.0, 0.0)
    barrier.set_neighbours([Neighbour("03", at, (0.0, 0.0, 0.0))])
    half = barrier.rows(p, v, np.zeros(3), np.eye(3, 4))[0].rhs
    barrier.set_neighbours([Neighbour("03", at, (0.0, 0.0, 0.0), share=1.0)])
    whole = barrier.rows(p, v, np.zeros(3), np.eye(3, 4))[0].rhs
    assert whole == pytest.approx(2 * half)


def manifest(shard: str = "a") -> dict:
    blimps = [{"id": f"0{i}", "shard": "a" if i <= 2 else "b"} for i in range(1, 5)]
    return {"fleet": {"blimps": blimps, "shard": shard}}


def test_a_shard_flies_its_blimps_of_the_manifest_and_hears_of_the_rest():
    config = load_config(overrides=manifest("b"))
    own, remote = shard_members(config, fleet_members(config))
    assert [m.id for m in own] == ["03", "04"] and [m.id for m in remote] == ["01", "02"]
    assert [m.index for m in own] == [2, 3]  # places in the whole fleet (its formation, a swap's goal)
    everyone = dataclasses.replace(config, fleet=dataclasses.replace(config.fleet, shard=""))
    assert shard_members(everyone, fleet_members(everyone))[1] == []


def test_a_shard_that_is_none_of_the_manifests_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r'fleet\.shard: expected one of the shards of fleet\.blimps \(a, b\), got "c"'):
        load_config(overrides=manifest("c"))
    with pytest.raises(ConfigError, match=r"fleet\.sharing\.stale_s"):
        load_config(overrides={"fleet": {"sharing": {"stale_s": 0}}})
