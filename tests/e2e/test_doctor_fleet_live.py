"""The fleet's pre-arm doctor for real, on 127.0.0.1: the Motive emulator streaming 16 rigid bodies, 16 stand-in
bridges (liveliness tokens and real status on a Zenoh session of their own), the checks on a station-like session
that connects to them. 16 blimps are checked in about the time of one. (With stand-in probes: test_doctor_fleet.py.)"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time

import pytest
from doctor_fakes import levels, status
from free_ports import free_port

from firmware_bridge.shared import wire
from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.session import open_session, own_locators
from groundstation.config import load_config
from groundstation.doctor.probes import probe_natnet_bodies
from groundstation.doctor.result import Level
from groundstation.doctor.runner import preflight_fleet
from groundstation.emulator.motive import EmulatedBody, HoverPath, MotiveEmulator
from groundstation.fleet import fleet_members, member_config

pytestmark = pytest.mark.e2e
BLIMPS = 16


def lab(endpoints: list[str]):
    config = load_config(overrides={"link": {"security": "insecure",
                                             "groundstation": {"connect": endpoints, "listen": ["tcp/127.0.0.1:0"]}}})
    ports = {"command_port": free_port(), "data_port": free_port()}
    return dataclasses.replace(config, natnet=dataclasses.replace(config.natnet, **ports))


class StandInBridges:
    """One Zenoh session holding every blimp's bridge token and publishing each one's good status at 20 Hz."""

    def __init__(self, link, ids: list[str]) -> None:
        self.session = open_session(listen=["tcp/127.0.0.1:0"], link=link, admin=True)
        keys = [blimp_keys(link, i) for i in ids]
        self.tokens = [self.session.liveliness().declare_token(k.alive_bridge) for k in keys]
        self.pubs = [self.session.declare_publisher(k.status) for k in keys]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._publish)
        self.thread.start()

    def _publish(self) -> None:
        payload = wire.encode_status(status())
        while not self.stop.wait(0.05):
            for pub in self.pubs:
                pub.put(payload)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.session.close()


def test_sixteen_blimps_pass_the_pre_arm_doctor_in_about_the_time_of_one():
    insecure = load_config(overrides={"link": {"security": "insecure"}})
    members = fleet_members(insecure, BLIMPS, "grid")
    bridges = StandInBridges(insecure.link, [m.id for m in members])
    try:
        config = lab(own_locators(bridges.session))
        configs = [member_config(config, m) for m in members]
        bodies = [EmulatedBody(i + 1, m.rigid_body, HoverPath((m.slot[0], m.slot[1], -1.0)), blimp=m.id)
                  for i, m in enumerate(members)]
        station = open_session(listen=["tcp/127.0.0.1:0"], connect=config.link.groundstation.connect, link=config.link)
        try:
            one, sixteen, probe = asyncio.run(_check(config, configs, bodies, station))
        finally:
            station.close()
    finally:
        bridges.close()
    (one_results, one_s), (fleet, fleet_s) = one, sixteen
    print(f"doctor: 1 blimp {one_s:.3f} s, {BLIMPS} blimps {fleet_s:.3f} s")
    assert all(r.ok for r in one_results[0]), [r.line() for r in one_results[0]]
    assert len(fleet) == BLIMPS
    for m, results in zip(members, fleet):
        assert set(levels(results).values()) == {Level.OK}, [r.line() for r in results]
        assert f"{m.rigid_body} (id {m.index + 1}) tracked" in next(r for r in results if r.name == "natnet.rigid_body").detail
        assert f"bridge {m.id} " in next(r for r in results if r.name == "bridge.status").detail
    # One after another each blimp cost ~0.2 s more (4.3 s for 16 in a flight): together, at most a second more.
    assert fleet_s < one_s + 1.0, (one_s, fleet_s)
    # Each body's evidence is its own: its id and its slot's position (NED x, y from the emulator's hover).
    for m, ev in zip(members, probe):
        assert ev.rigid_body_id == m.index + 1 and ev.sample is not None
        assert ev.sample.position[:2] == pytest.approx(m.slot[:2], abs=0.01)


async def _check(config, configs, bodies, station):
    em = MotiveEmulator.from_config(config, bodies, command_port=config.natnet.command_port,
                                    data_port=config.natnet.data_port)
    await em.start()
    try:
        t0 = time.monotonic()
        one = await preflight_fleet(configs[:1], session=station, budget_s=5.0)
        t1 = time.monotonic()
        fleet = await preflight_fleet(configs, session=station, budget_s=5.0)
        t2 = time.monotonic()
        probe = await probe_natnet_bodies(config.natnet, [c.natnet.rigid_body for c in configs], 3.0, want_rate=False)
        return (one, t1 - t0), (fleet, t2 - t1), probe
    finally:
        await em.stop()
