"""The emulator with N blimps: the batched plant equals N plants, one Motive frame carries every blimp, and a lab
emulator process with three blimps drives three real `firmware-bridge` processes, each on its own ptys and keys."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from groundstation.config import SystemConfig, VehicleSettings, load_config
from groundstation.emulator.plant import BatchPlant, Plant
from groundstation.model import BatchModel, BlimpModel, Parameters
from groundstation.rotations import GimbalLockError

CONFIG = SystemConfig()
INSECURE = load_config(overrides={"link": {"security": "insecure"}}).link  # tests not about the secured link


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


def run_lab_with_clients(config, members, seconds: float, names: list[str]):
    """A LabEmulator in this process and the station's NatNet clients: one that selects nothing (every body of
    every frame) and one per rigid-body name. Returns (emulator, frames, per-name samples, model definitions)."""
    import asyncio
    import dataclasses

    from groundstation.emulator.lab import LabEmulator, free_udp_port
    from groundstation.natnet.client import NatNetClient

    async def main():
        em = LabEmulator(config, members=members, command_port=0, data_port=free_udp_port())
        ready = asyncio.Event()
        task = asyncio.create_task(em.run(on_ready=lambda _info: ready.set()))
        await asyncio.wait_for(ready.wait(), 20)
        settings = dataclasses.replace(config.natnet, command_port=em.motive.command_port, data_port=em.motive.data_port,
                                       server_address="127.0.0.1", local_address="127.0.0.1")
        frames: list = []
        everything = NatNetClient(settings, None, on_frame=lambda f, _t: frames.append(f))
        per_name = {name: NatNetClient(settings, name) for name in names}
        samples: dict[str, list] = {name: [] for name in names}
        for name, c in per_name.items():
            c.on_sample = samples[name].append
        clients = [everything, *per_name.values()]
        try:
            for c in clients:
                await c.start()
            await asyncio.sleep(seconds)
            defs = everything.model_definitions
        finally:
            for c in clients:
                await c.stop()
            em.stop()
            await asyncio.wait_for(task, 10)
        return em, frames, samples, defs, everything

    return asyncio.run(main())


@pytest.mark.e2e
def test_one_motive_stream_carries_every_blimp_in_every_frame():
    """Five blimps in a line, ideal realism (no noise): the station's NatNet client decodes all five rigid bodies
    from each frame, with the ids and names of the model definitions, at their formation slots; a client that
    asks for one blimp by name gets that blimp's pose."""
    from groundstation.config import load_config
    from groundstation.fleet import fleet_members

    config = load_config(overrides={"emulator": {"realism": "ideal", "start_ned": [0.5, 0.2, -1.2]},
                                    "fleet": {"formation": "line", "spacing_m": 1.5}})
    members = fleet_members(config, 5)
    em, frames, samples, defs, client = run_lab_with_clients(config, members, 1.5, ["blimp-02", "blimp-05"])
    assert defs is not None
    assert [(rb.id, rb.name) for rb in defs.rigid_bodies] == [(i, f"blimp-{i:02d}") for i in range(1, 6)]
    assert len(frames) > 60  # ~1.3 s of 120 Hz after the clients connected
    for f in frames:
        assert [rb.id for rb in f.rigid_bodies] == [1, 2, 3, 4, 5]
    last = frames[-1]
    for m, rb in zip(members, last.rigid_bodies):
        assert rb.tracking_valid
        ned = client.frame.position_to_ned(rb.position)
        expected = (0.5 + m.slot[0], 0.2 + m.slot[1], -1.2 + m.slot[2])
        assert ned == pytest.approx(expected, abs=1e-5)  # float32 on the wire; ideal: no noise, no net weight
    assert [s[1] for s in [members[1].slot, members[4].slot]] == [-1.5, 3.0]
    for name, member in (("blimp-02", members[1]), ("blimp-05", members[4])):
        assert samples[name], name
        s = samples[name][-1]
        assert s.position == pytest.approx((0.5, 0.2 + member.slot[1], -1.2), abs=1e-5)
    assert em.stats()["blimps"] == 5 and em.stats()["vectorised"]


