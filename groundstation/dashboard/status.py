"""The plain one-line status (`groundstation fly` prints it once a second when its output is not a terminal).

Pure and rich-free: it reads the same typed telemetry as the live view (groundstation.records.Telemetry, whose
decoding already turned missing or mistyped parts into None) and prints a placeholder for anything absent. ASCII
only, so CI logs and pipes show it as it is.
"""

from __future__ import annotations

from groundstation.dashboard.fields import MISSING, fmt, fmt_vector, item
from groundstation.records import Telemetry


def status_line(telemetry: Telemetry) -> str:
    """One line: safety state, plan, position and errors, attitude vs CBF limits, link health, deadlines, and the
    station's link-health warning when it has one."""
    parts = [_safety(telemetry), _plan(telemetry), _tracking(telemetry), _attitude(telemetry), _link(telemetry),
             _timing(telemetry)]
    warning = telemetry.link.health.warning
    if warning:
        parts.append(f"LINK: {warning}")
    return " | ".join(parts)


def _safety(t: Telemetry) -> str:
    state = (t.safety.state or "unknown").upper()
    parts = [f"blimp {t.blimp or '?'} {state}"]
    if t.safety.estop_latched:
        parts.append("ESTOP-LATCHED")
    if t.safety.reason:
        parts.append(f"({t.safety.reason})")
    return " ".join(parts)


def _plan(t: Telemetry) -> str:
    p = t.flight_plan
    return (f"{p.controller or MISSING} {p.trajectory or MISSING} {p.phase or MISSING} "
            f"{fmt(p.t_flight, '.1f')}/{fmt(p.duration, '.1f')}s")


def _tracking(t: Telemetry) -> str:
    position = fmt_vector(t.state.position if t.state else None)
    distance = fmt(t.error.distance if t.error else None, ".3f", "m")
    yaw_error = fmt(t.error.yaw_deg if t.error else None, "+.1f", "deg")
    return f"pos {position} err {distance} yaw-err {yaw_error}"


def _attitude(t: Telemetry) -> str:
    euler = t.state.euler_deg if t.state else None
    limits = t.cbf.limits_deg if t.cbf else None
    active = t.cbf.active_fraction if t.cbf else None
    return (f"roll {fmt(item(euler, 0), '+.1f')}/{fmt(item(limits, 0), '.1f')} "
            f"pitch {fmt(item(euler, 1), '+.1f')}/{fmt(item(limits, 1), '.1f')}deg"
            f" cbf {fmt(None if active is None else 100 * active, '.0f', '%')}"
            + (f" rta {t.rta.mode}" if t.rta is not None and t.rta.mode is not None else ""))


def _link(t: Telemetry) -> str:
    mocap, imu, bridge = t.link.mocap, t.link.imu, t.link.bridge
    alive = bridge.alive
    return (f"mocap {fmt(mocap.rate_hz, '.0f', 'Hz')} {fmt(mocap.latency_ms, '.1f', 'ms')} "
            f"imu {fmt(imu.rate_hz, '.0f', 'Hz')} "
            f"bridge {MISSING if alive is None else 'up' if alive else 'DOWN'} "
            f"cmd {fmt(bridge.cmd_age_ms, '.0f', 'ms')} rej {bridge.rejected_total}")


def _timing(t: Telemetry) -> str:
    timing = t.timing
    return (f"late {fmt(timing.lateness_ms.p50, '.2f')}/{fmt(timing.lateness_ms.p99, '.2f')}ms "
            f"compute-p99 {fmt(timing.compute_ms.p99, '.2f')}ms miss {fmt(timing.missed, '.0f')}")


def waiting_line(key: str, waited_s: float) -> str:
    """The plain line shown before any telemetry arrived."""
    return f"waiting for telemetry from {key}... {waited_s:.0f} s"
