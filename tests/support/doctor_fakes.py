"""Made-up doctor inputs and a view of its results, shared by the doctor's unit and end-to-end tests."""

from __future__ import annotations

import dataclasses

from firmware_bridge.shared import wire
from groundstation.doctor.result import CheckResult, Level


def levels(results: list[CheckResult]) -> dict[str, Level]:
    """Each check's level, by the check's name."""
    return {r.name: r.level for r in results}


def status(**changes) -> wire.BridgeStatus:
    """A healthy bridge's status (motor port open, IMU ok); `changes` break it."""
    flags = wire.STATUS_FLAG_MOTOR_OPEN | wire.STATUS_FLAG_IMU_OK
    return dataclasses.replace(wire.BridgeStatus(state=wire.BridgeState.STARTING, flags=flags, uptime_ms=5000), **changes)
