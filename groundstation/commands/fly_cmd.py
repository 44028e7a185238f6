"""`groundstation fly`: a real-time flight against the lab emulator (`--emulator`) or a real blimp.

With --emulator, fly starts (spawned, never forked) the lab emulator (plant, Motive, gondola on ptys) and a
`firmware-bridge` attached to its pseudo-terminals, then flies through the real paths: NatNet over UDP on
127.0.0.1, Zenoh between ground station and bridge, serial bytes between bridge and gondola. Without it, fly
connects to the Motive server (`natnet`) and the bridge (`link.groundstation.connect`) of the configuration.

Security (docs/security.md): a real flight needs the lab's keys (`groundstation pki init DIR`, then `--config
DIR/link.yaml`) and stops before anything starts without them, or with an expired certificate; `--emulator`
makes a throw-away lab PKI for the flight (removed when it ends), so every link of an emulated flight is mutual TLS
with authenticated commands too, unless the configuration says `link.security: insecure`.

Exit status: 0 landed, 3 aborted (the reason is printed and logged), 4 never armed, 2 configuration error
(missing or bad keys included).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import functools
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from firmware_bridge.shared.scheduling import SchedulingError
from groundstation.cli import add_config_arguments, config_from_args
from groundstation.commands.sim_cmd import add_flight_arguments
from groundstation.records import FleetManifest, ManifestBlimp, ManifestClosest, ManifestLink, SafetyState, to_plain

if TYPE_CHECKING:  # the flight stack is imported when fly runs, not by `groundstation --help`
    from groundstation.flight.flight import FlightOutcome
    from groundstation.flight.station import Station, StationOptions


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="fly a trajectory in real time, against the emulator or a real blimp")
    add_config_arguments(p)
    add_flight_arguments(p)
    p.add_argument("--emulator", action="store_true", help="start the lab emulator and a bridge on its ptys (127.0.0.1 only)")
    p.add_argument("--log", metavar="FILE", help="flight log path (default: a new file in config log.directory)")
    p.add_argument("--dashboard", choices=["auto", "on", "off"], default="auto",
                   help="live dashboard in its own process: auto = when stdout is a terminal")
    p.add_argument("--run-info", metavar="FILE", help="write the children's pids, endpoints and log path here (JSON)")
    p.add_argument("--stay", action="store_true", help="keep the session after landing or an abort (reset and re-arm)")
    p.add_argument("--no-report", action="store_true", help="do not print the report at the end")
    p.add_argument("--foxglove", type=int, metavar="PORT",
                   help="also start the Foxglove live view (its own process) on ws://127.0.0.1:PORT (0: any, printed)")
    p.add_argument("--skip-doctor", action="store_true",
                   help="do not run the doctor's quick checks (NatNet, bridge) before arming")
    p.add_argument("--blimps", type=int, default=None, metavar="N",
                   help="with --emulator: a fleet of N emulated blimps (ids 01..N, rigid bodies blimp-01..N); 1: one blimp")
    p.add_argument("--formation", choices=["line", "grid", "circle"], default=None,
                   help="where the fleet's blimps start (default: config fleet.formation)")
    p.add_argument("--fleet", metavar="FILE",
                   help="a fleet file (a config overlay with a `fleet` section: blimps with id, rigid body, endpoints, slot)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object at the end: each blimp's outcome and metrics, the minimum separation")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Options -> station -> flight -> report; the exit status says how the flight ended."""
    if args.fleet:
        if args.blimps is not None:
            print("groundstation fly: --fleet names the blimps; --blimps is for an emulated fleet", file=sys.stderr)
            return 2
        args.config = [*args.config, args.fleet]  # the fleet file is an overlay: its `fleet` section, and any other
    if args.blimps is not None and not args.emulator:
        print("groundstation fly: --blimps needs --emulator (a lab names its blimps: --fleet FILE)", file=sys.stderr)
        return 2
    if args.blimps is not None and args.blimps < 1:
        print("groundstation fly: --blimps must be at least 1", file=sys.stderr)
        return 2
    config = config_from_args(args)
    options = _options(args, config)
    if not 20 <= options.rate_hz <= 500:
        print("groundstation fly: --rate must be within 20..500 Hz", file=sys.stderr)
        return 2
    from firmware_bridge.shared.security import SecurityError
    from groundstation.emulator.link_net import LinkUnavailable
    from groundstation.logs.format import FlightLogError

    if options.emulator:
        _warn_room(config, options)
    if config.link.security == "insecure":
        print("groundstation fly: WARNING: link.security is insecure: plain tcp/, commands not authenticated; "
              "anyone on the network can fly this blimp (docs/security.md)", file=sys.stderr)
    try:
        return asyncio.run(_fly(args, config, options))
    except (FlightLogError, SchedulingError, SecurityError, LinkUnavailable) as exc:
        # the --log file exists or its directory is not writable; loop.realtime: require, and the kernel said no;
        # no keys, an expired certificate, a plain endpoint on a secured link; an impaired link this machine cannot
        # make (not root, no nft)
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2


