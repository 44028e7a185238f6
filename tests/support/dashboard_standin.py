"""A stand-in ground station for the dashboard tests, run as its own process (pytest only imports `telemetry_at`).

    python tests/support/dashboard_standin.py --listen tcp/127.0.0.1:0 --id 01 --rate 20 [--hold]

Listens (the dashboard connects, as it does to the real ground station), prints one JSON line per event on
stdout and flushes it:
    {"event": "locators", "locators": [...]}                        once, first
    {"event": "operator", "key", "action", "seq", "source"}         each operator request received
    {"event": "estop", "key", "source", "seq", "reason"}            each e-stop received
    {"event": "undecodable", "key", "error"}                        a payload on those keys that does not decode
    {"event": "published", "seq"}                                   once a second while publishing
Publishes realistic telemetry (a blimp on a circle, roll and pitch oscillating against 5 degree CBF limits) at
--rate and reacts like a ground station: arm -> armed then flying, disarm -> disarmed, e-stop -> aborted with the
e-stop latched, reset -> disarmed. Lines on stdin steer it: `go` (start or resume publishing; with --hold nothing
is published before it), `pause` (stop publishing, keep the session), `bad` (publish one undecodable payload on
the telemetry key, then nothing for 0.25 s), `quit`. SIGTERM also ends it; the session is closed on every path.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from zenoh.handlers import FifoChannel

from firmware_bridge.shared.keys import key
from firmware_bridge.shared.session import open_session, own_locators
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from firmware_bridge.shared.wire import WireError, decode_estop
from groundstation.records import OperatorRequest, RecordError

CIRCLE_RADIUS_M = 1.0
CIRCLE_PERIOD_S = 30.0
CBF_LIMIT_DEG = 5.0


def telemetry_at(seq: int, t: float, blimp: str = "01", safety: dict[str, Any] | None = None,
                 t_flight: float | None = None) -> dict[str, Any]:
    """One realistic telemetry message (every field of the documented layout) at ground-station time `t`."""
    tf = t if t_flight is None else t_flight
    w = 2 * math.pi / CIRCLE_PERIOD_S
    ref = [CIRCLE_RADIUS_M * math.cos(w * tf), CIRCLE_RADIUS_M * math.sin(w * tf), -1.0]
    err = [0.04 * math.sin(0.7 * tf), -0.03 * math.cos(0.5 * tf), 0.01 * math.sin(1.3 * tf)]
    pos = [r + e for r, e in zip(ref, err)]
    yaw_ref = math.degrees(w * tf + math.pi / 2)
    yaw_err = 2.0 * math.sin(0.4 * tf)
    roll = 4.2 * math.sin(1.9 * tf)
    pitch = 3.1 * math.cos(1.4 * tf)
    active = [name for name, angle in (("phi", roll), ("theta", pitch)) if abs(angle) > 0.8 * CBF_LIMIT_DEG]
    u_nom = [0.012 * math.cos(w * tf), 0.012 * math.sin(w * tf), -0.02, 0.0002]
    u = [x * (0.8 if active else 1.0) for x in u_nom]
    ticks = int(50 * t)
    return {
        "v": 1, "seq": seq, "t": t, "blimp": blimp, "flight": "standin-flight",
        "safety": safety or {"state": "disarmed", "reason": "", "armed": False, "estop_latched": False, "events": []},
        "flight_plan": {"controller": "fbl_cbf", "trajectory": "circle", "speed": 1.0, "phase": "track",
                        "t_flight": tf, "duration": 60.0},
        "state": {"position": pos, "euler_deg": [roll, pitch, yaw_ref + yaw_err],
                  "velocity_body": [w * CIRCLE_RADIUS_M, 0.0, 0.0], "rates_dps": [8.0 * math.cos(1.9 * tf), 0.0, 12.0],
                  "rates_source": "imu", "valid": True},
        "reference": {"position": ref, "yaw_deg": yaw_ref},
        "error": {"position": err, "distance": math.sqrt(sum(e * e for e in err)), "yaw_deg": yaw_err},
        "command": {"u": u, "u_nominal": u_nom},
        "cbf": {"status": "solved", "active": active, "limits_deg": [CBF_LIMIT_DEG, CBF_LIMIT_DEG],
                "active_fraction": 0.18, "counts": {"solved": ticks, "fallback": 0}},
        "link": {"mocap": {"rate_hz": 120.0 + math.sin(t), "latency_ms": 4.0 + 0.5 * math.sin(3 * t),
                           "age_ms": 6.0, "tracking_valid": True, "received": int(120 * t), "malformed": 0, "missing": 2},
                 "imu": {"rate_hz": 100.0, "age_ms": 7.0, "source": "bno055"},
                 "bridge": {"alive": True, "state": "running", "cmd_age_ms": 12.0 + 3 * math.sin(t),
                            "rejected": {"stale": 1}, "failsafe_trips": 0}},
        "timing": {"rate_hz": 50.0, "ticks": ticks, "missed": 0, "streak": 0,
                   "lateness_ms": {"p50": 0.11, "p99": 1.2, "max": 3.4},
                   "compute_ms": {"p50": 0.9, "p99": 1.8, "max": 4.2},
                   "sample_age_ms": {"p50": 9.0, "p99": 14.0, "max": 22.0}},
    }


class Safety:
    """The ground station's safety state, as far as the dashboard can see it."""

    def __init__(self) -> None:
        self.state, self.reason, self.estop_latched, self.armed_at = "disarmed", "", False, None
        self.events: list[dict[str, Any]] = []

    def _go(self, state: str, reason: str, t: float) -> None:
        self.state, self.reason = state, reason
        self.events = [*self.events, {"t": t, "state": state, "reason": reason}][-20:]

    def apply(self, action: str, t: float) -> None:
        if action == "estop":
            self.estop_latched = True
            self._go("aborted", "e-stop (dashboard)", t)
        elif action == "arm" and self.state == "disarmed" and not self.estop_latched:
            self.armed_at = t
            self._go("armed", "operator arm", t)
        elif action == "disarm":
            self._go("disarmed", "operator disarm", t)
        elif action == "reset" and self.state == "aborted":
            self.estop_latched = False
            self._go("disarmed", "operator reset", t)

    def tick(self, t: float) -> None:
        if self.state == "armed" and self.armed_at is not None and t - self.armed_at > 1.0:
            self._go("flying", "take-off", t)

    def as_dict(self) -> dict[str, Any]:
        return {"state": self.state, "reason": self.reason, "armed": self.state in ("armed", "flying", "landing"),
                "estop_latched": self.estop_latched, "events": list(self.events)}


