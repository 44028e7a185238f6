"""The lab emulator with N blimps for real: one Motive stream carries every blimp to the station's real NatNet
clients, a fault that names a blimp hits only its body, and a lab emulator process with three blimps drives three
real `firmware-bridge` processes, each on its own ptys and keys. (The batched pieces on their own:
tests/unit/test_emulator_fleet.py.)"""

from __future__ import annotations

import time

import numpy as np
import pytest

from groundstation.config import SystemConfig, load_config

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]
CONFIG = SystemConfig()
INSECURE = load_config(overrides={"link": {"security": "insecure"}}).link  # tests not about the secured link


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
        everything = NatNetClient(settings, rigid_bodies=[], on_frame=lambda f, _t: frames.append(f))
        per_name = {name: NatNetClient(settings, rigid_bodies=[name]) for name in names}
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
