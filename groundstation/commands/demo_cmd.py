"""`groundstation demo` (what `make demo` runs): the helix, time-scaled, flown against the lab emulator."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="fly the paper's helix against the emulator (x2 speed, short settle) and print the report")
    p.add_argument("--dashboard", choices=["auto", "on", "off"], default="auto")
    p.add_argument("--speed", type=float, default=2.0)
    p.add_argument("--settle", type=float, default=5.0, help="seconds to hold the end point")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from groundstation.cli import main

    return main(["fly", "--emulator", "--trajectory", "helix", "--controller", "fbl-cbf", "--speed", str(args.speed),
                 "--dashboard", args.dashboard, "--set", f"trajectories.helix.settle_s={args.settle}"])
