"""Every Zenoh key of the system, built in one place: `<prefix>/<id>/cmd`, `.../imu`, `.../bridge/status`, ...

Both ends of the link (the ground station and the bridge) and every viewer build their keys here, so a key is
spelled once. The payload on each key is defined in firmware_bridge.shared.wire (binary) or
groundstation.records (JSON telemetry and operator requests).
"""

from __future__ import annotations

from firmware_bridge.shared.settings import LinkSettings


def key(link: LinkSettings, blimp_id: str, *parts: str) -> str:
    """`blimp/<id>/<parts...>`: every key of the system is built here."""
    return "/".join([link.key_prefix, blimp_id, *parts])


class BlimpKeys:
    """Every key of one blimp, built with `key`: the names both ends of the link use."""

    __slots__ = ("_operator", "alive_bridge", "alive_groundstation", "cmd", "estop", "imu", "operators", "state",
                 "status", "telemetry", "timing", "truth")

    def __init__(self, link: LinkSettings, blimp_id: str) -> None:
        self.cmd = key(link, blimp_id, "cmd")  # ground station -> bridge: firmware_bridge.shared.wire command
        self.imu = key(link, blimp_id, "imu")  # bridge -> ground station: wire IMU packet
        self.status = key(link, blimp_id, "bridge", "status")  # bridge -> anyone: wire bridge status
        self.timing = key(link, blimp_id, "bridge", "timing")  # bridge -> anyone: wire command timing, per command
        self.estop = key(link, blimp_id, "estop")  # anyone -> bridge (and ground station): wire e-stop
        self.alive_bridge = key(link, blimp_id, "alive", "bridge")  # liveliness token of the bridge
        self.alive_groundstation = key(link, blimp_id, "alive", "groundstation")  # liveliness token of the ground station
        self.telemetry = key(link, blimp_id, "telemetry")  # ground station -> dashboards: JSON (groundstation.records)
        # operators' dashboards -> ground station: JSON operator requests, one key per operator (operator_request):
        # the ACLs let only the certificate operator-<name> put blimp/<id>/operator/<name>, so the key names the asker.
        self.operators = key(link, blimp_id, "operator", "*")  # what the station subscribes to
        # station -> other stations (and viewers): the blimp's estimated state on Motive's clock, for the separation
        # barriers of the blimps other stations fly (groundstation.control.remote_neighbours: the payload)
        self.state = key(link, blimp_id, "fleet", "state")
        self.truth = key(link, blimp_id, "emulator", "truth")  # lab emulator -> anyone: the true state (binary)
        self._operator = key(link, blimp_id, "operator")

    def operator_request(self, name: str) -> str:
        """`blimp/<id>/operator/<name>`: where operator `name` puts its requests (only its certificate may)."""
        return f"{self._operator}/{name}"

    def __repr__(self) -> str:
        return f"BlimpKeys(cmd={self.cmd!r}, ...)"


def every_blimp(link: LinkSettings, *parts: str) -> str:
    """`blimp/*/<parts...>`: one key expression for that key of every blimp (a fleet view's subscription)."""
    return key(link, "*", *parts)


def fleet_telemetry(link: LinkSettings) -> str:
    """`blimp/*/telemetry`: what a fleet dashboard subscribes to (the ACLs name this expression, see
    firmware_bridge.shared.acl: a declaration passes only a rule whose key expression includes it)."""
    return every_blimp(link, "telemetry")


def blimp_keys(link: LinkSettings, blimp_id: str) -> BlimpKeys:
    """The keys of blimp `blimp_id` (blimp/<id>/cmd, .../imu, .../bridge/status, .../estop, .../alive/...)."""
    return BlimpKeys(link, blimp_id)
