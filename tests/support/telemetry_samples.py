"""A telemetry message of a flying blimp, as the ground station publishes it (the Foxglove tests' input)."""

from __future__ import annotations

from groundstation.records import (
    CbfStatus,
    CbfTelemetry,
    CommandTelemetry,
    LinkHealthTelemetry,
    LinkTelemetry,
    PlanTelemetry,
    ReferenceTelemetry,
    RtaMode,
    RtaTelemetry,
    SafetyState,
    SafetyTelemetry,
    StateTelemetry,
    Telemetry,
)


def telemetry(seq: int, t: float, x: float = 0.1, health: LinkHealthTelemetry | None = None) -> Telemetry:
    """`health`: the link's judged figures (None: nothing judged yet, as in a flight's first seconds)."""
    return Telemetry(seq=seq, t=t, blimp="01", safety=SafetyTelemetry(SafetyState.FLYING, "", True, False),
                     flight_plan=PlanTelemetry("fbl-cbf", "line", 1.0, "track", 2.0, 60.0),
                     state=StateTelemetry((x, 0.2, -1.0), (1.5, -3.0, 30.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None, True),
                     reference=ReferenceTelemetry((0.1, 0.0, -1.0), 0.0),
                     cbf=CbfTelemetry(CbfStatus.SOLVED, ("theta",), (5.0, 5.0), 0.4, {}),
                     command=CommandTelemetry((0.01, 0.0, -0.02, 0.0), (0.02, 0.0, -0.02, 0.0)),
                     rta=RtaTelemetry(RtaMode.BACKUP, 0.12, "predicted breach: 0.070 m from the x_max wall", 1, 0.5),
                     link=LinkTelemetry(health=health or LinkHealthTelemetry()))
