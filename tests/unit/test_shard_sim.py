"""The barrier across stations in lock-step simulation (groundstation.analysis.shard_sim): shared states two frames
old, judged on the frame clock with their margin, keep a swap across the shards apart; a dead station's blimps,
held where they were last seen with the lost margin, are kept clear of."""

from __future__ import annotations

import numpy as np

from groundstation.analysis.shard_sim import simulate_shards
from groundstation.config import load_config
from groundstation.fleet import closest_approach

SHORT = {"trajectories": {"swap": {"hold_s": 1.0, "move_s": 20.0, "settle_s": 3.0}, "line": {"settle_s": 1.0}}}
CONFIG = load_config(overrides=SHORT)
D = CONFIG.fleet.min_separation_m


def test_a_swap_across_two_shards_with_states_two_frames_old_keeps_the_separation_and_gets_there():
    result = simulate_shards(CONFIG, 4, [0, 0, 1, 1], delay_ticks=2)
    closest = closest_approach(result.t, result.positions, result.ids)
    assert closest is not None and closest.distance_m > D - 0.05, closest
    start, end = result.positions[0, :, :2], result.positions[-1, :, :2]
    assert np.all(np.linalg.norm(end + start, axis=1) < 0.15), end  # each at its slot reflected through the centre


def test_the_blimps_of_a_dead_station_are_kept_clear_of_where_they_were_last_seen():
    """The line moves the grid along +x: 01 and 02 fly straight at the places 03 and 04 were when their station
    died; the lost margin (0.63 m) holds them off."""
    result = simulate_shards(CONFIG, 4, [0, 0, 1, 1], trajectory="line", speed=4.0, kill_at_s=3.5)
    assert set(result.held) == {"03", "04"}
    after = result.t > 3.5
    for i in (0, 1):
        for where in result.held.values():
            gap = np.linalg.norm(result.positions[after, i] - where, axis=1)
            assert gap.min() > D, (result.ids[i], gap.min())
    moved = result.positions[-1, 0, 0] - result.positions[0, 0, 0]
    assert moved > 0.3  # it did fly on, up to the margin
