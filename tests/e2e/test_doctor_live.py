"""`groundstation doctor` for real, everything on 127.0.0.1: the NatNet checks against the Motive emulator in its
four lab mistakes (Motive off, unicast vs multicast, wrong rigid body, a Z-up stream), the bridge check against a
Zenoh stand-in publishing real bridge status, the CLI's JSON and exit status, and `fly` stopping before it arms
with the doctor's line. (Each check on made-up evidence: tests/unit/test_doctor.py.)"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import socket
import subprocess
import sys
import time

import pytest
from doctor_fakes import levels, status
from free_ports import free_port

from firmware_bridge.shared import wire
from groundstation.config import SystemConfig, load_config
from groundstation.doctor.link_checks import BridgeCheck
from groundstation.doctor.result import CheckResult, Level
from groundstation.doctor.runner import run_checks

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]
CONFIG = SystemConfig()


# ------------------------------------------------------------------------------------------ for real
def lab_config(**natnet) -> SystemConfig:
    """Everything on 127.0.0.1: a free NatNet port pair, a closed bridge endpoint."""
    config = load_config(overrides={"link": {"security": "insecure",  # a lab on plain tcp/ (the secured one: below)
                                             "groundstation": {"connect": [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"],
                                                               "listen": ["tcp/127.0.0.1:0"]}}})
    ports = {"command_port": free_port(), "data_port": free_port()}
    return dataclasses.replace(config, natnet=dataclasses.replace(config.natnet, **{**ports, **natnet}))


def against_emulator(config: SystemConfig, quick: bool = False, **motive) -> list[CheckResult]:
    from groundstation.emulator.motive import HoverPath, MotiveEmulator

    async def main():
        em = MotiveEmulator.from_config(config, HoverPath((0.5, 0.2, -1.0), yaw_deg=30.0),
                                        command_port=config.natnet.command_port, data_port=config.natnet.data_port,
                                        **motive)
        await em.start()
        try:
            return await run_checks(config, quick=quick, budget_s=2.0)
        finally:
            await em.stop()

    return asyncio.run(main())


def test_natnet_checks_against_the_emulator_in_the_labs_usual_mistakes():
    config = lab_config()
    good = levels(against_emulator(config))
    assert {k: v for k, v in good.items() if k.startswith("natnet.")} == dict.fromkeys(
        ["natnet.server", "natnet.transport", "natnet.frames", "natnet.rigid_body", "natnet.up_axis", "natnet.latency",
         "natnet.clock_sync"], Level.OK)
    assert good["bridge.status"] == Level.FAIL and good["link.endpoints"] == Level.FAIL  # no bridge here

    t0 = time.monotonic()
    off = levels(asyncio.run(run_checks(lab_config(), quick=True, budget_s=3.0)))  # Motive off: nothing on the port
    assert time.monotonic() - t0 < 3.0  # the refused port ends the NatNet probe early; the bridge gets 2 s more
    assert off["natnet.server"] == Level.FAIL and off["natnet.frames"] == Level.SKIP

    mismatch = against_emulator(lab_config(), quick=True, transport="unicast")  # Motive unicast, client multicast
    r = next(r for r in mismatch if r.name == "natnet.transport")
    assert r.level == Level.FAIL and "streams unicast" in r.detail
    r = next(r for r in against_emulator(lab_config(transport="unicast"), quick=True) if r.name == "natnet.transport")
    assert r.level == Level.FAIL and "streams multicast" in r.detail  # and the other way round

    wrong = against_emulator(lab_config(), quick=True, rigid_body_name="wand")
    r = next(r for r in wrong if r.name == "natnet.rigid_body")
    assert r.level == Level.FAIL and "'blimp' is not among Motive's: wand (1)" in r.detail

    z_up = against_emulator(lab_config(), quick=True, up_axis="z")
    r = next(r for r in z_up if r.name == "natnet.up_axis")
    assert r.level == Level.WARN and "looks z-up" in r.detail and "below the floor" in r.detail
    frame = dataclasses.replace(CONFIG.natnet.frame, up_axis="z")
    r = next(r for r in against_emulator(lab_config(frame=frame), quick=True, up_axis="z") if r.name == "natnet.up_axis")
    assert r.level == Level.OK


def bridge_check_while_publishing(config: SystemConfig, pub, flags: int, budget_s: float) -> CheckResult:
    """The quick checks' bridge.status while `pub` (a bridge's status publisher) sends status with `flags` at 20 Hz."""
    async def publish_and_check():
        stop = asyncio.Event()

        async def publisher():
            while not stop.is_set():
                pub.put(wire.encode_status(status(flags=flags)))
                await asyncio.sleep(0.05)

        task = asyncio.create_task(publisher())
        try:
            return await run_checks(config, quick=True, budget_s=budget_s)
        finally:
            stop.set()
            await task

    return next(r for r in asyncio.run(publish_and_check()) if r.name == "bridge.status")


def test_bridge_check_against_a_zenoh_stand_in_publishing_real_status():
    from firmware_bridge.shared.keys import blimp_keys
    from firmware_bridge.shared.session import open_session, own_locators

    config = lab_config()
    keys = blimp_keys(config.link, config.blimp.id)
    bridge = open_session(listen=["tcp/127.0.0.1:0"], link=config.link, admin=True)
    try:
        endpoints = own_locators(bridge)
        token = bridge.liveliness().declare_token(keys.alive_bridge)
        pub = bridge.declare_publisher(keys.status)
        config = load_config(overrides={"link": {"security": "insecure",
                                                 "groundstation": {"connect": endpoints, "listen": ["tcp/127.0.0.1:0"]}}})
        r = bridge_check_while_publishing(config, pub, wire.STATUS_FLAG_MOTOR_OPEN, 2.0)  # IMU not ok
        assert r.level == Level.FAIL and "motor port open, IMU NOT ok" in r.detail, r.line()
        flags = wire.STATUS_FLAG_MOTOR_OPEN | wire.STATUS_FLAG_IMU_OK
        t0 = time.monotonic()
        from groundstation.doctor.probes import probe_zenoh

        stop = False

        def keep_publishing():
            while not stop:
                pub.put(wire.encode_status(status(flags=flags)))
                time.sleep(0.05)

        import threading

        thread = threading.Thread(target=keep_publishing)
        thread.start()
        try:
            ev = probe_zenoh(config, budget_s=3.0)
        finally:
            stop = True
            thread.join()
        assert ev.bridge_alive and ev.status is not None and ev.status.imu_ok
        assert BridgeCheck().run(ev).level == Level.OK
        assert time.monotonic() - t0 < 2.0  # returns as soon as the bridge is good
        token.undeclare()
    finally:
        bridge.close()


def test_bridge_check_on_the_secured_link_opens_its_session_as_the_station(lab_pki):
    """The doctor on the default link (mutual TLS): its own session needs a certificate; it once opened none and
    failed every secured lab with "a process on a secured link needs a role"."""
    from firmware_bridge.shared.keys import blimp_keys
    from firmware_bridge.shared.session import open_session, own_locators

    link = lab_pki.link
    keys = blimp_keys(link, "01")
    bridge = open_session(listen=["quic/127.0.0.1:0"], link=link, admin=True, role="bridge-01", blimps=["01"])
    try:
        endpoints = [e for e in own_locators(bridge) if e.startswith("quic/")]
        token = bridge.liveliness().declare_token(keys.alive_bridge)  # noqa: F841 (kept alive)
        pub = bridge.declare_publisher(keys.status)
        config = lab_config()
        config = dataclasses.replace(config, link=dataclasses.replace(
            link, groundstation=dataclasses.replace(link.groundstation, connect=tuple(endpoints))))
        r = bridge_check_while_publishing(config, pub, wire.STATUS_FLAG_MOTOR_OPEN | wire.STATUS_FLAG_IMU_OK, 5.0)
        assert r.level == Level.OK, r.line()
    finally:
        bridge.close()


def test_cli_json_and_exit_status_against_a_motive_emulator_process(tmp_path):
    command, data = free_port(), free_port()
    bridge = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    overlay = tmp_path / "lab.yaml"
    overlay.write_text(f"natnet: {{command_port: {command}, data_port: {data}}}\n"
                       f"link: {{security: insecure, groundstation: {{connect: ['{bridge}'], listen: ['tcp/127.0.0.1:0']}}}}\n")
    emulator = subprocess.Popen([sys.executable, "-m", "groundstation", "emulate", "mocap", "--config", str(overlay),
                                 "--command-port", str(command), "--data-port", str(data), "--path", "hover",
                                 "--duration", "20"], stdout=subprocess.PIPE, text=True)
    try:
        assert "Motive emulator" in emulator.stdout.readline()
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, "-m", "groundstation", "doctor", "--config", str(overlay), "--json",
                            "--timeout", "2"], capture_output=True, text=True, timeout=60)
        wall = time.monotonic() - t0
    finally:
        emulator.terminate()
        emulator.wait(10)
    assert p.returncode == 1, p.stdout + p.stderr  # the bridge is missing
    out = json.loads(p.stdout)
    by_name = {c["name"]: c for c in out["checks"]}
    assert set(by_name["natnet.server"]) == {"name", "ok", "level", "detail", "fix"}
    assert all(by_name[n]["level"] == "ok" for n in ("natnet.server", "natnet.frames", "natnet.rigid_body", "natnet.up_axis"))
    assert by_name["bridge.status"]["ok"] is False and by_name["link.certificates"]["level"] == "skip"
    assert {"system.realtime", "system.load", "system.governor", "link.endpoints"} <= set(by_name)
    assert out["duration_s"] < 4.0 and wall < 15.0


def test_fly_stops_before_arming_with_the_doctors_line(tmp_path):
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--trajectory", "line", "--dashboard", "off",
                        "--no-report", "--log", str(tmp_path / "f.mcap"),
                        "--set", f"natnet.command_port={free_port()}", "--set", f"natnet.data_port={free_port()}",
                        "--set", f"link.groundstation.connect=[tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}]",
                        "--set", "link.groundstation.listen=[tcp/127.0.0.1:0]", "--set", "link.security=insecure"],
                       capture_output=True, text=True, timeout=60)
    wall = time.monotonic() - t0
    assert p.returncode == 4, p.stdout + p.stderr
    assert "cannot arm: [fail] natnet.server: nothing listens at 127.0.0.1:" in p.stderr
    assert "cannot arm: [fail] bridge.status: no bridge for blimp 01" in p.stderr  # and the next problem too
    assert wall < 20.0  # not the 15 s arm timeout plus start-up: the refused port is seen at once


def test_the_link_probe_hears_a_stand_in_bridges_imu_and_a_silence_in_it():
    """The full doctor's `link.health`: a stand-in bridge (a real Zenoh session) publishing IMU at 100 Hz and status
    at 5 Hz is judged at ~100 Hz; the same with a 300 ms silence in the IMU is warned of."""
    import threading

    from firmware_bridge.shared.keys import blimp_keys
    from firmware_bridge.shared.session import open_session, own_locators
    from groundstation.doctor.link_checks import LinkProbeCheck
    from groundstation.doctor.probes import probe_zenoh

    config = lab_config()
    keys = blimp_keys(config.link, config.blimp.id)
    imu = wire.encode_imu(wire.ImuPacket(1, 0, 0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    ok_status = wire.encode_status(status(flags=wire.STATUS_FLAG_MOTOR_OPEN | wire.STATUS_FLAG_IMU_OK))
    check = LinkProbeCheck(100.0, 5.0, config.link_health.min_receive_ratio, config.link_health.max_gap_ms)
    bridge = open_session(listen=["tcp/127.0.0.1:0"], link=config.link, admin=True)
    try:
        token = bridge.liveliness().declare_token(keys.alive_bridge)  # noqa: F841 (kept alive)
        imu_pub, status_pub = bridge.declare_publisher(keys.imu), bridge.declare_publisher(keys.status)
        cfg = load_config(overrides={"link": {"security": "insecure", "groundstation": {
            "connect": own_locators(bridge), "listen": ["tcp/127.0.0.1:0"]}}})
        for pause_at in (None, 0.5):
            stop = threading.Event()

            def publish(pause_at=pause_at, stop=stop) -> None:
                t0 = time.monotonic()
                k = 0
                while not stop.is_set():
                    k += 1
                    now = time.monotonic() - t0
                    if pause_at is None or not pause_at <= now - 0.5 < pause_at + 0.3:  # 0.5 s: the probe finds it
                        imu_pub.put(imu)
                    if k % 20 == 0:
                        status_pub.put(ok_status)
                    time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))

            thread = threading.Thread(target=publish)
            thread.start()
            try:
                ev = probe_zenoh(cfg, budget_s=3.0, listen_s=1.5)
            finally:
                stop.set()
                thread.join()
            r = check.run(ev)
            if pause_at is None:
                assert r.level == Level.OK and "IMU" in r.detail, r.line()
                assert 80 <= len(ev.imu_arrivals) / (ev.imu_arrivals[-1] - ev.imu_arrivals[0]) <= 110
            else:
                assert r.level == Level.WARN and "longest silence" in r.detail, r.line()
                silence = max(b - a for a, b in zip(ev.imu_arrivals, ev.imu_arrivals[1:]))
                assert 0.25 <= silence <= 0.45
    finally:
        bridge.close()
