"""The emulator with N blimps: the batched plant equals N plants, the batched fans equal N motor boards, the
fleet's rigid bodies and faults, one batched Motive measurement equals the body-by-body one. (The lab emulator
streaming N blimps to real clients, and driving real bridges: tests/e2e/test_lab_emulator_fleet.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.config import SystemConfig, VehicleSettings
from groundstation.emulator.plant import BatchPlant, Plant
from groundstation.model import BatchModel, BlimpModel, Parameters
from groundstation.rotations import GimbalLockError

CONFIG = SystemConfig()


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    x = np.zeros((n, 12))
    x[:, 0:3] = rng.uniform(-0.3, 0.3, (n, 3))
    x[:, 3:6] = rng.uniform(-0.5, 0.5, (n, 3))
    x[:, 6:9] = rng.uniform(-2, 2, (n, 3))
    x[:, 9:12] = rng.uniform(-0.6, 0.6, (n, 3)) * np.array([1, 1, 5])
    return x


# ============================================================================================== the batched model
@pytest.mark.parametrize("net_weight", [0.0, 0.014])
def test_batched_derivative_equals_the_plain_float_one_blimp_by_blimp(net_weight):
    model = BlimpModel(Parameters.from_settings(VehicleSettings(net_weight_n=net_weight)))
    batch = BatchModel(model)
    rng = np.random.default_rng(3)
    for n in (1, 2, 7):
        x = random_states(rng, n)
        u = rng.uniform(-0.05, 0.05, (n, 4))
        xdot = batch.derivative(x, u)
        assert xdot.shape == (n, 12)
        for i in range(n):
            np.testing.assert_allclose(xdot[i], model.derivative(x[i].tolist(), u[i].tolist()), rtol=0, atol=1e-14)
            np.testing.assert_allclose(xdot[i], model.state_derivative_matrix_form(x[i], u[i]), rtol=0, atol=1e-12)


def test_batched_derivative_raises_at_gimbal_lock_like_the_plain_one():
    batch = BatchModel(BlimpModel(VehicleSettings()))
    x = np.zeros((3, 12))
    x[1, 10] = math.pi / 2
    with pytest.raises(GimbalLockError):
        batch.derivative(x, np.zeros((3, 4)))
    x[1, 10] = math.pi / 2 + 0.5  # past the singularity: defined (cos < 0), as in derivative()
    batch.derivative(x, np.zeros((3, 4)))


def plants_and_batch(n: int, vectorised: bool, realism=CONFIG.realism):
    starts = [((0.3 * i, -1.5 * i, -1.0 - 0.1 * i), 0.4 * i) for i in range(n)]
    plants = [Plant(CONFIG.vehicle, realism, p, yaw) for p, yaw in starts]
    return plants, BatchPlant(CONFIG.vehicle, realism, starts, vectorised=vectorised)


@pytest.mark.parametrize("vectorised", [True, False])
@pytest.mark.parametrize("n", [1, 3, 8])
def test_batch_plant_equals_n_independent_plants_over_many_steps(n, vectorised):
    """Different wrenches per blimp, changed every 10 ms (like motor packets), 3000 steps of 1 ms: every state of
    every step equal to the single plants' within 1e-12 (the sums run in another order: rounding only)."""
    plants, batch = plants_and_batch(n, vectorised)
    assert batch.vectorised is vectorised
    rng = np.random.default_rng(n)
    worst = 0.0
    for k in range(3000):
        if k % 10 == 0:
            u = rng.uniform([-0.02, -0.02, -0.04, -1e-3], [0.02, 0.02, 0.01, 1e-3], (n, 4))
            batch.set_wrenches(u)
            for p, ui in zip(plants, u):
                p.set_wrench(ui)
        batch.step(0.001)
        for i, p in enumerate(plants):
            p.step(0.001)
            worst = max(worst, float(np.max(np.abs(batch.state(i) - p.state))))
    assert worst < 1e-12, worst
    assert batch.t == pytest.approx(plants[0].t)
    # the blimps did move, each its own way
    spread = np.ptp(batch.x[:, 3:6], axis=0) if n > 1 else np.abs(batch.x[0, 3:6])
    assert np.all(spread > 1e-3)
    for i, p in enumerate(plants):
        np.testing.assert_allclose(batch.linear_acceleration_body(i), p.linear_acceleration_body(), rtol=0, atol=1e-12)
        assert batch.quaternion(i) == pytest.approx(p.quaternion(), abs=1e-12)


