"""The emulated BNO055: its UART register protocol, answered from a truth source (the plant) at 100 Hz.

Protocol and status codes as in the Bosch datasheet BST-BNO055-DS000-14 rev 1.4, section 4.7 (see
firmware_bridge/bno055.py for the table). What the emulator answers:

- reads ``AA 01 reg len`` -> ``BB len data`` for any range inside page 0 (0x00..0x6A) or page 1 (0x00..0x7F);
  a range that runs past the end -> ``EE 04`` (REGMAP_INVALID_ADDRESS);
- writes ``AA 00 reg len data`` -> ``EE 01``; to a read-only register (ids, data, status) -> ``EE 05``
  (REGMAP_WRITE_DISABLED); a configuration register (UNIT_SEL, AXIS_MAP, offsets, ...) outside CONFIG mode, or
  an OPR_MODE above 0x0C -> ``EE 03`` (WRITE_FAIL) [an emulator choice: the datasheet only says these are writable
  in CONFIG mode];
- len 0 -> ``EE 09``; len > 128 -> ``EE 08``; a first byte other than 0xAA, or an operation byte other than 00/01
  -> ``EE 06`` (WRONG_START_BYTE) [for the operation byte an emulator choice]; a command left incomplete for longer
  than `char_timeout_s` -> ``EE 0A`` (RECEIVE_CHARACTER_TIMEOUT);
- optionally, ``EE 07`` (BUS_OVER_RUN_ERROR) at random with probability `overrun_probability` (the real chip
  does this now and then in UART mode; drivers must retry);
- SYS_TRIGGER with RST_SYS (bit 5) answers ``EE 01``, restores the register defaults (CONFIG mode) and then stays
  silent for `reset_time_s` (the datasheet's power-on to CONFIG time is 650 ms);
- silent windows (`set_silent_windows`, or faults of kind ``imu_silent``): no answer at all, as a chip that stopped.

Data registers (page 0): in a fusion mode (OPR_MODE >= 0x08) gyro 0x14, Euler 0x1A, quaternion 0x20, linear
acceleration 0x28, gravity 0x2E, accelerometer 0x08 and CALIB_STAT 0x35 are refreshed at `rate_hz` from the truth
callable; in a non-fusion mode with the gyro (GYROONLY, ACCGYRO, MAGGYRO, AMG) only gyro and accelerometer; in
CONFIG mode nothing is refreshed. Units follow UNIT_SEL (gyro dps/rps, Euler deg/rad, acceleration m/s^2 / mg).
The truth is body -> NED quaternion, body rates (rad/s) and body linear acceleration without gravity (m/s^2); it
is converted into the SENSOR frame with the inverse of the mounting R_bs (v_s = R_bs^T v_b), and the fusion
quaternion is the sensor -> world(z up) rotation q_ws = q_wn q_nb q_bs with q_wn a half turn about x (the
inverse of what firmware_bridge/imu.py undoes). Gyro noise and bias come from `RealismSettings` (gyro_noise_dps,
gyro_bias_dps in sensor axes), drawn from a seeded generator; the other outputs carry only the registers'
quantization. The Euler registers hold the ZYX angles (heading in [0, 2 pi), roll, pitch) of q_ws; Bosch's own
sign conventions for them are not reproduced (the bridge does not read them). AXIS_MAP_CONFIG/SIGN are stored but
not applied (the bridge leaves them at their defaults and rotates in software).

Time is explicit (`feed(data, now)`, `poll(now)`): no thread or clock inside; the gondola serves it on a pty.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware_bridge.shared import bno055_protocol as reg
from firmware_bridge.shared.attitude import (
    mat_t_vec,
    mat_vec,
    matrix_to_quat,
    qcanonical,
    qmul,
    quat_to_euler,
    quat_to_matrix,
)

Q_WN = (0.0, 1.0, 0.0, 0.0)  # NED -> BNO055 world (z up): a half turn about x


@dataclass(frozen=True)
class ImuTruth:
    """What the plant knows at one instant (body FRD, NED world)."""

    q_nb: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    omega_b: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s
    accel_b: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s^2, gravity removed


TruthSource = Callable[[float], ImuTruth]


def at_rest(_t: float) -> ImuTruth:
    """A level blimp at rest, facing north."""
    return ImuTruth()


@dataclass
class Bno055Counters:
    requests: int = 0
    reads: int = 0
    writes: int = 0
    errors_sent: dict[int, int] = field(default_factory=dict)  # status code -> count
    silent_bytes: int = 0  # bytes that arrived while the chip was silent (resetting or faulted)
    samples: int = 0
    resets: int = 0


_CONFIG_ONLY = set(range(0x3B, 0x3D)) | set(range(0x40, 0x6B))  # UNIT_SEL .. (not OPR/PWR/SYS_TRIGGER)
_ANY_MODE = {reg.PAGE_ID, reg.OPR_MODE, reg.PWR_MODE, reg.SYS_TRIGGER}
_PAGE0_DEFAULTS = {
    reg.CHIP_ID: reg.CHIP_ID_VALUE, 0x01: 0xFB, 0x02: 0x32, 0x03: 0x0F, 0x04: 0x11, 0x05: 0x03, 0x06: 0x15,
    reg.ST_RESULT: 0x0F, reg.UNIT_SEL: 0x80, reg.AXIS_MAP_CONFIG: 0x24, reg.AXIS_MAP_SIGN: 0x00, reg.TEMP: 25,
}
_GYRO_MODES = {0x03, 0x05, 0x06, 0x07}
_ACC_MODES = {0x01, 0x04, 0x05, 0x07}


_I16X3 = struct.Struct("<3h")
_FUSION = struct.Struct("<13h")  # EUL_DATA (3), QUA_DATA (4), LIA_DATA (3), GRV_DATA (3): 0x1A..0x33
assert (reg.QUA_DATA - reg.EUL_DATA, reg.LIA_DATA - reg.EUL_DATA, reg.GRV_DATA - reg.EUL_DATA) == (6, 14, 20)


def _i16(v: float) -> int:
    r = round(v)
    return r if -32768 <= r <= 32767 else (32767 if r > 0 else -32768)


class Bno055Emulator:
    """Register map + UART protocol state machine. `feed`/`poll` return the bytes the chip sends back."""

    def __init__(
        self,
        truth: TruthSource | None = None,
        mounting: Sequence[float] = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
        *,
        gyro_noise_dps: float = 0.0,
        gyro_bias_dps: Sequence[float] = (0.0, 0.0, 0.0),
        rate_hz: float = 100.0,
        seed: int = 0,
        reset_time_s: float = 0.65,
        char_timeout_s: float = 0.02,
        overrun_probability: float = 0.0,
        gravity: float = 9.80665,
        silent_windows: Sequence[tuple[float, float]] = (),
    ) -> None:
        self.truth = truth or at_rest
        m = np.asarray(mounting, dtype=float).reshape(3, 3)
        self.r_sb = m.T  # body -> sensor
        self._r_sb_rows = tuple(tuple(float(v) for v in row) for row in self.r_sb)
        self.q_bs = matrix_to_quat(m.tolist())
        self.gyro_noise = math.radians(gyro_noise_dps)
        self.gyro_bias = np.radians(np.asarray(gyro_bias_dps, dtype=float))
        self._bias = tuple(float(v) for v in self.gyro_bias)
        self.period = 1.0 / rate_hz
        self.rng = np.random.default_rng(seed)
        self.reset_time_s = reset_time_s
        self.char_timeout_s = char_timeout_s
        self.overrun_probability = overrun_probability
        self.gravity = gravity
        self.silent_windows = [tuple(w) for w in silent_windows]  # (start, end) on the `now` clock
        self.counters = Bno055Counters()
        self._pages = [bytearray(0x80), bytearray(0x80)]
        self._defaults()
        self._rx = bytearray()
        self._rx_time = 0.0
        self._silent_until = -math.inf
        self._next_sample = -math.inf
        self._fusion_since: float | None = None

    # ------------------------------------------------------------------ state
    def _defaults(self) -> None:
        p0 = self._pages[0]
        p0[:] = bytes(0x80)
        for k, v in _PAGE0_DEFAULTS.items():
            p0[k] = v
        self._pages[1][:] = bytes(0x80)
        self._pages[1][reg.PAGE_ID] = 1

    @property
    def page(self) -> int:
        return self._pages[0][reg.PAGE_ID] & 1

    @property
    def mode(self) -> int:
        return self._pages[0][reg.OPR_MODE] & 0x0F

    @property
    def units(self) -> int:
        return self._pages[0][reg.UNIT_SEL]

    def register(self, address: int, page: int = 0) -> int:
        """Peek at a register (tests)."""
        return self._pages[page][address]

    def set_silent_windows(self, windows: Sequence[tuple[float, float]]) -> None:
        """Answer nothing within each (start, end) of `windows` (the `now` clock), instead of the windows before."""
        self.silent_windows = [tuple(w) for w in windows]

    def silent(self, now: float) -> bool:
        if now < self._silent_until:
            return True
        return any(a <= now < b for a, b in self.silent_windows)

    # ------------------------------------------------------------------ bytes in / out
    def due(self, now: float) -> bool:
        """Whether poll(now) has anything to do (a sample to refresh, a half-sent command to time out): cheap, for a
        server that polls many chips."""
        if self._rx and now - self._rx_time > self.char_timeout_s:
            return True
        return now >= self._next_sample and now >= self._silent_until and self._pages[0][reg.OPR_MODE] & 0x0F != reg.MODE_CONFIG

    def poll(self, now: float) -> bytes:
        """Refresh the data registers when due; answer a character timeout. Call often (every few ms)."""
        self._refresh(now)
        if self._rx and now - self._rx_time > self.char_timeout_s:
            self._rx.clear()
            if not self.silent(now):
                return self._status(reg.RECEIVE_CHARACTER_TIMEOUT)
        return b""

    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the host; returns the chip's answers."""
        self._refresh(now)
        if self.silent(now):
            self.counters.silent_bytes += len(data)
            self._rx.clear()
            return b""
        out = bytearray()
        if self._rx and now - self._rx_time > self.char_timeout_s:
            self._rx.clear()
            out += self._status(reg.RECEIVE_CHARACTER_TIMEOUT)
        for i, b in enumerate(data):
            self._rx.append(b)
            self._rx_time = now
            out += self._parse(now)
            if self.silent(now):  # a reset in this batch: the rest of it falls on a chip that is booting
                self.counters.silent_bytes += len(data) - i - 1
                self._rx.clear()
                break
        return bytes(out)

    def _status(self, code: int) -> bytes:
        if code != reg.WRITE_SUCCESS:
            self.counters.errors_sent[code] = self.counters.errors_sent.get(code, 0) + 1
        return bytes([reg.RESP_STATUS, code])

    def _parse(self, now: float) -> bytes:
        rx = self._rx
        if rx[0] != reg.START:
            rx.clear()
            return self._status(reg.WRONG_START_BYTE)
        if len(rx) >= 2 and rx[1] not in (reg.OP_WRITE, reg.OP_READ):
            rx.clear()
            return self._status(reg.WRONG_START_BYTE)
        if len(rx) < 4:
            return b""
        op, address, length = rx[1], rx[2], rx[3]
        if length == 0:
            rx.clear()
            return self._status(reg.MIN_LENGTH_ERROR)
        if length > reg.MAX_TRANSFER:
            rx.clear()
            return self._status(reg.MAX_LENGTH_ERROR)
        if op == reg.OP_WRITE and len(rx) < 4 + length:
            return b""
        payload = bytes(rx[4:4 + length])
        rx.clear()
        self.counters.requests += 1
        if self.overrun_probability and self.rng.random() < self.overrun_probability:
            return self._status(reg.BUS_OVER_RUN_ERROR)
        if op == reg.OP_READ:
            return self._read(address, length)
        return self._write(address, payload, now)

    def _last_address(self) -> int:
        return reg.PAGE0_LAST if self.page == 0 else 0x7F

    def _read(self, address: int, length: int) -> bytes:
        if address + length - 1 > self._last_address():
            return self._status(reg.REGMAP_INVALID_ADDRESS)
        self.counters.reads += 1
        data = bytes(self._pages[self.page][address:address + length])
        return bytes([reg.RESP_READ, length]) + data

    def _write(self, address: int, data: bytes, now: float) -> bytes:
        if address + len(data) - 1 > self._last_address():
            return self._status(reg.REGMAP_INVALID_ADDRESS)
        page = self.page
        for i in range(len(data)):
            a = address + i
            if page == 1:
                if a != reg.PAGE_ID and self.mode != reg.MODE_CONFIG:
                    return self._status(reg.WRITE_FAIL)
                continue
            if a in _ANY_MODE:
                continue
            if a in _CONFIG_ONLY:
                if self.mode != reg.MODE_CONFIG:
                    return self._status(reg.WRITE_FAIL)
                continue
            return self._status(reg.REGMAP_WRITE_DISABLED)
        if page == 0 and address <= reg.OPR_MODE < address + len(data):
            if data[reg.OPR_MODE - address] & 0x0F > reg.MODE_NDOF:
                return self._status(reg.WRITE_FAIL)
        # all checks passed: apply
        self.counters.writes += 1
        reset = False
        for i, value in enumerate(data):
            a = address + i
            if a == reg.PAGE_ID:
                self._pages[0][reg.PAGE_ID] = value & 1
                self._pages[1][reg.PAGE_ID] = value & 1
                page = value & 1
                continue
            if page == 0 and a == reg.SYS_TRIGGER:
                reset = bool(value & reg.SYS_TRIGGER_RST_SYS)
                self._pages[0][a] = value & ~reg.SYS_TRIGGER_RST_SYS & 0xFF
                continue
            if page == 0 and a == reg.OPR_MODE:
                old = self.mode
                self._pages[0][a] = value & 0x0F
                if self.mode >= reg.MODE_IMUPLUS and old < reg.MODE_IMUPLUS:
                    self._fusion_since = now
                elif self.mode < reg.MODE_IMUPLUS:
                    self._fusion_since = None
                self._pages[0][reg.SYS_STATUS] = 5 if self.mode >= reg.MODE_IMUPLUS else (6 if self.mode else 0)
                self._next_sample = now
                continue
            self._pages[page][a] = value
        ack = self._status(reg.WRITE_SUCCESS)
        if reset:
            self.counters.resets += 1
            self._defaults()
            self._fusion_since = None
            self._silent_until = now + self.reset_time_s
        return ack

    # ------------------------------------------------------------------ data registers
    def _refresh(self, now: float) -> None:
        # Plain floats and one struct per register block: a lab emulator with N blimps pays this N x 100 times a
        # second on the gondolas' thread (numpy on 3-vectors made it ~6x dearer).
        mode = self.mode
        if mode == reg.MODE_CONFIG or now < self._next_sample or now < self._silent_until:
            return
        self._next_sample += self.period
        if self._next_sample <= now:  # late (or the first sample): keep the rate from now on
            self._next_sample = now + self.period
        truth = self.truth(now)
        self.counters.samples += 1
        units = self.units
        p = self._pages[0]
        r_sb = self._r_sb_rows
        bx, by, bz = self._bias
        gx, gy, gz = mat_vec(r_sb, truth.omega_b)
        gx, gy, gz = gx + bx, gy + by, gz + bz
        if self.gyro_noise:
            nx, ny, nz = self.rng.normal(0.0, self.gyro_noise, 3).tolist()
            gx, gy, gz = gx + nx, gy + ny, gz + nz
        q_ws = qcanonical(qmul(qmul(Q_WN, truth.q_nb), self.q_bs)) or (1.0, 0.0, 0.0, 0.0)
        lx, ly, lz = mat_vec(r_sb, truth.accel_b)
        vx, vy, vz = mat_t_vec(quat_to_matrix(q_ws), (0.0, 0.0, self.gravity))
        g_lsb = reg.GYRO_LSB_PER_RPS if units & reg.UNIT_GYR_RPS else reg.GYRO_LSB_PER_DPS * 180.0 / math.pi
        a_lsb = 1000.0 / 9.80665 if units & reg.UNIT_ACC_MG else reg.ACC_LSB_PER_MPS2
        if mode in _GYRO_MODES or mode >= reg.MODE_IMUPLUS:
            _I16X3.pack_into(p, reg.GYR_DATA, _i16(gx * g_lsb), _i16(gy * g_lsb), _i16(gz * g_lsb))
        if mode in _ACC_MODES or mode >= reg.MODE_IMUPLUS:
            _I16X3.pack_into(p, reg.ACC_DATA, _i16((lx + vx) * a_lsb), _i16((ly + vy) * a_lsb), _i16((lz + vz) * a_lsb))
        if mode >= reg.MODE_IMUPLUS:
            e_lsb = reg.EUL_LSB_PER_RAD if units & reg.UNIT_EUL_RAD else reg.EUL_LSB_PER_DEG * 180.0 / math.pi
            q = reg.QUAT_LSB
            roll, pitch, yaw = quat_to_euler(q_ws)
            # Euler, quaternion, linear acceleration and gravity: one contiguous block after the gyro (0x1A..0x33)
            _FUSION.pack_into(
                p, reg.EUL_DATA, _i16(yaw % (2 * math.pi) * e_lsb), _i16(roll * e_lsb), _i16(pitch * e_lsb),
                _i16(q_ws[0] * q), _i16(q_ws[1] * q), _i16(q_ws[2] * q), _i16(q_ws[3] * q),
                _i16(lx * a_lsb), _i16(ly * a_lsb), _i16(lz * a_lsb), _i16(vx * a_lsb), _i16(vy * a_lsb), _i16(vz * a_lsb))
            calibrated = self._fusion_since is not None and now - self._fusion_since >= 1.0
            p[reg.CALIB_STAT] = 0xFC if calibrated else 0x30  # sys/gyr/acc 3 after a second; gyro at once
            p[reg.SYS_STATUS] = 5
