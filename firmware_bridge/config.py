"""What `firmware-bridge` reads from the system file: its own section, plus the shared ones.

One YAML file describes a blimp and its lab (`config/gt-mab.yaml`); the same file is copied to the Pi. The bridge
builds `BridgeConfig` from the top-level sections it declares (blimp, link, actuators, bridge) and leaves every
other section of the file to its owner (the ground station validates the whole file with `groundstation config
check`), so the Pi never needs numpy, or the ground station's code, to read its config. Defaults are the GT-MAB
as flown (`../shared/reference/gt-mab.md`, section 4).
"""

from __future__ import annotations

import difflib
import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from firmware_bridge.shared.scheduling import RealtimeMode
from firmware_bridge.shared.settings import ActuatorSettings, BlimpSettings, LinkSettings
from firmware_bridge.shared.typed_config import ConfigError, build, option, read_config_files

log = logging.getLogger("firmware_bridge")


@dataclass(frozen=True)
class BridgeSettings:
    """The bridge process on the Raspberry Pi Zero 2 W."""

    motor_port: str = option("/dev/ttyAMA1", "Serial device of the motor board.")
    motor_baud: int = option(921600, "Motor-board baud rate (8N1).", gt=0)
    imu_port: str = option("/dev/serial0", "Serial device of the BNO055 (UART mode).")
    imu_baud: int = option(115200, "BNO055 UART baud rate.", gt=0)
    imu_rate_hz: float = option(100.0, "IMU read and publish rate (the BNO055 fuses at 100 Hz).", gt=0, le=200, unit="Hz")
    imu_mounting: tuple[float, ...] = option(
        [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0],
        "Rotation from the BNO055 frame to the FRD body frame, row-major 3x3 (default: sensor z-up, y-left).",
        length=9,
    )
    resend_rate_hz: float = option(50.0, "The last packet (or zeros) is re-sent to the motor board at this rate.", gt=0, le=1000, unit="Hz")
    command_timeout_s: float = option(0.25, "Fans go to zero when no valid command arrived for this long.", gt=0, le=5, unit="s")
    max_force_n: float = option(0.5, "Sanity limit: a command with |fx|, |fy| or |fz| above this is rejected.", gt=0, unit="N")
    max_torque_nm: float = option(0.01, "Sanity limit: a command with |tau_z| above this is rejected.", gt=0, unit="N m")
    max_command_delay_s: float = option(
        0.1, "A command that arrives later than this after the fastest one of its epoch (by arrival minus sender time: "
             "the station's clock need not agree with the bridge's) is refused as delayed.", gt=0, le=5, unit="s"
    )
    epoch_hold_s: float = option(
        0.1, "An epoch's armed commands fly only once its first command arrived this long ago; before that they teach "
             "the delay bound and are refused as delayed, so a late first burst (a lossy link's backlog) is never "
             "applied. The station's disarmed commands before it arms make this free. 0: off, as before issue 19 "
             "(rigs that hand the bridge an armed first command).", ge=0, le=5, unit="s"
    )
    max_command_rate_hz: float = option(
        1000.0, "Command samples read per second at most (bursts of a tenth of that, at least 10), beside those shaped "
                "as the flying epoch's next command; the rest are dropped unread and counted as rate limited. The "
                "station sends 100.", ge=10, le=100000, unit="Hz"
    )
    status_rate_hz: float = option(5.0, "Rate of blimp/<id>/bridge/status.", gt=0, le=100, unit="Hz")
    publish_timing: bool = option(True, "Publish blimp/<id>/bridge/timing (received and written times) for every applied command.")
    reopen_interval_s: float = option(0.5, "Wait between attempts to reopen a failed serial port.", gt=0, unit="s")
    imu_retry_s: float = option(1.0, "Wait before re-initialising a BNO055 that stopped answering.", gt=0, unit="s")
    imu_reset_gpio: int | None = option(18, "GPIO line wired to the BNO055 reset pin; null when it is not wired.", ge=0, le=40)
    imu_enabled: bool = option(True, "Drive the BNO055 and publish blimp/<id>/imu (false: motor bridge only).")
    imu_boot_timeout_s: float = option(
        1.5, "Longest wait for the BNO055 to answer after a reset (the datasheet gives 650 ms).", gt=0, le=10, unit="s"
    )
    imu_response_timeout_s: float = option(0.05, "Longest wait for one BNO055 register response.", gt=0, le=1, unit="s")
    imu_max_failures: int = option(5, "Consecutive failed IMU reads after which the BNO055 is re-initialised.", ge=1)
    motor_write_timeout_s: float = option(
        0.02, "A motor-line write that cannot complete in this time is a serial error.", gt=0, le=1, unit="s"
    )
    require_groundstation: bool = option(
        True, "Apply commands only while the ground station's liveliness token (blimp/<id>/alive/groundstation) is present."
    )
    realtime: RealtimeMode = option(
        "auto", "SCHED_FIFO for every thread of the bridge when the kernel allows it (auto), required, or off."
    )
    realtime_priority: int = option(55, "SCHED_FIFO priority of the bridge.", ge=1, le=99)
    cpu_affinity: tuple[int, ...] | None = option(None, "Pin the bridge to these CPUs (null: all).", ge=0)

    def validate(self) -> None:
        m = self.imu_mounting
        rows = [m[0:3], m[3:6], m[6:9]]
        for i in range(3):
            for j in range(3):
                dot = sum(rows[i][k] * rows[j][k] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                    raise ConfigError("imu_mounting", "expected an orthonormal rotation matrix (rows of unit length, mutually orthogonal)")
        det = (
            m[0] * (m[4] * m[8] - m[5] * m[7])
            - m[1] * (m[3] * m[8] - m[5] * m[6])
            + m[2] * (m[3] * m[7] - m[4] * m[6])
        )
        if det < 0:
            raise ConfigError("imu_mounting", "expected a proper rotation (determinant +1), got a reflection")


@dataclass(frozen=True)
class BridgeConfig:
    """What `firmware-bridge` reads from the system file."""

    blimp: BlimpSettings = option(BlimpSettings(), "Which blimp this is.")
    link: LinkSettings = option(LinkSettings(), "Zenoh link settings.")
    actuators: ActuatorSettings = option(ActuatorSettings(), "The gondola's fans and motor-board packet.")
    bridge: BridgeSettings = option(BridgeSettings(), "The bridge process.")


def load_bridge_config(paths: Iterable[str | Path] = (), overrides: Mapping[str, Any] | None = None) -> BridgeConfig:
    """Load the bridge's sections (those `BridgeConfig` declares) from system config files; every other section
    belongs to another program and is left to it (unknown keys inside the bridge's sections are still errors)."""
    raw = read_config_files(paths, overrides)
    own_sections = [f.name for f in fields(BridgeConfig)]
    others = sorted(str(k) for k in raw if k not in own_sections)
    for name in others:  # another program's section, unless it is a misspelling of one of ours
        close = difflib.get_close_matches(name, own_sections, n=1, cutoff=0.8)
        if close:
            raise ConfigError(name, f'unknown section (did you mean "{close[0]}"?)')
    if others:
        log.debug("config sections not read by the bridge: %s", ", ".join(others))
    return build(BridgeConfig, {k: v for k, v in raw.items() if k in own_sections})