def _warn_room(config, options: StationOptions) -> None:
    """An emulated flight's starts are known before it flies (emulator.start_ned + each slot): say which blimps'
    references leave the room's barriers (they will be held at the wall: groundstation/control/room_fit.py)."""
    from groundstation.control.room_fit import room_excursions

    origin = config.emulator.start_ned
    starts = [[o + s for o, s in zip(origin, m.slot)] for m in options.members]
    for e in room_excursions(config, options.trajectory, options.speed, options.members, starts,
                             math.radians(config.emulator.start_yaw_deg)):
        print(f"groundstation fly: WARNING: {e.line()}", file=sys.stderr, flush=True)


def _options(args: argparse.Namespace, config) -> StationOptions:
    """The station's typed options from the command line and the configuration."""
    from groundstation.fleet import fleet_members
    from groundstation.flight.station import StationOptions

    rate = args.rate or config.loop.rate_hz
    if args.emulator and config.loop.trigger == "frame" and not args.rate:
        # The emulated camera's rate is known: the controllers are built for the rate the ticks will have, instead
        # of being rebuilt when the measured rate takes over (a stall of one OSQP setup per blimp, just before arming).
        rate = config.realism.mocap_rate_hz / config.loop.frame_divisor
    return StationOptions(
        members=tuple(fleet_members(config, args.blimps, args.formation)),
        controller=args.controller or config.controller.kind, trajectory=args.trajectory, speed=args.speed,
        rate_hz=rate, gamma=args.gamma, stay=args.stay, emulator=args.emulator,
        log_path=Path(args.log) if args.log else None, run_info=Path(args.run_info) if args.run_info else None)


async def _fly(args: argparse.Namespace, config, options: StationOptions) -> int:
    from groundstation.flight.station import Station

    interactive = args.dashboard == "on" or (args.dashboard == "auto" and sys.stdout.isatty())
    viewers = [] if args.foxglove is None else [functools.partial(_foxglove, args.foxglove)]
    async with Station(config, options, dashboard=_dashboard if interactive else None, viewers=viewers) as station:
        scheduling = station.scheduling
        if not interactive and scheduling is not None and scheduling.realtime:  # a refusal has already been logged
            print(scheduling.message, flush=True)
        if not args.skip_doctor and not await _preflight(station):
            return 4
        flight = station.flight(None if interactive else _status_output())
        if not interactive:
            print(_flying_line(args, config, station), flush=True)
        outcome = await flight.run()
    _report(args, outcome, station.log_path)
    if outcome.final_state == SafetyState.ABORTED:
        return 3
    return 0 if outcome.flown else 4


def _dashboard(config, endpoints: list[str], members):
    """The live dashboard (its own process): the fleet view for several blimps, the single-blimp view for one."""
    from groundstation.dashboard import spawn_dashboard

    return spawn_dashboard(config, endpoints, None if len(members) > 1 else members[0].id)


def _foxglove(port: int, config, endpoints: list[str], members):
    """The Foxglove live view (its own process) of the first blimp, on ws://127.0.0.1:PORT."""
    from groundstation.foxglove.live import spawn_live_view

    return spawn_live_view(config, endpoints, members[0].id, port)


def _flying_line(args: argparse.Namespace, config, station: Station) -> str:
    o, log = station.options, station.log_path
    where = " against the emulator" if o.emulator else ""
    if len(station.members) > 1:
        who = f"{len(station.members)} blimps ({args.formation or config.fleet.formation})"
        log = log.parent / (log.stem + "-<id>" + log.suffix)
    else:
        who = "blimp"
    return (f"flying {who}: {o.controller} on {o.trajectory} x{o.speed:g} at {o.rate_hz:g} Hz{where}; log {log}")


# ============================================================================================== the report
def _report(args: argparse.Namespace, outcome: FlightOutcome, log_path: Path) -> None:
    """How the flight ended; then `--json`: the manifest of every blimp's outcome and metrics; else the report: the
    fleet's table (analysis/fleet_report.py, computed once) for several blimps, the whole report for one (also
    built once: the manifest's metrics and the printed report are the same reading of the log, ~0.25 s each)."""
    print(f"flight ended: {outcome.final_state} ({outcome.reason})", flush=True)
    several = len(outcome.blimps) > 1
    if several:
        for b in outcome.blimps:
            print(f"flight ended: blimp {b.id} {b.final_state} ({b.reason})", flush=True)
    fleet_report = _fleet_report(outcome) if several else None
    single = None if several else _single_report(log_path)
    manifest = _manifest(outcome, log_path, fleet_report, single)
    if several:
        log_path.with_suffix(".fleet.json").write_text(manifest.to_json(indent=1))
    if args.json:
        print(manifest.to_json(), flush=True)
    elif args.no_report:
        return
    elif fleet_report is not None:
        from groundstation.analysis.fleet_report import format_fleet_report

        closest = None if manifest.closest is None else to_plain(manifest.closest)
        print(format_fleet_report(dataclasses.replace(fleet_report, station_min_separation_m=manifest.min_separation_m,
                                                      station_closest=closest)))
    elif single is not None:
        _print_report(single)


