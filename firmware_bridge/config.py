"""The configuration sections the bridge owns: blimp identity, the Zenoh link, the gondola's actuators, the bridge.

One YAML file describes a blimp and its lab (`config/gt-mab.yaml`); the same file is copied to the Pi. The
bridge validates the sections below and leaves the ground station's sections (listed in
`GROUND_STATION_SECTIONS`) to `groundstation config check`, so the Pi never needs numpy to read its config.
Every default here is the GT-MAB as flown (`../shared/reference/gt-mab.md`, sections 2 to 4).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from firmware_bridge.typed_config import ConfigError, build, merge, option

# Top-level sections of the system file that belong to the ground station; the bridge skips them.
GROUND_STATION_SECTIONS = frozenset(
    {
        "vehicle",
        "controller",
        "trajectories",
        "loop",
        "safety",
        "estimator",
        "natnet",
        "realism",
        "emulator",
        "sim",
        "telemetry",
        "log",
        "dashboard",
    }
)


@dataclass(frozen=True)
class BlimpSettings:
    id: str = option("01", "Blimp id: the <id> in every Zenoh key (blimp/<id>/cmd, ...).", min_length=1)
    name: str = option("GT-MAB", "Human-readable name, shown on the dashboard and in reports.")

    def validate(self) -> None:
        if any(c in self.id for c in "/*$?#@ "):
            raise ConfigError("id", f'expected a key-safe id (no / * $ ? # @ or spaces), got "{self.id}"')


@dataclass(frozen=True)
class ThrustTableSettings:
    """A thrust-stand table: duty cycle -> thrust, piecewise linear, monotonic (so it can be inverted)."""

    duty: tuple[float, ...] = option(
        [0.0, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0], "Duty cycles of the table, strictly increasing, within [-1, 1].",
        ge=-1.0, le=1.0, min_length=2,
    )
    thrust_g: tuple[float, ...] = option(
        [0.0, 0.33, 0.771, 1.43, 2.09, 2.75, 3.52, 4.52, 5.18, 6.06],
        "Measured thrust at each duty, in grams-force (multiplied by actuators.newtons_per_gram).",
        min_length=2,
    )

    def validate(self) -> None:
        if len(self.duty) != len(self.thrust_g):
            raise ConfigError("thrust_g", f"expected {len(self.duty)} values (one per duty), got {len(self.thrust_g)}")
        if any(b <= a for a, b in zip(self.duty, self.duty[1:])):
            raise ConfigError("duty", "expected strictly increasing duty cycles")
        if any(b < a for a, b in zip(self.thrust_g, self.thrust_g[1:])):
            raise ConfigError("thrust_g", "expected thrust that does not decrease with duty (the table is inverted)")
        if 0.0 not in self.duty or self.thrust_g[self.duty.index(0.0)] != 0.0:
            raise ConfigError("duty", "expected the table to contain duty 0 with thrust 0 (fan off)")


_VERTICAL_TABLE = ThrustTableSettings(
    duty=(-1.0, -0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0),
    thrust_g=(-1.87, -1.43, -0.991, -0.551, -0.11, 0.0, 0.22, 1.1, 2.2, 3.3, 4.63),
)


@dataclass(frozen=True)
class ActuatorSettings:
    """The open-blimp gondola: four one-way horizontal fans at 45 deg, two reversible vertical fans."""

    newtons_per_gram: float = option(9.8e-3, "Newtons per gram-force of the thrust tables.", gt=0, unit="N/g")
    horizontal: ThrustTableSettings = option(ThrustTableSettings(), "Thrust-stand table of the four horizontal fans (one way only).")
    vertical: ThrustTableSettings = option(_VERTICAL_TABLE, "Thrust-stand table of the two vertical fans (both ways, asymmetric).")
    fan_spacing_m: float = option(0.053, "d_c of the open-blimp mixer: yaw torque tau_z needs 2 tau_z / d_c of fan thrust.", gt=0, unit="m")
    channel_motors: tuple[int, ...] = option(
        [4, 1, 5, 6, 2, 3], "Motor (1-6, mixer numbering) on each physical channel 1-6 of the motor board.", ge=1, le=6, length=6
    )
    throttle_steps: int = option(250, "Throttle resolution of the motor packet: throttle = round(|duty| x steps).", ge=1, le=250)
    packet_id: int | None = option(None, "Blimp id byte of the 10-byte motor packet (shared radio); null sends the 9-byte packet.", ge=0, le=250)

    def validate(self) -> None:
        if sorted(self.channel_motors) != [1, 2, 3, 4, 5, 6]:
            raise ConfigError("channel_motors", f"expected each motor 1-6 exactly once, got {list(self.channel_motors)}")
        if min(self.horizontal.duty) < 0.0:
            raise ConfigError("horizontal.duty", "expected duty >= 0: the horizontal fans push one way only")


@dataclass(frozen=True)
class EndpointSettings:
    listen: tuple[str, ...] = option([], "Zenoh endpoints this process listens on (e.g. tcp/0.0.0.0:7447).")
    connect: tuple[str, ...] = option([], "Zenoh endpoints this process connects to (retried until they answer).")


@dataclass(frozen=True)
class LinkSettings:
    """Zenoh between ground station, bridge and dashboards: peer mode, no multicast scouting, explicit endpoints."""

    key_prefix: str = option("blimp", "First component of every key: <prefix>/<id>/cmd.", min_length=1)
    lease_ms: int = option(1000, "Zenoh transport lease: a frozen or vanished peer is noticed after about this long.", ge=100, le=60000, unit="ms")
    retry_init_ms: int = option(100, "First reconnect delay after a lost or absent peer.", ge=10, unit="ms")
    retry_max_ms: int = option(500, "Longest reconnect delay.", ge=10, unit="ms")
    groundstation: EndpointSettings = option(
        EndpointSettings(listen=("tcp/127.0.0.1:7448",), connect=("tcp/192.168.1.50:7447",)),
        "Ground-station endpoints: it connects to the bridge and listens for dashboards.",
    )
    bridge: EndpointSettings = option(
        EndpointSettings(listen=("tcp/0.0.0.0:7447",), connect=()),
        "Bridge endpoints (on the Pi): it listens; the ground station connects.",
    )

    def validate(self) -> None:
        if self.retry_max_ms < self.retry_init_ms:
            raise ConfigError("retry_max_ms", f"expected a number >= retry_init_ms ({self.retry_init_ms}), got {self.retry_max_ms}")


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
    status_rate_hz: float = option(5.0, "Rate of blimp/<id>/bridge/status.", gt=0, le=100, unit="Hz")
    publish_timing: bool = option(True, "Publish blimp/<id>/bridge/timing (received and written times) for every applied command.")
    reopen_interval_s: float = option(0.5, "Wait between attempts to reopen a failed serial port.", gt=0, unit="s")
    imu_retry_s: float = option(1.0, "Wait before re-initialising a BNO055 that stopped answering.", gt=0, unit="s")
    imu_reset_gpio: int | None = option(18, "GPIO line wired to the BNO055 reset pin; null when it is not wired.", ge=0, le=40)
    imu_enabled: bool = option(True, "Drive the BNO055 and publish blimp/<id>/imu (false: motor bridge only).")
    imu_boot_timeout_s: float = option(1.5, "Longest wait for the BNO055 to answer after a reset (the datasheet gives 650 ms).", gt=0, le=10, unit="s")
    imu_response_timeout_s: float = option(0.05, "Longest wait for one BNO055 register response.", gt=0, le=1, unit="s")
    imu_max_failures: int = option(5, "Consecutive failed IMU reads after which the BNO055 is re-initialised.", ge=1)
    motor_write_timeout_s: float = option(0.02, "A motor-line write that cannot complete in this time is a serial error.", gt=0, le=1, unit="s")
    require_groundstation: bool = option(
        True, "Apply commands only while the ground station's liveliness token (blimp/<id>/alive/groundstation) is present."
    )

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


def read_yaml_files(paths: Iterable[str | Path]) -> dict[str, Any]:
    """Read and deep-merge YAML files in order (later files override earlier ones)."""
    merged: dict[str, Any] = {}
    for p in paths:
        path = Path(p)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError("", f"cannot read config file {path}: {exc.strerror}") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError("", f"{path}: not valid YAML: {exc}") from None
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError("", f"{path}: expected a mapping of sections at the top level")
        merged = merge(merged, data)
    return merged


def load_bridge_config(paths: Iterable[str | Path] = (), overrides: Mapping[str, Any] | None = None) -> BridgeConfig:
    """Load the bridge's sections from system config files; ground-station sections are skipped."""
    raw = read_yaml_files(paths)
    if overrides:
        raw = merge(raw, overrides)
    own = {k: v for k, v in raw.items() if k not in GROUND_STATION_SECTIONS}
    return build(BridgeConfig, own)
