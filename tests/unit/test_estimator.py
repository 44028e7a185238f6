"""Estimator: latency compensation, ride-through of untracked and bad samples, IMU fallback, unwrapped yaw."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from groundstation.config import EstimatorSettings, VehicleSettings
from groundstation.emulator.plant import Plant
from groundstation.estimator import ImuMeasurement, MocapMeasurement, StateEstimator
from groundstation.rotations import euler_to_quat, quat_from_rotation_vector, quat_multiply, wrap_pi

SETTINGS = EstimatorSettings()


def fly(duration=6.0, latency=0.0055, imu=True, drop=None, spike_at=None, seed=0, yaw_rate=0.0, bias=(0.005, -0.004, 0.002)):
    """A swinging, drifting plant observed by noisy delayed mocap and a biased gyro; returns (errors, estimator)."""
    rng = np.random.default_rng(seed)
    plant = Plant(VehicleSettings(), None, (0, 0, -1), 0.0)
    plant.x[9] = math.radians(4)     # a roll swing
    plant.x[0] = 0.1                 # drifting forward
    plant.x[5] = yaw_rate
    est = StateEstimator(SETTINGS)
    dt = 0.001
    pending = []
    errors = []
    for step in range(int(duration / dt)):
        t = step * dt
        if step % 8 == 0:  # ~120 Hz mocap
            tracked = not (drop and drop[0] <= t < drop[1])
            pos = np.array(plant.x[6:9]) + rng.normal(0, 3e-4, 3)
            if spike_at is not None and abs(t - spike_at) < 0.5 * dt:
                pos = pos + np.array([0.5, 0.0, 0.0])
            q = quat_multiply(plant.quaternion(), quat_from_rotation_vector(rng.normal(0, math.radians(0.05), 3)))
            pending.append((t + latency, MocapMeasurement(t, tuple(pos), tuple(q), tracked)))
        if imu and step % 10 == 0:
            est.add_imu(ImuMeasurement(t, tuple(plant.body_rates() + np.array(bias) + rng.normal(0, 0.002, 3))))
        for item in [p for p in pending if p[0] <= t]:
            est.add_mocap(item[1])
            pending.remove(item)
        if step % 10 == 0 and t > 1.0:
            e = est.estimate(t)
            truth = plant.state
            diff = e.x - truth
            diff[11] = wrap_pi(diff[11])
            errors.append((t, diff, e))
        plant.step(dt)
    return errors, est


def rms(errors, sl):
    return float(np.sqrt(np.mean([np.sum(d[sl] ** 2) for _, d, _ in errors])))


def test_tracks_position_velocity_attitude_and_rates():
    errors, _est = fly()
    assert rms(errors, slice(6, 9)) < 2e-3          # m
    assert rms(errors, slice(0, 3)) < 0.02          # m/s, body frame
    assert rms(errors, slice(9, 12)) < math.radians(0.2)
    assert rms(errors, slice(3, 6)) < 0.01          # rad/s: gyro minus the estimated bias
    assert all(e.rates_source == "imu" for _, _, e in errors)


def test_latency_is_compensated():
    """With 30 ms of mocap latency, predicting to the tick keeps the attitude error small while the blimp swings."""
    comp, _ = fly(latency=0.03)
    assert rms(comp, slice(9, 11)) < math.radians(0.25)
    assert rms(comp, slice(6, 9)) < 4e-3


def test_rides_through_half_a_second_of_lost_tracking():
    errors, est = fly(drop=(2.0, 2.5))
    during = [x for x in errors if 2.05 < x[0] < 2.5]
    assert during and all(e.coasting for _, _, e in during)
    assert max(np.linalg.norm(d[6:9]) for _, d, _ in during) < 0.02
    assert max(abs(d[9]) for _, d, _ in during) < math.radians(0.5)  # attitude carried by the gyro
    after = [x for x in errors if x[0] > 2.7]
    assert rms(after, slice(6, 9)) < 2e-3
    assert est.counts["untracked"] > 50


def test_single_bad_sample_is_rejected():
    errors, est = fly(spike_at=3.0)
    assert est.counts["rejected"] == 1
    assert max(np.linalg.norm(d[6:9]) for _, d, _ in errors) < 0.01


def test_falls_back_to_mocap_rates_without_imu_and_says_so():
    errors, _ = fly(imu=False)
    assert all(e.rates_source == "mocap" for _, _, e in errors)
    assert rms(errors, slice(3, 5)) < 0.045  # differentiated mocap attitude: noisier and lagged, still usable


def test_yaw_is_continuous_through_pi():
    errors, _ = fly(duration=8.0, yaw_rate=1.0)
    yaws = [e.x[11] for _, _, e in errors]
    assert max(abs(b - a) for a, b in itertools.pairwise(yaws)) < 0.1
    assert yaws[-1] - yaws[0] > 3.5  # through +-pi without a jump


def test_jump_that_persists_reinitialises():
    est = StateEstimator(SETTINGS)
    q = tuple(euler_to_quat(0, 0, 0))
    for k in range(20):
        est.add_mocap(MocapMeasurement(k * 0.01, (0.0, 0.0, -1.0), q))
    for k in range(20, 30):  # the blimp was really moved (a re-seated rigid body): after 3 rejections, accept
        est.add_mocap(MocapMeasurement(k * 0.01, (1.0, 0.0, -1.0), q))
    assert est.counts["reinitialised"] == 1
    assert est.estimate(0.3).x[6] == pytest.approx(1.0, abs=1e-3)
