"""Telemetry for dashboards: one `groundstation.records.Telemetry` message built from a pilot's newest tick.

Built after a tick (never inside one), at `telemetry.rate_hz`; the message layout is defined once, in
groundstation.records, and documented in docs/dashboard.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware_bridge.shared.wire import RejectReason
from groundstation.flight.pilot import Pilot
from groundstation.records import (
    ENGAGED_STATUSES,
    BridgeLinkTelemetry,
    CbfTelemetry,
    CommandTelemetry,
    ErrorTelemetry,
    ImuLinkTelemetry,
    LatencyTelemetry,
    LinkHealthTelemetry,
    LinkTelemetry,
    MocapLinkTelemetry,
    PlanTelemetry,
    RatesSource,
    ReferencePhase,
    ReferenceTelemetry,
    RtaTelemetry,
    SafetyEventTelemetry,
    SafetyTelemetry,
    StateTelemetry,
    Telemetry,
    TimingTelemetry,
)
from groundstation.rotations import wrap_pi

REJECT_REASONS = tuple(r.name.lower() for r in RejectReason)
EVENTS_SHOWN = 6


def build_telemetry(pilot: Pilot, now: float, seq: int, flight: str, mocap_stats: Any, snapshot: dict[str, Any]) -> Telemetry:
    """The telemetry message of `pilot` at `now`; `snapshot` is the deadline monitor's `live()` (or `snapshot()`)."""
    last = pilot.last
    sup = pilot.supervisor
    mocap = pilot.last_mocap
    bs = pilot.bridge_status

    def stat(name: str) -> LatencyTelemetry:
        entry = snapshot.get(f"{name}_us") or {}
        return LatencyTelemetry(_ms(entry.get("p50")), _ms(entry.get("p99")), _ms(entry.get("max")))

    ref = last.ref
    state = reference = error = command = None
    x = last.x
    if x is not None and last.valid:
        state = StateTelemetry(tuple(x[6:9].tolist()), tuple(np.degrees(x[9:12]).tolist()), tuple(x[0:3].tolist()),
                               tuple(np.degrees(x[3:6]).tolist()), RatesSource(last.rates_source), True)
    if ref is not None:
        reference = ReferenceTelemetry(tuple(ref.y[:3].tolist()), math.degrees(ref.y[3]))
    if last.error is not None:
        err = last.error
        error = ErrorTelemetry(tuple(err[:3].tolist()), float(np.linalg.norm(err[:3])), math.degrees(wrap_pi(float(err[3]))))
    if last.u is not None and last.u_nominal is not None:
        command = CommandTelemetry(tuple(float(v) for v in last.u), tuple(float(v) for v in last.u_nominal))
    counts = pilot.cbf_counts
    total = sum(counts.values()) or 1
    engaged = sum(n for s, n in counts.items() if s in ENGAGED_STATUSES)
    limits = pilot.config.controller.cbf
    health = pilot.link_figures
    return Telemetry(
        seq=seq, t=now, blimp=pilot.config.blimp.id, flight=flight,
        safety=SafetyTelemetry(sup.state, sup.reason, sup.fans_may_run, sup.estop_latched,
                               tuple(SafetyEventTelemetry(e.t, e.state, e.reason) for e in sup.events[-EVENTS_SHOWN:])),
        flight_plan=PlanTelemetry(pilot.controller.name, pilot.plan.trajectory, pilot.plan.speed,
                                  ref.phase if ref is not None else ReferencePhase.IDLE,
                                  last.t_flight if math.isfinite(last.t_flight) else None,
                                  pilot.trajectory.duration if pilot.trajectory is not None else None),
        state=state, reference=reference, error=error, command=command,
        cbf=CbfTelemetry(last.status, last.active, (limits.phi_limit_deg, limits.theta_limit_deg), engaged / total,
                         dict(counts)),
        rta=_rta(pilot),
        link=LinkTelemetry(
            mocap=MocapLinkTelemetry(pilot.mocap_rate.rate(now), mocap_stats.total_latency_s * 1e3,
                                     (now - mocap.t_arrival) * 1e3 if mocap else None,
                                     bool(mocap.tracking_valid) if mocap else False, mocap_stats.received,
                                     mocap_stats.malformed, mocap_stats.missing),
            imu=ImuLinkTelemetry(pilot.imu_rate.rate(now), (now - pilot.imu_arrival) * 1e3, RatesSource(last.rates_source)),
            bridge=BridgeLinkTelemetry(
                pilot.link.bridge_alive, bs.state.name.lower() if bs else "unknown",
                bs.last_cmd_age_s * 1e3 if bs is not None and bs.last_cmd_age_s is not None else None,
                dict(zip(REJECT_REASONS, bs.rejected)) if bs else {}, bs.trips_total if bs else 0),
            health=LinkHealthTelemetry(health.delivery_ratio, health.delay_p99_ms, health.longest_gap_ms,
                                       "; ".join(health.warnings) or None),
        ),
        timing=TimingTelemetry(pilot.plan.rate_hz, snapshot["ticks"], snapshot["deadline_misses"], snapshot["streak"],
                               stat("lateness"), stat("compute"), stat("sample_age")),
    )


def _rta(pilot: Pilot) -> RtaTelemetry | None:
    rta, last = pilot.rta, pilot.last
    if rta is None:
        return None
    return RtaTelemetry(last.rta_mode, last.rta_margin_m if math.isfinite(last.rta_margin_m) else None, rta.reason or None,
                        rta.counters.engagements, rta.counters.backup_ticks / pilot.plan.rate_hz)


def _ms(us: float | None) -> float | None:
    return None if us is None else us / 1000.0
