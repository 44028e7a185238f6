"""The BNO055 driver against the emulated chip (in process), and the frame conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.bno055 import (
    Bno055,
    Bno055NotFound,
    Bno055StatusError,
    Bno055Timeout,
    GpioReset,
)
from firmware_bridge.imu import ImuFrames
from firmware_bridge.shared import bno055_protocol as reg
from groundstation.emulator.bno055 import Bno055Emulator, ImuTruth
from groundstation.rotations import euler_to_quat, quat_from_rotation_vector, quat_multiply, quat_to_matrix

MOUNT = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)


class LoopbackSerial:
    """A serial port wired to an emulated chip; time advances by the UART transfer time of every byte."""

    def __init__(self, chip: Bno055Emulator, baud: int = 115200) -> None:
        self.chip = chip
        self.t = 0.0
        self.byte_time = 10.0 / baud
        self.rx = bytearray()
        self.timeout = 0.05
        self.writes: list[bytes] = []

    def write(self, data: bytes) -> int:
        self.writes.append(bytes(data))
        self.t += len(data) * self.byte_time
        self.rx += self.chip.feed(bytes(data), self.t)
        return len(data)

    def read(self, n: int = 1) -> bytes:
        out = bytes(self.rx[:n])
        del self.rx[:n]
        if len(out) < n:
            self.t += self.timeout  # a real read would have waited this long
            self.rx += self.chip.poll(self.t)
        return out

    def reset_input_buffer(self) -> None:
        self.rx.clear()


def make(truth=None, **kw):
    chip = Bno055Emulator(truth, MOUNT, reset_time_s=0.0, **kw)
    port = LoopbackSerial(chip)
    return chip, port, Bno055(port, retries=3, response_timeout_s=0.05)


def test_initialise_sets_imuplus_and_units():
    chip, port, drv = make()
    drv.initialise(reset=True, boot_timeout_s=0.5)
    assert chip.mode == reg.MODE_IMUPLUS
    assert chip.units == reg.UNITS_SI
    assert chip.counters.resets == 1
    # the sequence on the wire: reset, page 0, CONFIG, power, units, IMUPLUS (plus reads)
    writes = [w for w in port.writes if w[1] == reg.OP_WRITE]
    assert [w[2] for w in writes] == [reg.SYS_TRIGGER, reg.PAGE_ID, reg.OPR_MODE, reg.PWR_MODE, reg.UNIT_SEL, reg.OPR_MODE]
    assert writes[-1][4] == reg.MODE_IMUPLUS and writes[2][4] == reg.MODE_CONFIG


@pytest.mark.parametrize("mounting", [MOUNT, (0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)])
def test_readings_come_back_in_the_body_frame(mounting):
    q_nb = euler_to_quat(math.radians(8), math.radians(-5), math.radians(40))
    omega = (0.1, -0.2, 0.3)
    acc = (0.05, -0.02, 0.1)
    chip = Bno055Emulator(lambda t: ImuTruth(tuple(q_nb), omega, acc), mounting, reset_time_s=0.0)
    port = LoopbackSerial(chip)
    drv = Bno055(port)
    drv.initialise(reset=False, boot_timeout_s=0.2)
    port.t += 0.02
    s = drv.read_sample()
    frames = ImuFrames(mounting)
    assert frames.vector_to_body(s.gyro) == pytest.approx(omega, abs=1.5 / 900)
    assert frames.vector_to_body(s.lin_acc) == pytest.approx(acc, abs=0.011)
    q = frames.quat_to_ned(s.quat)
    q_true = q_nb if q_nb[0] >= 0 else -q_nb
    assert q == pytest.approx(tuple(q_true), abs=3e-4)
    # gravity register: +g along the world's up axis, seen in sensor axes; in the body frame that is -g along NED z
    g_body = frames.vector_to_body(s.gravity)
    expected = quat_to_matrix(q_nb).T @ np.array([0.0, 0.0, -9.80665])
    assert g_body == pytest.approx(tuple(expected), abs=0.011)
    assert s.sys_status == 5 and s.calib & 0x30 == 0x30


def test_noise_and_bias_are_applied_in_sensor_axes():
    bias = (0.3, -0.2, 0.1)
    chip = Bno055Emulator(None, MOUNT, gyro_noise_dps=0.1, gyro_bias_dps=bias, seed=3, reset_time_s=0.0)
    port = LoopbackSerial(chip)
    drv = Bno055(port)
    drv.initialise(reset=False)
    samples = []
    for _ in range(400):
        port.t += 0.0101
        samples.append(drv.read_sample().gyro)
    g = np.degrees(np.array(samples))
    assert g.mean(axis=0) == pytest.approx(bias, abs=0.03)
    assert 0.07 < g.std(axis=0).mean() < 0.14
    # 100 Hz refresh: reading twice within 10 ms gives the same sample
    a = drv.read_sample().gyro
    b = drv.read_sample().gyro
    assert a == b


def test_chip_error_responses():
    chip = Bno055Emulator(None, MOUNT, reset_time_s=0.0)
    t = 0.0
    assert chip.feed(bytes([0xAB]), t) == bytes([0xEE, reg.WRONG_START_BYTE])
    assert chip.feed(bytes([0xAA, 0x05]), t) == bytes([0xEE, reg.WRONG_START_BYTE])
    assert chip.feed(bytes([0xAA, 0x01, 0x00, 0x00]), t) == bytes([0xEE, reg.MIN_LENGTH_ERROR])
    assert chip.feed(bytes([0xAA, 0x01, 0x00, 200]), t) == bytes([0xEE, reg.MAX_LENGTH_ERROR])
    assert chip.feed(bytes([0xAA, 0x01, 0x6A, 2]), t) == bytes([0xEE, reg.REGMAP_INVALID_ADDRESS])
    assert chip.feed(bytes([0xAA, 0x00, 0x00, 1, 0x12]), t) == bytes([0xEE, reg.REGMAP_WRITE_DISABLED])
    assert chip.feed(bytes([0xAA, 0x00, reg.OPR_MODE, 1, 0x0F]), t) == bytes([0xEE, reg.WRITE_FAIL])
    assert chip.feed(bytes([0xAA, 0x00, reg.OPR_MODE, 1, 0x08]), t) == bytes([0xEE, reg.WRITE_SUCCESS])
    # units only in CONFIG mode
    assert chip.feed(bytes([0xAA, 0x00, reg.UNIT_SEL, 1, 0x06]), t) == bytes([0xEE, reg.WRITE_FAIL])
    assert chip.units == 0x80
    # a command cut short answers a character timeout
    assert chip.feed(bytes([0xAA, 0x01]), t) == b""
    assert chip.poll(t + 0.1) == bytes([0xEE, reg.RECEIVE_CHARACTER_TIMEOUT])
    assert chip.feed(bytes([0xAA, 0x01, 0x00, 1]), t + 0.2) == bytes([0xBB, 1, 0xA0])


def test_driver_raises_typed_errors():
    chip, _port, drv = make()
    with pytest.raises(Bno055StatusError) as info:
        drv.read_registers(0x6A, 4)
    assert info.value.status == reg.REGMAP_INVALID_ADDRESS and "REGMAP_INVALID_ADDRESS" in str(info.value)
    with pytest.raises(Bno055StatusError):
        drv.write_u8(reg.CHIP_ID, 1)
    with pytest.raises(ValueError):
        drv.read_registers(0, 0)
    chip.set_silent_windows([(0.0, 1e9)])
    with pytest.raises(Bno055Timeout):
        drv.read_u8(reg.CHIP_ID)
    assert drv.retried == 2  # three attempts


def test_overruns_are_retried():
    chip, port, drv = make(overrun_probability=0.3, seed=5)
    drv.initialise(reset=False)
    for _ in range(50):
        port.t += 0.01
        drv.read_sample()
    assert chip.counters.errors_sent.get(reg.BUS_OVER_RUN_ERROR, 0) > 5
    assert drv.retried >= chip.counters.errors_sent[reg.BUS_OVER_RUN_ERROR] - 2


def test_reset_makes_the_chip_silent_then_config_mode():
    chip = Bno055Emulator(None, MOUNT, reset_time_s=0.3)
    port = LoopbackSerial(chip)
    drv = Bno055(port, retries=1)
    drv.initialise(reset=False)
    assert chip.mode == reg.MODE_IMUPLUS
    port.write(bytes([0xAA, 0x00, reg.SYS_TRIGGER, 1, 0x20]))
    assert chip.mode == reg.MODE_CONFIG
    port.reset_input_buffer()
    with pytest.raises(Bno055Timeout):
        drv.read_u8(reg.CHIP_ID)
    port.t += 0.3
    assert drv.read_u8(reg.CHIP_ID) == 0xA0


def test_wrong_chip_is_reported():
    chip, _port, drv = make()
    chip._pages[0][reg.CHIP_ID] = 0x55
    with pytest.raises(Bno055NotFound):
        drv.wait_for_chip(0.1)


def test_gpio_reset_through_sysfs(tmp_path):
    chip = tmp_path / "gpiochip512"
    chip.mkdir()
    (chip / "label").write_text("pinctrl-bcm2835\n")
    (chip / "base").write_text("512\n")
    (tmp_path / "export").write_text("")
    pin = tmp_path / "gpio530"
    pin.mkdir()
    (pin / "direction").write_text("in")
    (pin / "value").write_text("1")
    assert GpioReset(18, tmp_path, low_s=0.0).pulse()
    assert (pin / "direction").read_text() == "out" and (pin / "value").read_text() == "1"
    assert not GpioReset(18, tmp_path / "missing").pulse()


def test_frames_inverse_of_emulator():
    rng = np.random.default_rng(1)
    frames = ImuFrames(MOUNT)
    for _ in range(100):
        q_nb = quat_from_rotation_vector(rng.normal(0, 1, 3))
        q_ws = quat_multiply(quat_multiply([0, 1, 0, 0], q_nb), frames.q_bs)
        q = np.array(frames.quat_to_ned(q_ws))
        assert abs(abs(np.dot(q, q_nb)) - 1) < 1e-12


def test_requests_right_after_a_reset_fall_on_a_silent_chip():
    chip = Bno055Emulator(None, MOUNT, reset_time_s=0.1)
    out = chip.feed(bytes([0xAA, 0x00, reg.SYS_TRIGGER, 1, 0x20, 0xAA, 0x01, 0x00, 1]), 0.0)
    assert out == bytes([0xEE, 0x01])  # the reset is acknowledged, the read behind it is not answered
    assert chip.counters.silent_bytes == 4
    assert chip.feed(bytes([0xAA, 0x01, 0x00, 1]), 0.2) == bytes([0xBB, 1, 0xA0])
