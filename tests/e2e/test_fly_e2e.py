"""`groundstation fly --emulator` end to end: real processes, NatNet over UDP, Zenoh, a real bridge on ptys.

Each trajectory is flown time-scaled (so the suite stays short); its tracking error must stay within a bound
derived from the lock-step simulation of the same flight (same realism, rate and speed), with no deadline misses
at 100 Hz and a log that reads back.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from flight_harness import fly

from groundstation.analysis.report import build_report
from groundstation.analysis.sim import simulate
from groundstation.records import SafetyState

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

FLIGHTS = [
    ("line", 4.0, {"trajectories": {"line": {"settle_s": 2.0}}}),
    ("helix", 2.0, {"trajectories": {"helix": {"settle_s": 2.0}}}),
    ("sawtooth", 8.0, {"trajectories": {"sawtooth": {"settle_s": 0.0}}}),
]


def flying_errors(run) -> np.ndarray:
    ticks = [t for t in run.ticks() if t.safety == SafetyState.FLYING]
    assert ticks and all(t.error is not None for t in ticks), "no tick while flying"
    return np.array([np.linalg.norm(t.error[:3]) for t in ticks])


@pytest.mark.parametrize("trajectory, speed, overlay", FLIGHTS)
def test_fly_each_trajectory_against_the_emulator(tmp_path, trajectory, speed, overlay):
    run = fly(tmp_path, "--trajectory", trajectory, "--speed", str(speed), "--rate", "100", overlay=overlay)
    t_exit = time.monotonic()
    assert run.returncode == 0, run.stdout[-3000:]
    assert "landed" in run.stdout
    assert "Latency per stage" in run.stdout  # fly prints the report at the end, not a "report: <error>" line
    assert not any(line.startswith("report: ") for line in run.stdout.splitlines())
    states = [e.state for e in run.transitions()]
    assert states[:3] == [SafetyState.ARMED, SafetyState.FLYING, SafetyState.LANDING]
    assert states[-1] == SafetyState.DISARMED
    # The station stops its children before it closes its session: closed first, the bridge and the emulator kept
    # reconnecting over quic/ and each was killed after stop_all's 5 s (10.8 s from landed to exit; now ~1 s).
    assert t_exit - run.transitions()[-1].t < 5.0, t_exit - run.transitions()[-1].t
    errors = flying_errors(run)
    from firmware_bridge.shared.typed_config import build
    from groundstation.config import SystemConfig

    config = build(SystemConfig, overlay)
    sim = simulate(config, controller="fbl-cbf", trajectory=trajectory, speed=speed, rate_hz=100, realism="lab").metrics()
    bound = 1.5 * sim["mean_position_error_m"] + 0.02
    assert errors.mean() < bound, (errors.mean(), sim["mean_position_error_m"])
    record = run.deadline()
    deadline = run.deadline_summary()
    # Whole-VM pauses of 40-140 ms (flight_harness.TEST_DEADLINE_STREAK says why) cost 4-14 releases each: allow a
    # few such episodes. A landed flight already bounds the streak; a loop that is slow every tick still fails here.
    assert deadline.deadline_misses <= max(15, deadline.releases // 100), deadline
    # Our own tick leaves a third of the interval at p99 (the deadline is the whole interval, loop.deadline_fraction).
    # Measured at 120 Hz: 4.4-4.5 ms (53-54 % of the period) on the quiet CI machine, 1.8-2.8 ms with a busy loop on
    # each core (docs/timing.md: this VM runs the tick faster when it is busy).
    assert deadline.compute_us["p99"] < 2 / 3 * deadline.period_us, deadline
    # Startup objects are frozen out of the collector (gc_pauses.py): no full collection stalls the loop.
    assert record.gc["frozen_objects"] > 10_000 and record.gc["longest_s"] < 0.05, record.gc
    report = build_report(run.log)  # the log reads back into a report
    assert report is not None
    if trajectory == "line":  # replay: the estimator and controller on the logged inputs reproduce the flight
        from groundstation.analysis.replay import replay

        again = replay(run.log)
        assert again.controlled > 500
        assert again.state_error_max < 1e-9 and again.command_error_max < 1e-9
        other = replay(run.log, controller="lqr")
        assert other.command_error_max > 1e-3  # a different controller commands differently on the same inputs


def test_replay_refuses_a_log_without_inputs(tmp_path):
    import subprocess
    import sys

    from groundstation.analysis.replay import replay

    log = tmp_path / "sim.mcap"
    subprocess.run([sys.executable, "-m", "groundstation", "sim", "--trajectory", "line", "--rate", "20", "--duration", "2",
                    "--log", str(log)], check=True, capture_output=True)
    with pytest.raises(ValueError, match="no mocap records"):
        replay(log)
