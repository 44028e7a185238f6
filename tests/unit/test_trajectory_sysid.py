"""The identification trajectories: swing (steps at hover, then free ringing) and sysid (a multi-sine)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.config import load_config
from groundstation.records import TrajectoryKind
from groundstation.trajectory import Sysid, make_trajectory

START = np.array([0.5, -0.2, -1.0])


def _sampled(kind: str, dt: float = 0.01):
    config = load_config()
    trajectory = make_trajectory(TrajectoryKind(kind), config.trajectories, START, 0.3)
    ts = np.arange(0.0, trajectory.duration + 1.0, dt)
    refs = [trajectory(t) for t in ts]
    return config, trajectory, ts, refs


@pytest.mark.parametrize("kind", ["swing", "sysid"])
def test_derivatives_match_finite_differences_and_the_reference_starts_and_ends_at_rest(kind):
    _, _, ts, refs = _sampled(kind)
    y = np.array([r.y for r in refs])
    y_dot = np.array([r.y_dot for r in refs])
    y_ddot = np.array([r.y_ddot for r in refs])
    dt = ts[1] - ts[0]
    # Central differences: within what their truncation error allows at this step (tolerance stated per order).
    assert np.abs(np.gradient(y, dt, axis=0) - y_dot)[2:-2].max() < 2e-4
    assert np.abs(np.gradient(y_dot, dt, axis=0) - y_ddot)[2:-2].max() < 2e-2
    assert np.allclose(y[0], [*START, 0.3]) and np.allclose(y[-1], [*START, 0.3])
    assert np.allclose(y_dot[0], 0.0) and np.allclose(y_dot[-1], 0.0)
    assert refs[0].phase == "track" and refs[-1].phase == "done"


def test_swing_steps_out_and_back_on_x_then_y_and_holds_between():
    config, trajectory, ts, refs = _sampled("swing")
    s = config.trajectories.swing
    offsets = np.array([r.y[:3] for r in refs]) - START
    assert np.isclose(offsets[:, 0].max(), s.step_m) and np.isclose(offsets[:, 1].max(), s.step_m)
    assert np.allclose(offsets[:, 2], 0.0)
    # During each ring the reference stands still.
    leg = s.step_s + s.ring_s
    for i in range(4):
        ring = (ts > s.hold_s + i * leg + s.step_s + 0.01) & (ts < s.hold_s + (i + 1) * leg - 0.01)
        assert np.allclose([refs[k].y_dot for k in np.flatnonzero(ring)], 0.0)
    assert math.isclose(trajectory.duration, s.hold_s + 4 * leg + s.settle_s)


def test_sysid_excites_every_axis_on_its_own_frequencies_within_the_peaks():
    config, trajectory, ts, refs = _sampled("sysid")
    s = config.trajectories.sysid
    assert isinstance(trajectory, Sysid)
    offsets = np.array([r.y for r in refs]) - np.array([*START, 0.3])
    acc = np.array([r.y_ddot for r in refs])
    peaks = (s.amplitude_m, s.amplitude_m, s.amplitude_z_m, math.radians(s.amplitude_yaw_deg))
    for axis, peak in enumerate(peaks):
        assert np.abs(offsets[:, axis]).max() <= peak
        assert np.abs(offsets[:, axis]).max() > 0.1 * peak  # excited, not flat
    # The acceleration bound holds away from the fades (which add their own curvature).
    inside = (ts > s.ramp_s) & (ts < s.duration_s - s.ramp_s)
    assert np.abs(acc[inside, :2]).max() <= s.accel_mps2 + 1e-9
    omegas = [{round(w, 9) for w, _, _ in comps} for comps in trajectory.components]
    for a in range(4):
        assert omegas[a]
        assert all(s.min_frequency_hz * 2 * math.pi - 1e-9 <= w <= s.max_frequency_hz * 2 * math.pi + 1e-9 for w in omegas[a])
        for b in range(a + 1, 4):
            assert not omegas[a] & omegas[b]
