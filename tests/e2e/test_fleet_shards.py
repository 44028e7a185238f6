"""Several stations, one fleet, end to end: two `groundstation fly --fleet` processes (fleet.shard a and b), one Zenoh
router with mutual TLS, the lab emulator and a real `firmware-bridge` per blimp, across network namespaces (station
a, station b and the bridges each on a machine of their own, joined only through the router's namespace, where the
emulated Motive serves them too); where namespaces cannot be made (not root), the same on 127.0.0.1.

- a 2 x 2 grid swaps places along its diagonals: every crossing pair is one blimp of each station, so only the
  states the stations share through the router keep them apart (the closest approach from both stations' logs);
- station b is killed (SIGKILL: nothing closes) mid-flight: its bridges stop their fans within command_timeout_s,
  station a declares b's blimps lost, keeps flying and lands, and stays clear of their last known positions.

The 4 + 4 version is tests/support/demo_shards.py (docs/results.md): on this shared 2-core machine it is a benchmark, not a
suite test.
"""

from __future__ import annotations

import datetime
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from netlab import NetLab
from shards_lab import MACHINES, ShardedLab, events, min_distance, positions, shard_plan, statuses_lost

from groundstation.config import SystemConfig
from groundstation.logs.reader import read_records
from groundstation.records import EventKind, SafetyState, TickRecord

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]
DEFAULTS = SystemConfig()
D = DEFAULTS.fleet.min_separation_m
HELD = re.compile(r"neighbour (\d+) lost: .* held at NED \[([-\d.]+), ([-\d.]+), ([-\d.]+)\]")


@pytest.fixture
def machines():
    """A NetLab of MACHINES (removed on every path), or None (127.0.0.1) where namespaces cannot be made."""
    net = NetLab(MACHINES)
    try:
        try:
            net.create()
        except subprocess.CalledProcessError:
            net.close()
            yield None
            return
        yield net
    finally:
        net.close()


def landed(result: dict) -> list[str]:
    return [b["id"] for b in result.get("blimps", []) if b["final_state"] == SafetyState.DISARMED and b["flown"]]


def test_two_stations_swap_a_grid_across_their_shards_and_keep_the_separation(tmp_path, machines):
    lab = ShardedLab(tmp_path, shard_plan(4), net=machines)
    try:
        lab.start()
        results = lab.wait_done(240)
    finally:
        lab.close()
    assert landed(results["a"]) == ["01", "02"], results["a"]
    assert landed(results["b"]) == ["03", "04"], results["b"]
    distance, pair = min_distance(lab.member_logs())
    # the barrier keeps d = 0.8 m on the estimates; the last line aborts below breach_m (0.55 m)
    assert distance > D - 0.1, (distance, pair)
    for blimp, log in lab.member_logs().items():
        _t, p, _air = positions(log)
        goal = -np.array(p[0][:2])  # the slot point-reflected through the grid's centre (0, 0)
        end = _last_flying_position(log)  # at the end of the swap's hover, before the landing lets it drift
        assert np.linalg.norm(end[:2] - goal) < 0.3, (blimp, end, goal)  # it got there
        lost = [r for _, r in events(log, EventKind.SEPARATION) if "lost" in r]
        assert len(lost) <= 4, (blimp, lost)  # the other station's states kept coming
        # Two statuses lost in a row abort the flight (safety.bridge_lost_s 0.5 s, a status every 0.2 s). The router
        # forwarding them with a 100 us drop wait lost 0-3 of each blimp's ~144 (one flight of four aborted).
        assert statuses_lost(log) <= 1, (blimp, statuses_lost(log))


def test_a_killed_station_stops_its_blimps_and_the_other_keeps_flying_clear_of_them(tmp_path, machines):
    """One blimp each. Station b is killed while both hover before the swap: station a's blimp then flies at the
    place b's blimp was last seen (its goal), and the barrier (d plus the lost margin) holds it off that place."""
    lab = ShardedLab(tmp_path, shard_plan(2), net=machines)
    try:
        lab.start()
        lab.wait_transition("02", SafetyState.FLYING, 90)
        lab.wait_transition("01", SafetyState.FLYING, 30)
        killed = datetime.datetime.now()
        lab.stations["b"].proc.send_signal(signal.SIGKILL)
        results = lab.wait_done(120)
    finally:
        lab.close()
    assert landed(results["a"]) == ["01"], results["a"]  # station a flew on and landed
    timeout = DEFAULTS.bridge.command_timeout_s
    for blimp in ("02",):
        stopped = _failsafe_time(tmp_path / f"bridge-{blimp}.log", killed)
        assert stopped is not None, blimp
        assert 0 <= (stopped - killed).total_seconds() < timeout + 0.25, (blimp, killed, stopped)
    for blimp in ("01",):
        log = lab.member_logs()[blimp]
        held = {m.group(1): (float(m.group(2)), float(m.group(3)), float(m.group(4)), t)
                for t, r in events(log, EventKind.SEPARATION) if (m := HELD.search(r))}
        assert set(held) == {"02"}, held
        t, p, air = positions(log)
        for other, (x, y, z, t_lost) in held.items():
            after = air & (t > t_lost)
            assert after.sum() > 100, (blimp, other)
            closest = float(np.min(np.linalg.norm(p[after] - np.array([x, y, z]), axis=1)))
            assert closest > D - 0.1, (blimp, other, closest)


def _last_flying_position(log: Path) -> np.ndarray:
    """The estimated NED position of the blimp's last tick while flying its trajectory."""
    flying = [r.state for _, r in read_records(log, [TickRecord])
              if isinstance(r, TickRecord) and r.safety == SafetyState.FLYING and r.state]
    return np.array(flying[-1][6:9], dtype=float)


def _failsafe_time(log: Path, since: datetime.datetime) -> datetime.datetime | None:
    """When the bridge first zeroed its fans after `since` (`failsafe: timeout`, or `failsafe: groundstation_lost`
    when the station's liveliness token went first; its log's local wall clock, as `datetime.now()`, in ms)."""
    for line in log.read_text().splitlines():
        if "failsafe: " in line:
            t = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
            if t >= since - datetime.timedelta(milliseconds=1):
                return t
    return None
