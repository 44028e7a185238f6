"""The plain one-line status (`groundstation fly` prints it once a second when its output is not a terminal).

Pure and rich-free: it reads the same telemetry dict as the live view (the layout documented in
groundstation.telemetry) and copes with any part missing. ASCII only, so CI logs and pipes show it as it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from groundstation.dashboard.fields import MISSING, flag, fmt, fmt_vector, number, rejected_total, text, vector


def status_line(telemetry: Mapping[str, Any]) -> str:
    """One line: safety state, plan, position and errors, attitude vs CBF limits, link health, deadlines."""
    return " | ".join([
        _safety(telemetry),
        _plan(telemetry),
        _tracking(telemetry),
        _attitude(telemetry),
        _link(telemetry),
        _timing(telemetry),
    ])


def _safety(t: Mapping[str, Any]) -> str:
    blimp = text(t, "blimp") or "?"
    state = (text(t, "safety", "state") or "unknown").upper()
    parts = [f"blimp {blimp} {state}"]
    if flag(t, "safety", "estop_latched"):
        parts.append("ESTOP-LATCHED")
    reason = text(t, "safety", "reason")
    if reason:
        parts.append(f"({reason})")
    return " ".join(parts)


def _plan(t: Mapping[str, Any]) -> str:
    controller = text(t, "flight_plan", "controller") or MISSING
    trajectory = text(t, "flight_plan", "trajectory") or MISSING
    phase = text(t, "flight_plan", "phase") or MISSING
    elapsed = fmt(number(t, "flight_plan", "t_flight"), ".1f")
    duration = fmt(number(t, "flight_plan", "duration"), ".1f")
    return f"{controller} {trajectory} {phase} {elapsed}/{duration}s"


def _tracking(t: Mapping[str, Any]) -> str:
    position = fmt_vector(vector(t, "state", "position"))
    distance = fmt(number(t, "error", "distance"), ".3f", "m")
    yaw_error = fmt(number(t, "error", "yaw_deg"), "+.1f", "deg")
    return f"pos {position} err {distance} yaw-err {yaw_error}"


def _attitude(t: Mapping[str, Any]) -> str:
    euler = vector(t, "state", "euler_deg") or [None, None, None]
    limits = vector(t, "cbf", "limits_deg", length=2) or [None, None]
    active = number(t, "cbf", "active_fraction")
    return (f"roll {fmt(euler[0], '+.1f')}/{fmt(limits[0], '.1f')} pitch {fmt(euler[1], '+.1f')}/{fmt(limits[1], '.1f')}deg"
            f" cbf {fmt(None if active is None else 100 * active, '.0f', '%')}")


def _link(t: Mapping[str, Any]) -> str:
    mocap = f"mocap {fmt(number(t, 'link', 'mocap', 'rate_hz'), '.0f', 'Hz')} {fmt(number(t, 'link', 'mocap', 'latency_ms'), '.1f', 'ms')}"
    imu = f"imu {fmt(number(t, 'link', 'imu', 'rate_hz'), '.0f', 'Hz')}"
    alive = flag(t, "link", "bridge", "alive")
    bridge = "bridge " + (MISSING if alive is None else "up" if alive else "DOWN")
    cmd_age = fmt(number(t, "link", "bridge", "cmd_age_ms"), ".0f", "ms")
    rejected = rejected_total(t)
    return f"{mocap} {imu} {bridge} cmd {cmd_age} rej {MISSING if rejected is None else rejected}"


def _timing(t: Mapping[str, Any]) -> str:
    p50 = fmt(number(t, "timing", "lateness_ms", "p50"), ".2f")
    p99 = fmt(number(t, "timing", "lateness_ms", "p99"), ".2f")
    compute = fmt(number(t, "timing", "compute_ms", "p99"), ".2f")
    missed = number(t, "timing", "missed")
    return f"late {p50}/{p99}ms compute-p99 {compute}ms miss {fmt(missed, '.0f')}"


def waiting_line(key: str, waited_s: float) -> str:
    """The plain line shown before any telemetry arrived."""
    return f"waiting for telemetry from {key}... {waited_s:.0f} s"

