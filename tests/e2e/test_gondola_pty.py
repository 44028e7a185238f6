"""The gondola behind real pseudo-terminals: pyserial on the device paths, the CLI, the lag, replugging, one hub
serving one or several gondolas."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial
from recording_gondola import poll

from firmware_bridge.bno055 import Bno055
from firmware_bridge.shared import bno055_protocol as reg
from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder
from groundstation.config import SystemConfig
from groundstation.emulator.gondola import Gondola, GondolaHub


def test_motor_board_and_bno055_on_ptys(tmp_path):
    w = (0.01, 0.0, -0.02, 0.0)
    with Gondola(SystemConfig(), realism="lab", imu_reset_time_s=0.05, link_dir=tmp_path) as g:
        motor = serial.Serial(g.motor_path, 921600, timeout=0)
        imu = serial.Serial(g.imu_path, 115200, timeout=0.05)
        try:
            motor.write(PacketEncoder().encode(Mixer().duties(w)))
            assert poll(lambda: g.board.last_packet is not None)
            t = g.now()
            f0 = g.wrench(t)[2]
            f1 = g.wrench(t + 0.05)[2]  # one fan time constant later
            target = g.board.commanded_wrench()[2]
            assert abs(f1 - f0) > 0 and abs(f1) < abs(target)
            assert g.wrench(t + 1.0) == pytest.approx(g.board.commanded_wrench(), abs=1e-9)
            assert g.board.commanded_wrench() == pytest.approx(w, abs=2e-4)
            drv = Bno055(imu)
            drv.initialise(reset=True, boot_timeout_s=1.0)
            s = drv.read_sample()
            assert s.quat == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-3)  # level: sensor z up = world z up
            assert s.sys_status == 5
            # bad requests get the datasheet's error responses over the line too
            imu.write(bytes([0xAA, 0x01, 0x70, 1]))
            assert imu.read(2) == bytes([0xEE, reg.REGMAP_INVALID_ADDRESS])
        finally:
            motor.close()
            imu.close()


def test_replug_breaks_the_old_line_and_keeps_the_path(tmp_path):
    with Gondola(SystemConfig(), realism="ideal", link_dir=tmp_path) as g:
        port = serial.Serial(g.motor_path, 921600, timeout=0, write_timeout=0.05)
        try:
            port.write(PacketEncoder().zero_packet)
            assert poll(lambda: g.board.counters.good == 1)
            g.replug_motor()
            # the old master goes away once the serving thread leaves select() (at most a few ms; longer on a
            # loaded machine): from then on the old line fails
            with pytest.raises(serial.SerialException):
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline:
                    port.write(PacketEncoder().zero_packet)
                    time.sleep(0.01)
        finally:
            port.close()
        again = serial.Serial(g.motor_path, 921600, timeout=0)
        try:
            again.write(PacketEncoder().zero_packet)
            assert poll(lambda: g.board.counters.good == 2)
        finally:
            again.close()


def test_imu_silent_fault_from_the_config():
    from firmware_bridge.shared.typed_config import with_updates

    cfg = with_updates(SystemConfig(), {"emulator": {"faults": [{"kind": "imu_silent", "start_s": 0.0, "duration_s": 30.0}]}})
    with Gondola(cfg, imu_reset_time_s=0.0) as g:
        port = serial.Serial(g.imu_path, 115200, timeout=0.05)
        try:
            port.write(bytes([0xAA, 0x01, 0x00, 1]))
            assert port.read(3) == b""
            assert poll(lambda: g.stats()["imu_silent_bytes"] == 4)
        finally:
            port.close()


def test_cli_prints_the_device_paths():
    p = subprocess.run([sys.executable, "-m", "groundstation", "emulate", "gondola", "--duration", "0.8"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    motor, imu = lines[0].split(": ", 1)[1].strip(), lines[1].split(": ", 1)[1].strip()
    assert lines[0].startswith("motor board: ") and motor.endswith("/motor") and imu.endswith("/imu")
    assert not Path(motor).exists()  # the symlinks went away with the gondola
    assert "firmware-bridge --motor-port" in lines[2]
    assert any("wrench fx=" in line for line in lines[3:])


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def serving_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "gondolas"]


def test_one_hub_serves_each_of_three_gondolas_on_its_own_lines_and_a_replug(tmp_path):
    """Three gondolas, one serving thread: each BNO055 answers on its own line, each board gets only its own
    packets; a replugged line is served on its new pty (the hub is woken to wait on it); close() leaves no thread,
    descriptor or link behind."""
    before, threads_before = open_fds(), len(serving_threads())
    wrenches = [(0.01, 0.0, 0.0, 0.0), (0.0, 0.01, 0.0, 0.0), (0.0, 0.0, -0.02, 0.0)]
    hub = GondolaHub([Gondola(SystemConfig(), realism="ideal", imu_reset_time_s=0.05, link_dir=tmp_path / f"g{i}")
                      for i in range(3)])
    with hub:
        assert len(serving_threads()) == threads_before + 1
        for g, w in zip(hub.gondolas, wrenches):
            with serial.Serial(g.motor_path, 921600, timeout=0) as motor, serial.Serial(g.imu_path, 115200, timeout=0.05) as imu:
                motor.write(PacketEncoder().encode(Mixer().duties(w)))
                assert poll(lambda g=g: g.board.last_packet is not None)
                drv = Bno055(imu)
                drv.initialise(reset=True, boot_timeout_s=1.0)
                assert drv.read_sample().sys_status == 5
        for g, w in zip(hub.gondolas, wrenches):
            assert g.board.counters.good == 1 and g.board.commanded_wrench() == pytest.approx(w, abs=2e-4)
        replugged = hub.gondolas[1]
        old = replugged.motor_pty
        replugged.replug_motor()
        assert replugged.motor_pty != old
        with serial.Serial(replugged.motor_path, 921600, timeout=0) as motor:
            motor.write(PacketEncoder().zero_packet)
            assert poll(lambda: replugged.board.counters.good == 2)
        assert [g.board.counters.good for g in hub.gondolas] == [1, 2, 1]
    assert len(serving_threads()) == threads_before
    assert open_fds() == before
    assert not any((tmp_path / f"g{i}" / name).exists() for i in range(3) for name in ("motor", "imu"))


def test_a_gondola_on_its_own_is_a_hub_of_one(tmp_path):
    before, threads_before = open_fds(), len(serving_threads())
    g = Gondola(SystemConfig(), realism="ideal", link_dir=tmp_path).start()
    try:
        assert len(serving_threads()) == threads_before + 1
        with serial.Serial(g.motor_path, 921600, timeout=0) as motor:
            motor.write(PacketEncoder().zero_packet)
            assert poll(lambda: g.board.counters.good == 1)
    finally:
        g.close()
    g.close()  # idempotent
    assert len(serving_threads()) == threads_before and open_fds() == before