def test_batch_plant_set_wrench_changes_one_blimp_only():
    _, batch = plants_and_batch(3, True, realism=None)
    batch.set_wrench(1, (0.0, 0.0, 0.0, 2e-3))
    for _ in range(500):
        batch.step(0.001)
    wz = batch.x[:, 5]
    assert wz[1] > 1e-3 and wz[0] == 0.0 and wz[2] == 0.0
    with pytest.raises(ValueError):
        batch.set_wrenches([(0.0, 0.0, 0.0, 0.0)])


def test_states_are_replaced_not_mutated():
    """The gondolas' thread reads a blimp's row while the physics steps: a reference it holds must not change."""
    for vectorised in (True, False):
        _, batch = plants_and_batch(2, vectorised)
        batch.set_wrenches([(0.01, 0.0, -0.02, 0.0)] * 2)
        held = batch.states
        before = np.array(held, dtype=float).copy()
        batch.step(0.001)
        assert batch.states is not held
        np.testing.assert_array_equal(np.array(held, dtype=float), before)


def test_fleet_fans_equal_the_motor_boards_stepped_one_by_one():
    """The batched closed-form fan lag gives, at every 1 ms step, the wrench each board integrates itself."""
    from firmware_bridge.shared.mixer import Mixer
    from firmware_bridge.shared.motor_packet import PacketEncoder
    from groundstation.emulator.lab import FleetFans
    from groundstation.emulator.motor_board import MotorBoard

    n, tau = 3, CONFIG.realism.fan_time_constant_s
    boards = [MotorBoard(CONFIG.actuators, tau) for _ in range(n)]
    fans = FleetFans(n, tau)
    for i, b in enumerate(boards):
        b.on_packet = lambda _p, i=i, b=b: fans.report(i, *b.lag_state())
    rng = np.random.default_rng(5)
    encoder, mixer = PacketEncoder(), Mixer()
    worst = 0.0
    for k in range(1, 1500):
        t = k * 1e-3
        for i, b in enumerate(boards):
            if rng.random() < 0.1 + 0.05 * i:  # packets at different times per blimp, mid-step
                t_packet = t - rng.uniform(0.0, 1e-3)
                b.advance(t_packet - b.time_s)
                w = rng.uniform([-0.02, -0.02, -0.05, -1e-3], [0.02, 0.02, 0.0, 1e-3])
                b.feed(encoder.encode(mixer.duties(tuple(w))))
        got = fans.wrenches(np.full(n, t))
        for i, b in enumerate(boards):
            b.advance(t - b.time_s)
            worst = max(worst, float(np.max(np.abs(got[i] - np.array(b.wrench())))))
    assert worst < 1e-12, worst
    assert np.abs(fans.wrenches(np.full(n, 1.5))).max() > 1e-3  # the fans did run
    ideal = FleetFans(1, 0.0)
    ideal.report(0, 0.5, (0.0, 0.0, 0.0, 0.0), (0.01, 0.0, -0.02, 0.0))
    assert ideal.wrenches(np.array([0.6])).tolist() == [[0.01, 0.0, -0.02, 0.0]]  # no lag in ideal realism


