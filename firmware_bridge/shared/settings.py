"""The configuration sections both ends of the link read: the blimp's identity, the Zenoh link, the actuators.

One YAML file describes a blimp and its lab (`config/gt-mab.yaml`); the same file is copied to the Pi. These
sections are validated identically by the ground station (`groundstation config check`) and by the bridge. Every
default here is the GT-MAB as flown (`../shared/reference/gt-mab.md`, sections 2 to 4).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from firmware_bridge.shared.typed_config import ConfigError, option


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
    packet_id: int | None = option(
        None, "Blimp id byte of the 10-byte motor packet (shared radio); null sends the 9-byte packet.", ge=0, le=250
    )

    def validate(self) -> None:
        if sorted(self.channel_motors) != [1, 2, 3, 4, 5, 6]:
            raise ConfigError("channel_motors", f"expected each motor 1-6 exactly once, got {list(self.channel_motors)}")
        if min(self.horizontal.duty) < 0.0:
            raise ConfigError("horizontal.duty", "expected duty >= 0: the horizontal fans push one way only")


@dataclass(frozen=True)
class EndpointSettings:
    listen: tuple[str, ...] = option([], "Zenoh endpoints this process listens on (e.g. quic/0.0.0.0:7447; tls/ where UDP is blocked).")
    connect: tuple[str, ...] = option([], "Zenoh endpoints this process connects to (retried until they answer).")


@dataclass(frozen=True)
class CommandQosSettings:
    """Zenoh's QoS for the station's command publisher (blimp/<id>/cmd); docs/timing.md measures the choices under
    the emulated Wi-Fi's impairments (tools/bench_link.py --qos)."""

    priority: Literal["real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low",
                      "background"] = option(
        "real_time", "Zenoh priority of every command sample: its own queue, served before every lower one.")
    congestion_control: Literal["drop", "block"] = option(
        "drop", "drop: a command that meets a full transmit queue is dropped (the next one is newer anyway); block: "
        "the put waits for room (inside the tick that sends it).")
    express: bool = option(True, "Sent at once, not batched with other samples.")


@dataclass(frozen=True)
class RouterSettings:
    """The lab's Zenoh router (`groundstation router`, or zenohd with the same keys): it only listens."""

    listen: tuple[str, ...] = option(
        ["quic/0.0.0.0:7447"],
        "Endpoints the router listens on (e.g. quic/0.0.0.0:7447, or tls/ where UDP is blocked); stations, bridges "
        "and dashboards connect there "
        "with link.topology: router.",
        min_length=1,
    )


@dataclass(frozen=True)
class DashboardEndpointSettings:
    connect: tuple[str, ...] = option(
        [], "Zenoh endpoints a dashboard connects to (empty: link.groundstation.listen, the station; through a router: "
            "the router's)."
    )


_PLACEHOLDERS = ("{role}", "{id}")
# An operator's name: the <name> of its certificate operator-<name> and of its request key blimp/<id>/operator/<name>.
OPERATOR_NAME = re.compile(r"[a-z0-9][a-z0-9_-]{0,31}")


def operator_name_problem(name: str) -> str | None:
    """Why `name` cannot be an operator's name (None: it can)."""
    if OPERATOR_NAME.fullmatch(name):
        return None
    return f'expected an operator name of 1-32 lower-case letters, digits, - or _ (starting with a letter or digit), got "{name}"'


@dataclass(frozen=True)
class TlsSettings:
    """The lab's keys for mutual TLS (written by `groundstation pki init DIR`, which also writes DIR/link.yaml)."""

    ca: str | None = option(None, "Lab CA certificate (PEM): every peer's certificate must chain to it.")
    certificate: str | None = option(
        None, "This process's certificate (PEM); {role} is replaced by its role: groundstation, dashboard, "
        "operator-<name>, emulator, router, bridge-<id>."
    )
    private_key: str | None = option(None, "This process's private key (PEM, mode 0600); {role} as in certificate.")
    command_secret: str | None = option(
        None, "Per-blimp command secret (hex, mode 0600) that authenticates every command; {id} is replaced by the blimp id."
    )
    verify_name: bool = option(
        False, "Also check that the listener's certificate names the host connected to (subjectAltName); roles are checked either way."
    )
    close_link_on_expiration: bool = option(True, "Close a link when the peer's certificate expires during the session.")
    allow_readable_keys: bool = option(
        False, "Start even when a private key or a command secret is readable by other users (group or world); "
               "by default that refuses to start. For a throw-away bench only."
    )

    def validate(self) -> None:
        for name in ("ca", "certificate", "private_key", "command_secret"):
            value = getattr(self, name)
            if value is None:
                continue
            if not value.strip():
                raise ConfigError(name, "expected a file path or null, got an empty string")
            rest = value
            for placeholder in _PLACEHOLDERS:
                rest = rest.replace(placeholder, "")
            if "{" in rest or "}" in rest:
                raise ConfigError(name, f'only {{role}} and {{id}} may stand in braces, got "{value}"')


