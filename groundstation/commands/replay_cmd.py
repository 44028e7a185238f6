"""`groundstation replay LOG`: re-run the estimator and the controller on a flight log."""

from __future__ import annotations

import argparse
import json

from groundstation.records import ControllerKind


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="re-run estimator and controller on a flight log; compare with what flew")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--controller", type=ControllerKind, choices=list(ControllerKind),
                   help="replay another controller on the same inputs")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override an option of the logged configuration (repeatable)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from firmware_bridge.shared.typed_config import merge
    from groundstation.analysis.replay import replay
    from groundstation.config import parse_assignment

    overrides: dict = {}
    for text in args.overrides:
        overrides = merge(overrides, parse_assignment(text))
    try:
        result = replay(args.log, overrides, args.controller)
    except ValueError as exc:
        print(f"groundstation replay: {exc}")
        return 1
    if args.json:
        print(json.dumps(result.as_dict()))
        return 0
    same = not overrides and not args.controller
    print(f"{args.log}: {result.ticks} ticks, {result.controlled} with the controller ({result.controller})")
    print(f"  state estimate vs logged: max difference {result.state_error_max:.3g}")
    print(f"  command vs logged (nominal): max {result.command_error_max:.3g}, p99 {result.command_error_p99:.3g}"
          + (f"  (the same configuration: {_expectation(result)})" if same else "  (changed configuration)"))
    if result.controller_errors:
        print(f"  controller errors: {result.controller_errors}")
    return 0


def _expectation(result) -> str:
    """What a replay with the flight's own configuration should show, and whether it does."""
    verdict = "reproduced" if result.reproduces() else "NOT reproduced"
    if result.same_numerics:
        return f"this machine's numerics are the flight's, expected exactly 0: {verdict}"
    where = "another machine's numerics" if result.same_numerics is False else "the log does not say whose numerics"
    return f"{where}, expected within {result.tolerance:g}: {verdict}"