def test_motor_board_whole_packet_path_equals_the_byte_parser():
    """A write of one whole packet is taken in one go (what a bridge writes, 150 times a second a blimp): the same
    packets, counters and thrusts as the byte-by-byte parser, on streams of packets, garbage and corrupted packets."""
    import dataclasses
    import random

    from firmware_bridge.shared.mixer import Mixer
    from firmware_bridge.shared.motor_packet import PacketEncoder
    from groundstation.emulator.motor_board import MotorBoard

    rng = random.Random(1)
    from firmware_bridge.shared.settings import ActuatorSettings

    encoders = {None: PacketEncoder(), 7: PacketEncoder(ActuatorSettings(packet_id=7))}
    for trial in range(400):
        packet_id = None if trial % 2 else 7
        whole, byte = MotorBoard(None, 0.05, packet_id=packet_id), MotorBoard(None, 0.05, packet_id=packet_id)
        for _ in range(20):
            r = rng.random()
            enc = encoders[packet_id if rng.random() < 0.9 else (7 if packet_id is None else None)]
            chunk = enc.encode(Mixer().duties((rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02),
                                               rng.uniform(-0.05, 0.0), rng.uniform(-1e-3, 1e-3))))
            if r < 0.2:
                chunk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
            elif r < 0.35:
                broken = bytearray(chunk)
                broken[rng.randrange(1, len(broken))] ^= 1 << rng.randrange(8)
                chunk = bytes(broken)
            assert whole.feed(chunk) == sum(byte.feed(bytes([b])) for b in chunk)
        assert dataclasses.asdict(whole.counters) == dataclasses.asdict(byte.counters)
        assert whole.last_packet == byte.last_packet and whole.target_thrusts() == byte.target_thrusts()


# ============================================================================================== one Motive, N bodies
def test_rigid_bodies_of_a_fleet_single_blimp_and_numeric_ids():
    from groundstation.emulator.lab import rigid_bodies
    from groundstation.fleet import FleetMember, fleet_members

    motive = CONFIG.emulator.motive
    assert rigid_bodies(fleet_members(CONFIG, 1), motive) == [(motive.rigid_body_id, "blimp")]  # as before fleets
    assert rigid_bodies(fleet_members(CONFIG, 3), motive) == [(1, "blimp-01"), (2, "blimp-02"), (3, "blimp-03")]
    mixed = [FleetMember(0, "a", "alpha", (0, 0, 0)), FleetMember(1, "b", "1", (1, 0, 0)), FleetMember(2, "c", "gamma", (2, 0, 0))]
    assert rigid_bodies(mixed, motive) == [(2, "alpha"), (1, "blimp-1"), (3, "gamma")]


def test_a_fault_may_name_a_blimp_but_not_for_shared_frames():
    from firmware_bridge.shared.typed_config import ConfigError
    from groundstation.config import load_config
    from groundstation.emulator.lab import LabEmulator
    from groundstation.fleet import fleet_members

    config = load_config(overrides={"emulator": {"faults": [{"kind": "imu_silent", "blimp": "02"}]}})
    assert config.emulator.faults[0].blimp == "02"
    with pytest.raises(ConfigError, match="blimp"):
        load_config(overrides={"emulator": {"faults": [{"kind": "freeze", "blimp": "02"}]}})
    with pytest.raises(ValueError, match="names blimp '02'"):
        LabEmulator(config, members=fleet_members(config, 1))


