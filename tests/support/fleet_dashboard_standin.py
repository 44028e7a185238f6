"""A stand-in fleet dashboard, run as its own process by the router tests (never imported by pytest).

    python tests/support/fleet_dashboard_standin.py --connect '["tls/10.77.5.1:7447"]' --link routed.yaml --duration 10

The fleet dashboard's own Zenoh side and model (`DashboardLink` of no blimp on a `dashboard` session: one
subscriber on blimp/*/telemetry; `poll_telemetry` into a `FleetDashboardState`), without the terminal: prints
`SEEN ["01", ...]` whenever a blimp is first seen, and at the end (--duration, or SIGTERM)
`FLEET {"ids": [...], "messages": {...}, "bad": n}`. The session is closed on every path.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import yaml

from firmware_bridge.shared.security import DASHBOARD
from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from groundstation.dashboard.app import poll_telemetry
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.link import DashboardLink


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True, help="JSON list of endpoints (the router's)")
    p.add_argument("--link", required=True, metavar="FILE", help="a config file whose `link` section is used")
    p.add_argument("--duration", type=float, default=30.0)
    args = p.parse_args()
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    link = build(LinkSettings, yaml.safe_load(Path(args.link).read_text())["link"])
    endpoints = json.loads(args.connect)
    session = open_session(connect=endpoints, link=link, role=DASHBOARD)
    try:
        fleet = DashboardLink(session, link)
        state = FleetDashboardState(time.monotonic(), 1.0, tuple(endpoints), link.key_prefix)
        print("READY", flush=True)
        t0 = time.monotonic()
        while not stop["flag"] and time.monotonic() - t0 < args.duration:
            before = state.ids
            poll_telemetry(fleet, state, time.monotonic())
            if state.ids != before:
                print("SEEN " + json.dumps(state.ids), flush=True)
            time.sleep(0.02)
        received = {i: b.received for i, b in state.blimps.items()}
        print("FLEET " + json.dumps({"ids": state.ids, "messages": received, "bad": state.bad}), flush=True)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
