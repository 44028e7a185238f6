"""Telemetry for dashboards (`blimp/<id>/telemetry`) and operator requests from them (`blimp/<id>/operator`).

Telemetry is one JSON object per message, 10-20 Hz, versioned (`"v": 1`); a dashboard must cope with missing
optional parts (before the first mocap frame there is no state). JSON because it is small at this rate, readable
with any Zenoh tool, and lets viewers in other languages subscribe. The layout (all times monotonic seconds of the
ground station, angles in degrees, lengths in metres, forces in N):

    {"v": 1, "seq": int, "t": float, "blimp": str, "flight": str,
     "safety": {"state": "disarmed|armed|flying|landing|aborted", "reason": str, "armed": bool,
                "estop_latched": bool, "events": [{"t": float, "state": str, "reason": str}, ...]},   # newest last
     "flight_plan": {"controller": str, "trajectory": str, "speed": float, "phase": "track|settle|done|idle",
                     "t_flight": float, "duration": float},
     "state": {"position": [x, y, z], "euler_deg": [phi, theta, psi], "velocity_body": [3], "rates_dps": [3],
               "rates_source": "imu|mocap", "valid": bool} | null,
     "reference": {"position": [3], "yaw_deg": float} | null,
     "error": {"position": [3], "distance": float, "yaw_deg": float} | null,
     "command": {"u": [fx, fy, fz, tau_z], "u_nominal": [4]} | null,
     "cbf": {"status": str, "active": [str], "limits_deg": [phi_limit, theta_limit], "active_fraction": float,
             "counts": {status: int}} | null,
     "link": {"mocap": {"rate_hz", "latency_ms", "age_ms", "tracking_valid", "received", "malformed", "missing"},
              "imu": {"rate_hz", "age_ms", "source"},
              "bridge": {"alive": bool, "state": str, "cmd_age_ms": float | null, "rejected": {reason: int},
                         "failsafe_trips": int}},
     "timing": {"rate_hz": float, "ticks": int, "missed": int, "streak": int,
                "lateness_ms": {"p50", "p99", "max"}, "compute_ms": {"p50", "p99", "max"},
                "sample_age_ms": {"p50", "p99", "max"}}}

Operator requests are `{"v": 1, "action": "arm|disarm|reset|land", "seq": int, "source": str}`; the e-stop itself
goes on `blimp/<id>/estop` in the bridge's binary e-stop format (firmware_bridge.wire), so the bridge hears it too.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

VERSION = 1
OPERATOR_ACTIONS = ("arm", "disarm", "reset", "land")
SAFETY_STATES = ("disarmed", "armed", "flying", "landing", "aborted")
REQUIRED_KEYS = ("v", "seq", "t", "safety", "link", "timing")


class TelemetryError(ValueError):
    """A telemetry or operator payload that is not valid JSON of the expected version and shape."""


def encode_telemetry(message: Mapping[str, Any]) -> bytes:
    """JSON bytes of one telemetry message (non-finite numbers become null)."""
    return json.dumps(_finite(message), separators=(",", ":")).encode()


def decode_telemetry(payload: bytes) -> dict[str, Any]:
    """One telemetry message; raises TelemetryError when it is not one."""
    message = _decode(payload, "telemetry")
    missing = [k for k in REQUIRED_KEYS if k not in message]
    if missing:
        raise TelemetryError(f"telemetry: missing keys {missing}")
    return message


def encode_operator(action: str, seq: int, source: str = "dashboard") -> bytes:
    """An operator request (arm, disarm, reset, land)."""
    if action not in OPERATOR_ACTIONS:
        raise TelemetryError(f"operator: unknown action {action!r} (expected one of {', '.join(OPERATOR_ACTIONS)})")
    return json.dumps({"v": VERSION, "action": action, "seq": int(seq), "source": source}).encode()


def decode_operator(payload: bytes) -> dict[str, Any]:
    """An operator request; raises TelemetryError when it is not one."""
    message = _decode(payload, "operator")
    if message.get("action") not in OPERATOR_ACTIONS:
        raise TelemetryError(f"operator: unknown action {message.get('action')!r}")
    return message


def _decode(payload: bytes, what: str) -> dict[str, Any]:
    try:
        message = json.loads(bytes(payload))
    except (ValueError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{what}: not JSON: {exc}") from None
    if not isinstance(message, dict):
        raise TelemetryError(f"{what}: expected a JSON object")
    if message.get("v") != VERSION:
        raise TelemetryError(f"{what}: version {message.get('v')!r} is not {VERSION}")
    return message


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if value == value and value not in (float("inf"), float("-inf")) else None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value
