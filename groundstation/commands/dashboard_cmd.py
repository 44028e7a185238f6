"""`groundstation dashboard [--config FILE ...] [--blimp ID | --fleet] [--connect ENDPOINT ...] [--operator NAME]
[--plain]`: the live view of one blimp, or of every blimp on the network. On the lab's secured link pass the lab's
overlay: `--config DIR/link.yaml` (docs/security.md). Without --operator (or dashboard.operator) it is a viewer:
telemetry and e-stop; an operator's dashboard (the certificate operator-NAME) may also arm, disarm, reset, land."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from groundstation.cli import add_config_arguments

    p = sub.add_parser("dashboard", help="live view of a blimp (telemetry over Zenoh); keys: space E-STOP, q quit the "
                                         "view (never the flight); an operator's also a arm, d disarm, r reset")
    add_config_arguments(p)
    p.add_argument("--blimp", metavar="ID", help="blimp id (default: config blimp.id)")
    p.add_argument("--fleet", action="store_true",
                   help="every blimp whose telemetry arrives (one line each, the selected one in detail); keys: "
                        "arrows/1-9 select, space E-STOP ALL, x e-stop selected, a/d/r/l arm/disarm/reset/land selected")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint of the ground station, e.g. quic/127.0.0.1:7448, or of the lab's router "
                        "(repeatable; default: config link.dashboard.connect, else link.groundstation.listen)")
    p.add_argument("--operator", metavar="NAME",
                   help="open the dashboard as operator NAME (the certificate operator-NAME; may arm, disarm, reset, "
                        "land; default: config dashboard.operator, else a viewer: telemetry and e-stop only)")
    p.add_argument("--plain", action="store_true",
                   help="print a status line a second instead of the live view (the default when stdout is not a terminal)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    import zenoh

    from firmware_bridge.shared.security import SecurityError
    from groundstation.cli import config_from_args
    from groundstation.dashboard.app import run_dashboard

    config = config_from_args(args)
    if args.operator:
        from firmware_bridge.shared.typed_config import ConfigError, with_updates

        try:
            config = with_updates(config, {"dashboard": {"operator": args.operator}})
        except ConfigError as exc:
            print(f"groundstation dashboard: --operator: {exc.message}", file=sys.stderr)
            return 2
    endpoints = args.connect or list(config.link.dashboard.connect) or list(config.link.groundstation.listen)
    blimp_id = None if args.fleet else args.blimp or config.blimp.id  # None: every blimp whose telemetry arrives
    try:
        return run_dashboard(config, endpoints, blimp_id, plain=True if args.plain else None)
    except zenoh.ZError as exc:  # e.g. a malformed --connect endpoint: say so without a traceback
        print(f"groundstation dashboard: Zenoh: {exc}", file=sys.stderr)
        return 2
    except SecurityError as exc:  # no keys, an expired certificate, a plain endpoint on a secured link
        print(f"groundstation dashboard: {exc}", file=sys.stderr)
        return 2