@pytest.mark.e2e
def test_a_tracking_fault_that_names_a_blimp_hits_only_its_body():
    from groundstation.config import load_config
    from groundstation.fleet import fleet_members

    config = load_config(overrides={"emulator": {"faults": [
        {"kind": "tracking_lost", "start_s": 0.0, "duration_s": 60.0, "blimp": "02"}]}})
    _, frames, _, _, _ = run_lab_with_clients(config, fleet_members(config, 4), 1.0, [])
    assert len(frames) > 30
    for f in frames[5:]:  # (three visible bodies: measured together; the lost one on its own)
        assert [rb.tracking_valid for rb in f.rigid_bodies] == [True, False, True, True]
        assert f.rigid_bodies[1].position == frames[4].rigid_bodies[1].position  # the last solved pose, held


# ============================================================================================== 3 blimps, 3 bridges
class FleetStation:
    """Stands in for the ground station of a fleet: one Zenoh session that the emulator and the bridges connect
    to, the station's liveliness token and a command publisher per blimp, and what comes back (IMU, truth)."""

    def __init__(self, ids: list[str]) -> None:
        import threading

        from firmware_bridge.shared.keys import blimp_keys
        from firmware_bridge.shared.session import open_session, own_locators
        from firmware_bridge.shared.wire import decode_imu, new_epoch
        from groundstation.records import TruthRecord

        self.ids = ids
        self.session = open_session(listen=["tcp/127.0.0.1:0"], link=INSECURE, admin=True)
        try:
            self.endpoints = own_locators(self.session)
            self.imu: dict[str, list] = {i: [] for i in ids}
            self.truth: dict[str, list] = {i: [] for i in ids}
            self.keep = []
            self.pubs = {}
            for i in ids:
                k = blimp_keys(CONFIG.link, i)
                self.keep.append(self.session.liveliness().declare_token(k.alive_groundstation))
                self.pubs[i] = self.session.declare_publisher(k.cmd, express=True)
                self.keep.append(self.session.declare_subscriber(
                    k.imu, lambda s, i=i: self.imu[i].append((time.monotonic(), decode_imu(s.payload.to_bytes())))))
                self.keep.append(self.session.declare_subscriber(
                    k.truth, lambda s, i=i: self.truth[i].append(TruthRecord.from_wire(s.payload.to_bytes()))))
        except BaseException:
            self.session.close()
            raise
        self.wrench: dict[str, tuple[float, float, float, float] | None] = dict.fromkeys(ids)
        self.epoch = new_epoch()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _publish(self) -> None:
        from firmware_bridge.shared.wire import encode_command

        seq = 0
        while not self._stop.wait(0.01):  # 100 Hz, armed, to the blimps that have a wrench
            seq += 1
            for i, w in list(self.wrench.items()):
                if w is not None:
                    self.pubs[i].put(encode_command(seq, *w, armed=True, epoch=self.epoch))

    def imu_since(self, blimp: str, t: float) -> list:
        return [p for tp, p in list(self.imu[blimp]) if tp >= t]

    def last_truth(self, blimp: str) -> tuple[float, ...]:
        return self.truth[blimp][-1][1].state

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.keep.clear()
        self.session.close()


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.e2e
def test_three_blimps_three_bridges_each_blimp_its_own(tmp_path):
    """A lab emulator with 3 blimps as a real (spawned) process and 3 real `firmware-bridge` processes, started
    the way `fly` starts them (Children): a command on one blimp's key moves that blimp's fans and plant only; IMU
    samples come back on each blimp's own key; SIGKILL of one bridge leaves the other two flying."""
    import csv
    import os
    import signal

    import yaml

    from firmware_bridge.shared.typed_config import to_plain
    from groundstation.config import load_config
    from groundstation.fleet import fleet_members
    from groundstation.flight.children import Children

    config = load_config(overrides={"link": {"security": "insecure"}})  # the secured link has its own tests
    members = fleet_members(config, 3)
    ids = [m.id for m in members]
    station = FleetStation(ids)
    children = Children(tmp_path, "fleet")
    try:
        config_path = tmp_path / "fleet.config.yaml"
        config_path.write_text(yaml.safe_dump(to_plain(config), sort_keys=False))
        info = children.start_emulator(config, station.endpoints, members=members)
        assert [b.id for b in info.blimps] == ids and [b.index for b in info.blimps] == [0, 1, 2]
        assert len({b.motor_port for b in info.blimps} | {b.imu_port for b in info.blimps}) == 6
        assert info.natnet.data_port > 0 and info.pid == children.pids()["emulator"]
        started = children.start_bridges(config_path, station.endpoints)
        assert sorted(started) == ["bridge-01", "bridge-02", "bridge-03"]
        assert set(children.pids()) >= {"emulator", "bridge-01", "bridge-02", "bridge-03"}
        for i in ids:  # every bridge found its BNO055 and publishes on its own key
            wait_until(lambda i=i: len(station.imu[i]) > 20 and len(station.truth[i]) > 5, 40, f"IMU and truth of {i}")

        # --- a yaw torque for blimp 02 only
        yaw0 = {i: station.last_truth(i)[11] for i in ids}
        station.wrench["02"] = (0.0, 0.0, 0.0, 4e-3)
        wait_until(lambda: station.last_truth("02")[5] > 0.05, 10, "blimp 02 to turn")
        t_turning = time.monotonic()
        time.sleep(0.5)
        for i in ("01", "03"):
            x = station.last_truth(i)
            assert x[5] == 0.0 and x[11] == yaw0[i], (i, x)  # no torque reached them: not a bit of yaw
        gyro_z = {i: np.mean([p.gyro[2] for p in station.imu_since(i, t_turning)]) for i in ids}
        assert gyro_z["02"] > 0.04, gyro_z  # its own BNO055 senses the turn
        assert abs(gyro_z["01"]) < 0.01 and abs(gyro_z["03"]) < 0.01, gyro_z  # bias and noise only
        station.wrench["02"] = None

        # --- SIGKILL of bridge 02: 01 and 03 carry on; a command for 03 now moves 03 only
        os.kill(children.pids()["bridge-02"], signal.SIGKILL)
        time.sleep(0.5)
        t_kill = time.monotonic()
        station.wrench["03"] = (0.0, 0.0, 0.0, -4e-3)
        wait_until(lambda: station.last_truth("03")[5] < -0.05, 10, "blimp 03 to turn the other way")
        time.sleep(0.5)
        assert station.last_truth("01")[5] == 0.0
        assert not station.imu_since("02", t_kill)  # its bridge is gone
        for i in ("01", "03"):
            assert len(station.imu_since(i, t_kill)) > 50, i  # ~100 Hz
        station.wrench["03"] = None
    finally:
        codes = children.stop_all()
        station.close()
    assert codes["bridge-01"] == 0 and codes["bridge-03"] == 0 and codes["bridge-02"] == -signal.SIGKILL
    assert codes["emulator"] == 0
    stats = children.emulator_stats
    assert stats["blimps"] == 3 and stats["vectorised"]
    assert all(stats["gondolas"][i]["packets_good"] > 0 and stats["gondolas"][i]["packets_bad"] == 0 for i in ids)
    # What each board was told (the emulator's record): only 02's and 03's fans ever ran.
    with open(tmp_path / "fleet.motor.csv") as f:
        rows = list(csv.DictReader(f))
    ran = {i: any(r["fans_off"] == "0" for r in rows if r["blimp"] == i) for i in ids}
    assert ran == {"01": False, "02": True, "03": True}
