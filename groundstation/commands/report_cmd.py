"""`groundstation report LOG [--json] [--plots DIR] [--bridge-clock-offset S] [--fleet]`: the after-flight report.

LOG is one flight log (.mcap): its report. A fleet's manifest (`<stem>.fleet.json`), or a fleet member's log with
`--fleet`: the fleet's report (groundstation.analysis.fleet_report), one line per blimp and the closest approach.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="after-flight report of a flight log: tracking, CBF, safety, latency, deadlines")
    p.add_argument("log", metavar="LOG", help="flight log (.mcap), or a fleet's manifest (<stem>.fleet.json)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the terminal report")
    p.add_argument("--plots", metavar="DIR", help="also write PNG figures (path, attitude, latency) into DIR")
    p.add_argument("--bridge-clock-offset", type=float, default=None, metavar="S",
                   help="bridge clock minus ground-station clock, seconds: lets a log without same_clock report "
                        "the stages that cross the two clocks")
    p.add_argument("--fleet", action="store_true",
                   help="LOG is one fleet member's log: report the whole fleet's flight (every member's log, found "
                        "beside it, and the closest approach); implied for a <stem>.fleet.json manifest")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from groundstation.analysis.fleet_report import is_fleet_manifest

    if args.fleet or is_fleet_manifest(args.log):
        return _run_fleet(args)
    from groundstation.analysis.report import FlightLogError, ReportError, build_report
    from groundstation.analysis.report_plots import write_plots
    from groundstation.analysis.report_text import format_report

    report = _built(lambda: build_report(args.log, bridge_clock_offset_s=args.bridge_clock_offset), (FlightLogError, OSError))
    if report is None:
        return 1
    print(json.dumps(report.as_dict(), indent=2, allow_nan=False) if args.json else format_report(report))
    if args.plots:
        try:
            written = write_plots(report, args.plots)
        except (ReportError, OSError) as exc:
            print(f"groundstation report: {exc}", file=sys.stderr)
            return 1
        for path in written:
            print(f"wrote {path}", file=sys.stderr)
    return 0


def _run_fleet(args: argparse.Namespace) -> int:
    """The fleet's report: every member's log, the closest approach recomputed from them."""
    from groundstation.analysis.fleet_report import FleetReportError, build_fleet_report, format_fleet_report
    from groundstation.logs.format import FlightLogError

    if args.plots:
        print("groundstation report: --plots draws one blimp's figures: give that member's log without --fleet",
              file=sys.stderr)
        return 2
    report = _built(lambda: build_fleet_report(args.log, bridge_clock_offset_s=args.bridge_clock_offset),
                    (FleetReportError, FlightLogError, OSError))
    if report is None:
        return 1
    print(json.dumps(report.as_dict(), indent=2, allow_nan=False) if args.json else format_fleet_report(report))
    return 0


def _built(build: Callable[[], T], errors: tuple[type[Exception], ...]) -> T | None:
    """The report `build()` makes, or None once the reason it could not be made is printed."""
    try:
        return build()
    except errors as exc:
        print(f"groundstation report: {exc}", file=sys.stderr)
        return None
