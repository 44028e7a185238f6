"""`groundstation router [--config FILE ...] [--listen ENDPOINT ...] [--blimps IDS]`: the lab's Zenoh router.

    groundstation router --config lab.yaml --config lab-pki/link.yaml --blimps 01,02,03,04

Stations, bridges and dashboards on other machines reach each other through it (`link.topology: router`, each
connecting to it: docs/fleet-across-machines.md). It listens on `link.router.listen` (or --listen), as the `router`
role with the lab's keys, and lets each certificate send and receive only its own flows for the blimps it serves
(--blimps, else `fleet.blimps`, else `blimp.id`; docs/security.md section 10). It prints `LOCATORS [...]` (the real
endpoints, JSON) and `READY` on stdout, one line per link that comes or goes on stderr, and Zenoh's own warnings
(a refused TLS handshake is one) on stderr too. It runs until SIGINT or SIGTERM.

Exit status: 0 after a signal, 2 for a configuration error (missing or bad keys, a plain endpoint on a secured link,
a bad --blimps), 1 if Zenoh cannot listen (e.g. the port is taken).
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from groundstation.cli import add_config_arguments

    p = sub.add_parser("router", help="the lab's Zenoh router: stations, bridges and dashboards on several machines "
                                      "meet there; it applies the access control by role")
    add_config_arguments(p)
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. quic/0.0.0.0:7447 (repeatable; replaces link.router.listen)")
    p.add_argument("--blimps", metavar="ID,ID,...",
                   help="the blimps it serves (its ACL names each one's keys; default: fleet.blimps, else blimp.id)")
    p.add_argument("--zenohd-config", metavar="FILE",
                   help="write the config of a zenohd that does the same (zenohd -c FILE: same endpoints, keys and ACL) "
                        "and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import signal
    import sys
    import threading

    import zenoh

    from firmware_bridge.shared.security import SecurityError
    from firmware_bridge.shared.session import route_zenoh_log
    from groundstation.cli import config_from_args
    from groundstation.router.run import LabRouter, RouterError, serve, served_blimps

    config = config_from_args(args)
    link = config.link
    listen = list(args.listen or link.router.listen)
    try:
        blimps = served_blimps(config, args.blimps)
    except RouterError as exc:
        print(f"groundstation router: {exc}", file=sys.stderr)
        return 2
    if link.security == "insecure":
        print("groundstation router: WARNING: link.security is insecure: plain tcp/, no access control; anyone on the "
              "network can fly every blimp behind this router (docs/security.md)", file=sys.stderr)
    if link.topology != "router":
        print("groundstation router: note: link.topology is direct in this configuration; stations, bridges and "
              "dashboards reach the router only with link.topology: router (they are its clients)", file=sys.stderr)
    if args.zenohd_config:
        return _write_zenohd_config(args.zenohd_config, link, listen, blimps)
    stop = threading.Event()

    def on_signal(_signum, _frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    out = route_zenoh_log()  # before the session: Zenoh's Rust log goes to stderr, our lines stay on stdout
    print(f"groundstation router: serving blimps {', '.join(blimps)} on {', '.join(listen)}", file=sys.stderr, flush=True)
    try:
        serve(LabRouter(link, listen, blimps), stop, out, sys.stderr)
    except SecurityError as exc:  # no keys, an expired certificate, a plain endpoint on a secured link
        print(f"groundstation router: refusing to start: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:  # a port in use, a malformed endpoint
        print(f"groundstation router: cannot start: {exc}", file=sys.stderr)
        return 1
    return 0


def _write_zenohd_config(path: str, link, listen: list[str], blimps: list[str]) -> int:
    import json
    import sys

    from firmware_bridge.shared.security import SecurityError
    from groundstation.router.run import zenohd_config

    try:
        config = zenohd_config(link, listen, blimps)
    except SecurityError as exc:
        print(f"groundstation router: {exc}", file=sys.stderr)
        return 2
    header = (f"// zenohd -c {path}: the lab's router for blimps {', '.join(blimps)}, as `groundstation router` runs it\n"
              "// (written by groundstation router --zenohd-config; docs/fleet-across-machines.md)\n")
    with open(path, "w") as f:
        f.write(header + json.dumps(config, indent=2) + "\n")
    print(f"groundstation router: wrote {path}: zenohd -c {path}", file=sys.stderr)
    return 0