def _fleet_report(outcome: FlightOutcome):
    """The fleet's report from its logs (the first blimp's metadata names the others); None if it cannot be built
    (each blimp's manifest entry then says why)."""
    from groundstation.analysis.fleet_report import build_fleet_report

    try:
        return build_fleet_report(outcome.blimps[0].log_path)
    except Exception as exc:  # the flight is over and logged: a report problem is said, not raised
        print(f"report: {type(exc).__name__}: {exc}", file=sys.stderr)
        return None


def _single_report(log_path: Path) -> tuple[Any, str | None]:
    """One blimp's report (analysis/report.py) and None, or None and why it could not be built."""
    try:
        from groundstation.analysis.report import build_report
    except ImportError:  # an install without the analysis: no report, and nothing wrong with the flight
        return None, None
    try:
        return build_report(log_path), None
    except Exception as exc:  # the flight is over and logged: a report problem is said, not raised
        return None, f"{type(exc).__name__}: {exc}"


def _manifest(outcome: FlightOutcome, log_path: Path, fleet_report, single: tuple[Any, str | None] | None) -> FleetManifest:
    """Every blimp's outcome (the station's view) and its report's metrics, and the closest approach measured live."""
    reports = {} if fleet_report is None else {b.id: b for b in fleet_report.blimps}
    blimps = []
    for b in outcome.blimps:
        metrics, error = _metrics(reports.get(b.id), single)
        link = None if b.link is None else ManifestLink(b.link.delivery_ratio, b.link.delay_p99_ms, b.link.longest_gap_ms)
        blimps.append(ManifestBlimp(b.id, b.final_state, b.reason, b.flown, b.log_path, b.deadline.deadline_misses,
                                    b.deadline.releases, *metrics, report_error=error, link=link))
    c = outcome.closest
    closest = None if c is None else ManifestClosest(c.t if math.isfinite(c.t) else None, c.ids)
    return FleetManifest(tuple(blimps), None if c is None else c.distance_m, closest, outcome.final_state, str(log_path))


def _metrics(member, single: tuple[Any, str | None] | None) -> tuple[tuple[float | None, float | None, float | None], str | None]:
    """(mean position error, peak roll, peak pitch) while flying, from the fleet's report of this blimp, or from
    its own report (one blimp: `single`); and why there are none."""
    if member is not None:
        return (member.mean_position_error_m, member.peak_roll_deg, member.peak_pitch_deg), None
    if single is None:
        return (None, None, None), "the fleet's report could not be built"
    report, error = single
    flying = None if report is None else report.tracking.flying
    if flying is None:
        return (None, None, None), error
    return (flying.mean_position_error_m, flying.peak_roll_deg, flying.peak_pitch_deg), None


async def _preflight(station: Station) -> bool:
    """The doctor's quick checks before arming (docs/doctor.md), every blimp's at once (one NatNet probe, the
    bridges looked for concurrently: a fleet is checked in about the time of one blimp, and one blimp is a fleet of
    one); on a failure, say which and how to fix it, naming the blimp in a fleet."""
    from groundstation.doctor.runner import preflight_fleet

    t0 = time.monotonic()
    members = station.members
    fleet = await preflight_fleet([station.member_config(m) for m in members], natnet=station.natnet,
                                  session=station.session)
    several = len(members) > 1
    verdicts = [_say_checks(results, f"blimp {m.id}: " if several else "") for m, results in zip(members, fleet)]
    passed = all(verdicts)  # every blimp's lines said
    if passed:
        who = f"{len(members)} blimps, " if several else ""
        print(f"doctor: {who}{sum(map(len, fleet))} quick checks passed in {time.monotonic() - t0:.1f} s", flush=True)
    return passed


def _say_checks(results, who: str) -> bool:
    """Print the failing and warning lines (`who` names the blimp in a fleet); whether every check passed."""
    for r in results:
        if not r.ok or r.level == "warn":
            print(f"groundstation fly: {who}{'cannot arm: ' if not r.ok else ''}{r.line()}", file=sys.stderr, flush=True)
    return all(r.ok for r in results)


def _status_output():
    """The plain status line once a second (the dashboard's, without rich), never blocking the loop."""
    from groundstation.dashboard.status import status_line

    write = _status_writer()
    return lambda telemetry: write(status_line(telemetry))


def _status_writer():
    """A writer for one status line per second that can never block the loop (the line is dropped instead)."""
    fd = sys.stdout.fileno()

    def write(line: str) -> None:
        data = (line + "\n").encode()
        blocking = os.get_blocking(fd)
        try:
            os.set_blocking(fd, False)
            os.write(fd, data)
        except (BlockingIOError, OSError):
            pass
        finally:
            os.set_blocking(fd, blocking)

    return write


def _print_report(single: tuple[Any, str | None]) -> None:
    report, error = single
    if report is None:  # the flight is over and logged: a report problem must not hide that
        if error is not None:
            print(f"report: {error}", file=sys.stderr)
        return
    from groundstation.analysis.report_text import format_report

    print(format_report(report))
