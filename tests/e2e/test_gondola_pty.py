"""The gondola behind real pseudo-terminals: pyserial on the device paths, the CLI, the lag, replugging."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from firmware_bridge.bno055 import Bno055
from firmware_bridge.shared import bno055_protocol as reg
from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder
from groundstation.config import SystemConfig
from groundstation.emulator.gondola import Gondola


def wait(pred, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


def test_motor_board_and_bno055_on_ptys(tmp_path):
    w = (0.01, 0.0, -0.02, 0.0)
    with Gondola(SystemConfig(), realism="lab", imu_reset_time_s=0.05, link_dir=tmp_path) as g:
        motor = serial.Serial(g.motor_path, 921600, timeout=0)
        imu = serial.Serial(g.imu_path, 115200, timeout=0.05)
        try:
            motor.write(PacketEncoder().encode(Mixer().duties(w)))
            assert wait(lambda: g.board.last_packet is not None)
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
            assert wait(lambda: g.board.counters.good == 1)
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
            assert wait(lambda: g.board.counters.good == 2)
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
            assert wait(lambda: g.stats()["imu_silent_bytes"] == 4)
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
