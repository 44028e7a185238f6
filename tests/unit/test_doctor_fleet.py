"""The pre-arm doctor for a fleet (`runner.preflight_fleet`): one NatNet probe for every rigid body, every bridge
looked for at the same time, each blimp's quick checks apart. The probes are stand-ins here (what each returns is
chosen, and each bridge probe takes a set time); against the emulator for real: tests/e2e/test_doctor_fleet_live.py."""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time

import pytest
from doctor_fakes import levels, status

from groundstation.config import SystemConfig
from groundstation.doctor import runner
from groundstation.doctor.probes import NatNetEvidence, ZenohEvidence
from groundstation.doctor.result import Level
from groundstation.fleet import fleet_members, member_config
from groundstation.natnet.messages import ServerInfo
from groundstation.natnet.modeldef import ModelDefinitions, RigidBodyDescription
from groundstation.natnet.samples import MocapSample

BRIDGE_PROBE_S = 0.3  # each stand-in bridge probe takes this long: N of them one after another would take N times it


def fleet_configs(n: int) -> list[SystemConfig]:
    config = SystemConfig()
    return [member_config(config, m) for m in fleet_members(config, n, "grid")]


def tracked_sample(z: float = -1.0) -> MocapSample:
    return MocapSample(frame_number=1, rigid_body_id=1, t_exposure=0.0, t_arrival=0.0, t_transmit=0.0,
                       position=(0.0, 0.0, z), quaternion=(1.0, 0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0),
                       tracking_valid=True, mean_error=0.0, clock_synced=True)


class StandInProbes:
    """probe_natnet_bodies and probe_zenoh stand-ins: records how they were called; bridges in `silent` never answer."""

    def __init__(self, silent: set[str] = frozenset(), untracked: set[str] = frozenset()) -> None:
        self.silent, self.untracked = silent, untracked
        self.natnet_calls: list[list[str]] = []
        self.bridge_threads: set[int] = set()
        self.lock = threading.Lock()

    async def natnet(self, settings, rigid_bodies, budget_s, *, want_rate=True):
        self.natnet_calls.append(list(rigid_bodies))
        await asyncio.sleep(0.05)
        info = ServerInfo(multicast_group=settings.multicast_group, data_port=settings.data_port)
        defs = ModelDefinitions(tuple(RigidBodyDescription(rb, i + 1) for i, rb in enumerate(rigid_bodies)))
        return [NatNetEvidence(dataclasses.replace(settings, rigid_body=rb), server_info=info, model_definitions=defs,
                               frames=10, accepted=10, rigid_body_id=i + 1, rigid_body_name=rb, rate_hz=100.0,
                               sample=None if rb in self.untracked else tracked_sample(),
                               raw_position=(0.0, 1.0, 0.0), raw_orientation=(0.0, 0.0, 0.0, 1.0), raw_tracked=True)
                for i, rb in enumerate(rigid_bodies)]

    def zenoh(self, config, session, budget_s, *, imu_required=True, give_up=None, **_):
        with self.lock:
            self.bridge_threads.add(threading.get_ident())
        time.sleep(BRIDGE_PROBE_S)
        if config.blimp.id in self.silent:
            return ZenohEvidence(connect=("tcp/127.0.0.1:7447",), waited_s=BRIDGE_PROBE_S)
        return ZenohEvidence(connect=("tcp/127.0.0.1:7447",), bridge_alive=True, status=status(), status_count=1,
                             waited_s=BRIDGE_PROBE_S)


@pytest.fixture
def stand_ins(monkeypatch):
    def install(**kwargs) -> StandInProbes:
        probes = StandInProbes(**kwargs)
        monkeypatch.setattr(runner, "probe_natnet_bodies", probes.natnet)
        monkeypatch.setattr(runner, "probe_zenoh", probes.zenoh)
        return probes

    return install


def run_fleet(configs: list[SystemConfig]) -> tuple[list, float]:
    t0 = time.monotonic()
    results = asyncio.run(runner.preflight_fleet(configs, budget_s=2.0))
    return results, time.monotonic() - t0


def test_sixteen_blimps_are_checked_in_about_the_time_of_one(stand_ins):
    probes = stand_ins()
    configs = fleet_configs(16)
    results, took = run_fleet(configs)
    assert probes.natnet_calls == [[f"blimp-{i:02d}" for i in range(1, 17)]]  # one NatNet probe, every body
    assert len(probes.bridge_threads) == 16  # every bridge looked for on a thread of its own, all at once
    assert took < 4 * BRIDGE_PROBE_S, took  # one after another: 16 x 0.3 s = 4.8 s
    assert len(results) == 16
    for config, blimp in zip(configs, results):
        by_name = levels(blimp)
        assert set(by_name) == {"natnet.server", "natnet.transport", "natnet.frames", "natnet.rigid_body",
                                "natnet.up_axis", "bridge.status"}
        assert by_name["bridge.status"] == Level.OK
        assert by_name["natnet.rigid_body"] == Level.OK
        assert config.natnet.rigid_body in next(r for r in blimp if r.name == "natnet.rigid_body").detail
        assert f"bridge {config.blimp.id} " in next(r for r in blimp if r.name == "bridge.status").detail


def test_a_silent_bridge_or_an_untracked_body_fails_only_its_own_blimp(stand_ins):
    stand_ins(silent={"03"}, untracked={"blimp-05"})
    results, _ = run_fleet(fleet_configs(6))
    for i, blimp in enumerate(results, start=1):
        by_name = levels(blimp)
        assert by_name["bridge.status"] == (Level.FAIL if i == 3 else Level.OK), (i, by_name)
        assert by_name["natnet.rigid_body"] == (Level.FAIL if i == 5 else Level.OK), (i, by_name)
    silent = next(r for r in results[2] if r.name == "bridge.status")
    assert "no bridge for blimp 03" in silent.detail


def test_a_doctor_bug_is_a_failed_line_for_every_blimp_not_a_crash(monkeypatch):
    async def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(runner, "probe_natnet_bodies", broken)
    monkeypatch.setattr(runner, "probe_zenoh", lambda *a, **k: ZenohEvidence())
    results, _ = run_fleet(fleet_configs(3))
    assert [[(r.name, r.level) for r in blimp] for blimp in results] == [[("doctor", Level.FAIL)]] * 3
    assert "RuntimeError: boom" in results[0][0].detail