def test_batched_motive_measurement_equals_the_body_by_body_one():
    """From three bodies on, a frame's bodies are measured in one numpy pass: ideal, it gives what `_measure` gives
    (to float32 rounding, which both apply); lab realism, the noise has the configured spread."""
    from firmware_bridge.shared.attitude import euler_to_quat
    from groundstation.config import MocapFrameSettings
    from groundstation.emulator.motive import EmulatedBody, MocapPose, MotiveEmulator

    rng = np.random.default_rng(11)
    frame = MocapFrameSettings(long_arm_heading_deg=30.0, origin_ned=(0.4, -0.2, 0.1), body_yaw_deg=15.0)
    poses = [MocapPose(tuple(rng.uniform(-3, 3, 3)), euler_to_quat(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-3, 3)))
             for _ in range(6)]
    bodies = [EmulatedBody(i + 1, f"b{i}", lambda _t: None) for i in range(6)]
    em = MotiveEmulator(CONFIG.emulator.motive, bodies, frame=frame, ideal=True)
    batch = em._measure_batch(bodies, poses)
    for body, pose, (rb, markers) in zip(bodies, poses, batch):
        ref_rb, ref_markers = em._measure(body, pose, False)
        assert rb.id == ref_rb.id and rb.params == 1
        np.testing.assert_allclose(rb.position, ref_rb.position, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(rb.orientation, ref_rb.orientation, rtol=1e-6, atol=1e-7)
        assert [m.id for m in markers] == [m.id for m in ref_markers]
        np.testing.assert_allclose([m.position for m in markers], [m.position for m in ref_markers], rtol=1e-6, atol=1e-7)
    noisy = MotiveEmulator(CONFIG.emulator.motive, bodies, realism=CONFIG.realism, frame=frame)
    errors = []
    for _ in range(400):
        for pose, (rb, _) in zip(poses, noisy._measure_batch(bodies, poses)):
            errors.append(np.array(noisy.motive_frame.position_to_ned(rb.position)) - pose.position)
    assert np.std(errors) == pytest.approx(CONFIG.realism.position_noise_m, rel=0.1)
    assert np.abs(np.mean(errors)) < 3e-5


# ============================================================================================== held until armed
@pytest.mark.parametrize("n", [2, 4])  # the plain-float and the vectorised plant
def test_blimps_are_held_at_their_start_until_their_fans_are_first_commanded(n):
    """A held blimp (emulator.held_until_armed) stays at its start, at rest, while the free ones (0.014 N heavy in
    lab realism) sink; the first non-zero wrench of its fans (its station armed it) releases it for good."""
    from groundstation.emulator.lab import LabEmulator
    from groundstation.fleet import fleet_members

    em = LabEmulator(CONFIG, members=fleet_members(CONFIG, n))
    plant, start = em.plant, np.array(em.plant.states, dtype=float)
    zero = [(0.0, 0.0, 0.0, 0.0)] * n
    armed = [(0.0, 0.0, 0.0, 0.0)] * (n - 1) + [(0.0, 0.0, 1e-4, 0.0)]  # the last blimp's fans now run
    for wrenches in [zero] * 2000 + [armed] + [zero] * 2000:  # 2 s held, then 2 s with the last one released
        plant.set_wrenches(wrenches)
        plant.step(0.001)
        em._hold(wrenches)
    x = np.array(plant.states, dtype=float)
    np.testing.assert_array_equal(x[:-1], start[:-1])  # still held: not a micrometre of sinking
    assert x[-1, 8] - start[-1, 8] > 0.05  # released: it sinks (NED z grows) with the fans off again
    assert em.held == [True] * (n - 1) + [False]
    assert em._imu_truth(0, 0.0).accel_b == (0.0, 0.0, 0.0)  # held: the IMU feels no acceleration
    assert any(em._imu_truth(n - 1, 0.0).accel_b)


def test_free_blimps_sink_from_the_start_without_the_hold():
    import dataclasses

    from groundstation.emulator.lab import LabEmulator
    from groundstation.fleet import fleet_members

    config = dataclasses.replace(CONFIG, emulator=dataclasses.replace(CONFIG.emulator, held_until_armed=False))
    em = LabEmulator(config, members=fleet_members(config, 3))
    start = np.array(em.plant.states, dtype=float)
    zero = [(0.0, 0.0, 0.0, 0.0)] * 3
    for _ in range(2000):
        em.plant.step(0.001)
        em._hold(zero)
    assert (np.array(em.plant.states, dtype=float)[:, 8] - start[:, 8] > 0.05).all()