def emit(**event: Any) -> None:
    print(json.dumps(event), flush=True)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--listen", default="tcp/127.0.0.1:0")
    p.add_argument("--id", default="01")
    p.add_argument("--rate", type=float, default=20.0)
    p.add_argument("--hold", action="store_true", help="publish nothing until `go` on stdin")
    args = p.parse_args()
    flags = {"stop": False, "publish": not args.hold, "bad": 0}
    signal.signal(signal.SIGTERM, lambda *_: flags.__setitem__("stop", True))

    def read_stdin() -> None:  # a plain thread: it only flips flags, the Zenoh calls stay in the main loop
        for line in sys.stdin:
            word = line.strip()
            if word == "go":
                flags["publish"] = True
            elif word == "pause":
                flags["publish"] = False
            elif word == "bad":
                flags["bad"] += 1
            elif word == "quit":
                flags["stop"] = True

    threading.Thread(target=read_stdin, daemon=True).start()
    link = build(LinkSettings, {"security": "insecure"})  # a plain tcp/ listener: the view's tests are not about security
    keys = {name: key(link, args.id, name) for name in ("telemetry", "estop")}
    keys["operator"] = key(link, args.id, "operator", "*")  # every operator's requests (blimp/<id>/operator/<name>)
    session = open_session(listen=[args.listen], link=link, admin=True)
    try:
        emit(event="locators", locators=own_locators(session))
        pub = session.declare_publisher(keys["telemetry"])
        operator_sub = session.declare_subscriber(keys["operator"], FifoChannel(64))
        estop_sub = session.declare_subscriber(keys["estop"], FifoChannel(64))
        safety = Safety()
        t0 = time.monotonic()
        period = 1.0 / args.rate
        seq, next_tick, last_report, quiet_until = 0, t0, t0, t0
        while not flags["stop"]:
            now = time.monotonic()
            t = now - t0
            for sample in iter(operator_sub.try_recv, None):
                try:
                    request = OperatorRequest.from_wire(sample.payload.to_bytes())
                except RecordError as exc:
                    emit(event="undecodable", key=str(sample.key_expr), error=str(exc))
                    continue
                emit(event="operator", key=str(sample.key_expr), action=str(request.action), seq=request.seq,
                     source=request.source)
                safety.apply(str(request.action), t)
            for sample in iter(estop_sub.try_recv, None):
                try:
                    estop = decode_estop(sample.payload.to_bytes())
                except WireError as exc:
                    emit(event="undecodable", key=str(sample.key_expr), error=str(exc))
                    estop = None
                if estop is not None:
                    emit(event="estop", key=str(sample.key_expr), source=int(estop.source), seq=estop.seq,
                         reason=estop.reason)
                safety.apply("estop", t)  # like the bridge: any sample on the key latches it
            safety.tick(t)
            if flags["bad"]:
                # alone on the key for a few ticks: a viewer polling a ring of one must get to see it
                flags["bad"] -= 1
                pub.put(b"\x00 not telemetry")
                quiet_until = now + 0.25
            if flags["publish"] and now >= quiet_until:
                seq += 1
                pub.put(json.dumps(telemetry_at(seq, t, args.id, safety.as_dict())).encode())  # plain JSON, as any sender
                if now - last_report >= 1.0:
                    last_report = now
                    emit(event="published", seq=seq)
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