@dataclass(frozen=True)
class LinkSettings:
    """Zenoh between ground station, bridge and dashboards: no multicast scouting, explicit endpoints; peer-to-peer
    (topology direct) or every process a client of one router (topology router)."""

    security: Literal["tls", "insecure"] = option(
        "tls",
        "tls: mutual TLS on every link (quic/ endpoints, TLS 1.3 over UDP; or tls/, TLS over TCP), access control by "
        "role, authenticated commands (docs/security.md). insecure: plain tcp/, anyone on the network may command; a "
        "closed bench only, flagged in the bridge status.",
    )
    tls: TlsSettings = option(TlsSettings(), "The lab's keys (groundstation pki init DIR writes them and DIR/link.yaml).")
    topology: Literal["direct", "router"] = option(
        "direct",
        "direct: peer-to-peer links (the station connects to each bridge, dashboards to the station). router: every "
        "process is a Zenoh client of the lab's router (groundstation router, or zenohd) at its link.<role>.connect "
        "endpoints, and the router applies the access control by role (docs/security.md section 10).",
    )
    operators: tuple[str, ...] = option(
        [],
        "The lab's operators by name: the certificate operator-<name> may arm, disarm, land and reset (its requests on "
        "blimp/<id>/operator/<name>); every other lab certificate views and e-stops only. `groundstation pki init` and "
        "`pki add-operator NAME` write this list into DIR/link.yaml (copy it to the router's machine again).",
    )
    key_prefix: str = option("blimp", "First component of every key: <prefix>/<id>/cmd.", min_length=1)
    lease_ms: int = option(
        1000, "Zenoh transport lease: a frozen or vanished peer is noticed after about this long.", ge=100, le=60000, unit="ms"
    )
    retry_init_ms: int = option(100, "First reconnect delay after a lost or absent peer.", ge=10, unit="ms")
    retry_max_ms: int = option(500, "Longest reconnect delay.", ge=10, unit="ms")
    open_timeout_ms: int = option(
        3000, "Longest a link's opening handshake may take before it is tried again; also what closing a session "
        "waits at most for a reconnect to a vanished QUIC peer (docs/link.md).", ge=100, le=60000, unit="ms"
    )
    drop_wait_us: int = option(
        100, "How long a put with congestion control drop (commands, IMU, status, truth, telemetry) waits for room "
        "on a link whose transmit queue is full before it drops the sample (Zenoh's default: 1000). It is paid once "
        "per congested link, inside the caller: a station whose 16 bridges stalled together spent 16 ms of one tick "
        "in its puts. The router forwards with Zenoh's 1000: no tick waits there, and at 100 it dropped bridge statuses "
        "(docs/link.md).", ge=0, le=1_000_000, unit="us"
    )
    groundstation: EndpointSettings = option(
        EndpointSettings(listen=("quic/127.0.0.1:7448",), connect=("quic/192.168.1.50:7447",)),
        "Ground-station endpoints: it connects to the bridge (through a router: to the router) and listens for dashboards.",
    )
    bridge: EndpointSettings = option(
        EndpointSettings(listen=("quic/0.0.0.0:7447",), connect=()),
        "Bridge endpoints (on the Pi): it listens; the ground station connects (through a router: connect to it).",
    )
    dashboard: DashboardEndpointSettings = option(DashboardEndpointSettings(), "Dashboard endpoints (groundstation dashboard).")
    router: RouterSettings = option(RouterSettings(), "The lab's router (link.topology: router; docs/fleet-across-machines.md).")
    command_qos: CommandQosSettings = option(CommandQosSettings(), "Zenoh QoS of the station's command publisher.")

    def validate(self) -> None:
        for name in self.operators:
            if (problem := operator_name_problem(name)) is not None:
                raise ConfigError("operators", problem)
        if len(set(self.operators)) != len(self.operators):
            raise ConfigError("operators", f"expected each operator once, got {list(self.operators)}")
        if self.retry_max_ms < self.retry_init_ms:
            raise ConfigError("retry_max_ms", f"expected a number >= retry_init_ms ({self.retry_init_ms}), got {self.retry_max_ms}")
        # Whether the endpoints suit `security` is checked where they are used (firmware_bridge.shared.security
        # .check_endpoints, when a session opens, command-line endpoints included): a logged configuration of an
        # older version (plain tcp/ endpoints, no `security`) must still load for replay and reports.
