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
import contextlib
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from firmware_bridge.shared.scheduling import SchedulingError, apply_scheduling
from groundstation.cli import add_config_arguments, config_from_args
from groundstation.commands.sim_cmd import add_flight_arguments
from groundstation.records import SafetyState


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
    from groundstation.fleet import fleet_members

    members = fleet_members(config, args.blimps, args.formation)
    rate = args.rate or config.loop.rate_hz
    if args.emulator and config.loop.trigger == "frame" and not args.rate:
        # The emulated camera's rate is known: the controllers are built for the rate the ticks will have, instead
        # of being rebuilt when the measured rate takes over (a stall of one OSQP setup per blimp, just before arming).
        rate = config.realism.mocap_rate_hz / config.loop.frame_divisor
    if not 20 <= rate <= 500:
        print("groundstation fly: --rate must be within 20..500 Hz", file=sys.stderr)
        return 2
    from firmware_bridge.shared.security import SecurityError
    from groundstation.logs.format import FlightLogError

    try:
        with contextlib.ExitStack() as stack:
            pki_dir = None
            if args.emulator and config.link.security == "tls":
                config, pki_dir = _with_ephemeral_pki(config, stack, [m.id for m in members])
            elif args.emulator and config.dashboard.operator is None:
                config = _local_operator(config)
            elif not args.emulator:
                from groundstation.flight.link import GroundLink

                GroundLink.check(config)  # before anything starts: no keys, no flight
            if config.link.security == "insecure":
                print("groundstation fly: WARNING: link.security is insecure: plain tcp/, commands not authenticated; "
                      "anyone on the network can fly this blimp (docs/security.md)", file=sys.stderr)
            return asyncio.run(_fly(args, config, members, rate, pki_dir))
    except FlightLogError as exc:  # e.g. the --log file exists or its directory is not writable
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2
    except SchedulingError as exc:  # loop.realtime: require, and the kernel said no
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2
    except SecurityError as exc:  # no keys, an expired certificate, a plain endpoint on a secured link
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2


def _with_ephemeral_pki(config, stack: contextlib.ExitStack, blimps: list[str]):
    """A throw-away lab PKI for an emulated flight (removed when the stack closes: after every child has stopped)."""
    from firmware_bridge.shared.typed_config import with_updates
    from groundstation.security.pki import ephemeral_pki

    pki = stack.enter_context(ephemeral_pki(blimps, link=config.link, emulator=True))
    link = pki.overlay_data(config.link)["link"]
    config = with_updates(config, {"link": {"tls": link["tls"], "operators": link["operators"]}})
    return _local_operator(config), pki.directory


def _local_operator(config):
    """An emulated flight's dashboard is its operator's: the person at this terminal (operator-local) may arm."""
    from firmware_bridge.shared.typed_config import with_updates
    from groundstation.security.pki import LOCAL_OPERATOR

    return with_updates(config, {"dashboard": {"operator": LOCAL_OPERATOR}})


async def _fly(args, config, members, rate: float, pki_dir: Path | None = None) -> int:
    import yaml

    from firmware_bridge.shared.session import own_locators
    from firmware_bridge.shared.typed_config import to_plain
    from groundstation.fleet import member_config
    from groundstation.flight.children import Children
    from groundstation.flight.flight import Flight, FlightPlan, Seat
    from groundstation.flight.link import GroundLink, open_station_session
    from groundstation.logs.flightlog import FlightLog, flight_metadata, new_log_path
    from groundstation.natnet.client import NatNetClient

    # Before the Zenoh session starts its threads (they inherit it); children choose their own.
    lc = config.loop
    scheduling = apply_scheduling(lc.realtime, lc.realtime_priority or 50, lc.cpu_affinity, who="ground station")
    realtime = scheduling.realtime
    interactive = args.dashboard == "on" or (args.dashboard == "auto" and sys.stdout.isatty())
    if not interactive and scheduling.realtime:  # a refusal has already been logged, with how to grant it
        print(scheduling.message, flush=True)

    fleet = len(members) > 1
    ids = [m.id for m in members]
    controller = args.controller or config.controller.kind
    log_path = Path(args.log) if args.log else new_log_path(config.log.directory, f"{args.trajectory}-{controller}")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log_paths = {m.id: log_path.with_name(f"{log_path.stem}-{m.id}{log_path.suffix}") if fleet else log_path
                 for m in members}
    label = log_path.stem
    children = Children(log_path.parent, label)
    plan = FlightPlan(controller, args.trajectory, args.speed, rate, args.gamma, stay=args.stay)
    natnet = config.natnet
    if args.emulator:
        scheme = "tls" if config.link.security == "tls" else "tcp"
        listen, connect = [f"{scheme}/127.0.0.1:0"], []
    else:
        listen = list(config.link.groundstation.listen)
        connect = list(dict.fromkeys([*config.link.groundstation.connect, *(e for m in members for e in m.connect)]))
    # One session for every blimp this station flies (its ACL covers exactly those); each blimp's link declares its
    # keys on it.
    session = open_station_session(config, ids, listen, connect, admin=True)
    links = [GroundLink(member_config(config, m), session=session).open() for m in members]
    logs: list = []
    outcome = None
    viewer = None
    try:
        endpoints = own_locators(session)
        for m in members:
            # Opened before any child starts: FlightLog refuses an existing path (a log is never overwritten), and a
            # flight whose children fail to start still leaves its logs.
            fleet_info = {"id": m.id, "index": m.index, "blimps": ids, "slot": list(m.slot), "rigid_body": m.rigid_body,
                          "logs": {i: p.name for i, p in log_paths.items()}} if fleet else None
            meta = flight_metadata(member_config(config, m), controller=controller, trajectory=args.trajectory,
                                   rate_hz=rate, source="emulator" if args.emulator else "lab",
                                   same_clock=bool(args.emulator), speed=args.speed, gamma=args.gamma,
                                   endpoints=endpoints, realtime=realtime, fleet=fleet_info)
            logs.append(FlightLog.open(config.log, meta, path=log_paths[m.id]))
        if args.emulator:
            config_path = log_path.with_suffix(".config.yaml")
            config_path.write_text(yaml.safe_dump(to_plain(_bridges_config(config, fleet)), sort_keys=False))
            info = children.start_emulator(config, endpoints, members=members)
            natnet = dataclasses.replace(natnet, server_address="127.0.0.1", local_address="127.0.0.1",
                                         command_port=info["command_port"], data_port=info["data_port"],
                                         transport=info["transport"], multicast_group=info["multicast_group"])
            children.start_bridges(config_path, endpoints)
        if interactive:
            from groundstation.dashboard import spawn_dashboard

            children.adopt_dashboard(spawn_dashboard(config, endpoints, None if fleet else config.blimp.id))
        if args.foxglove is not None:
            from groundstation.foxglove.live import spawn_live_view

            viewer = spawn_live_view(config, endpoints, members[0].id, args.foxglove)
        if args.run_info:
            run_info = json.dumps({"pid": os.getpid(), "children": children.pids(), "endpoints": endpoints,
                                   "log": str(log_path), "logs": {i: str(p) for i, p in log_paths.items()},
                                   "link_security": config.link.security,
                                   "pki": None if pki_dir is None else str(pki_dir)})
            Path(args.run_info).write_text(run_info)  # noqa: ASYNC240 -- a few hundred bytes, once, before the flight starts
        if not args.skip_doctor:
            for m in members:
                member_natnet = dataclasses.replace(natnet, rigid_body=m.rigid_body)
                if not await _preflight(member_config(config, m), member_natnet, session, fleet):
                    return 4
        status = None if interactive else _status_output()
        seats = [Seat(member_config(config, m), link, log, _trajectory_factory(config, plan, m, members))
                 for m, link, log in zip(members, links, logs)]
        mocap = NatNetClient(natnet, rigid_bodies=[m.rigid_body for m in members])
        flight = Flight(config, plan, mocap=mocap, seats=seats, status=status, on_flight_start=children.flight_started)
        if not interactive:
            where = " against the emulator" if args.emulator else ""
            who = f"{len(members)} blimps ({args.formation or config.fleet.formation})" if fleet else "blimp"
            print(f"flying {who}: {controller} on {args.trajectory} x{args.speed:g} at {rate:g} Hz{where}; "
                  f"log {log_path if not fleet else log_path.parent / (log_path.stem + '-<id>' + log_path.suffix)}",
                  flush=True)
        outcome = await flight.run()
    finally:
        for log in logs:
            await asyncio.get_running_loop().run_in_executor(None, log.close)
        for link in links:
            link.close()
        session.close()
        children.stop_all()
        if viewer is not None:
            viewer.terminate()
            viewer.join(5)
    if outcome is None:
        return 1
    if fleet:
        for b in outcome.blimps:
            print(f"flight ended: blimp {b.id} {b.final_state} ({b.reason})", flush=True)
        manifest = _fleet_summary(outcome, log_path)
        log_path.with_suffix(".fleet.json").write_text(json.dumps(manifest, indent=1))
        if args.json:
            print(json.dumps(manifest), flush=True)
        elif not args.no_report:
            _print_fleet_summary(manifest)
    else:
        print(f"flight ended: {outcome.final_state} ({outcome.reason})", flush=True)
        if args.json:
            print(json.dumps(_fleet_summary(outcome, log_path)), flush=True)
        elif not args.no_report:
            _print_report(log_path)
    if outcome.final_state == SafetyState.ABORTED:
        return 3
    return 0 if outcome.flown else 4


def _bridges_config(config, fleet: bool):
    """The configuration the emulated bridges read. A fleet's N bridges share this machine's cores with the station
    (in a lab each has its own Pi): they run just below the station's SCHED_FIFO priority, not above it as one
    bridge does, or every frame's tick would wait for N bridges' work (measured with 3 blimps: per-blimp
    arrival -> publish p99 7.0 / 8.9 / 11.0 ms above the station, 4.3 / 5.9 / 7.4 ms below it; docs/fleet.md)."""
    if not fleet:
        return config
    from firmware_bridge.shared.typed_config import with_updates

    station = config.loop.realtime_priority or 50
    return with_updates(config, {"bridge": {"realtime_priority": max(1, min(config.bridge.realtime_priority, station - 5))}})


def _trajectory_factory(config, plan, member, members):
    """What one fleet member flies from the pose captured at arming (None, one blimp: the plan's trajectory).

    The formation's centre is taken as the member's own start minus its slot: the blimps were placed in formation
    (the emulator starts blimp i at emulator.start_ned + its slot), and each member then needs nothing of the
    others' poses to build its reference (a swap's goal is a few cm off if a blimp stood a few cm off its slot)."""
    import numpy as np

    from groundstation.fleet import member_trajectory

    if len(members) == 1:
        return None

    def factory(start, yaw):
        centre = np.asarray(start, dtype=float) - np.asarray(member.slot, dtype=float)
        return member_trajectory(config, plan.trajectory, member, members, centre, yaw, plan.speed, start=start)

    return factory


def _fleet_summary(outcome, log_path: Path) -> dict:
    """`fly --json`: each blimp's outcome and its report's metrics, the fleet's closest approach."""
    from groundstation.analysis.report import build_report

    blimps = []
    for b in outcome.blimps:
        entry: dict = {"id": b.id, "final_state": str(b.final_state), "reason": b.reason, "flown": b.flown,
                       "log": b.log_path, "deadline_misses": b.deadline.get("deadline_misses"),
                       "releases": b.deadline.get("releases")}
        try:
            tracking = build_report(b.log_path).tracking.flying
        except Exception as exc:  # the flight is over and logged: a report problem is said, not raised
            entry["report_error"] = f"{type(exc).__name__}: {exc}"
            tracking = None
        for key in ("mean_position_error_m", "peak_roll_deg", "peak_pitch_deg"):
            entry[key] = getattr(tracking, key) if tracking is not None else None
        blimps.append(entry)
    return {"blimps": blimps, "min_separation_m": outcome.min_separation_m, "closest": outcome.closest,
            "final_state": str(outcome.final_state), "log_stem": str(log_path)}


def _print_fleet_summary(manifest: dict) -> None:
    print(f"{'blimp':<6}{'state':<10}{'mean err m':>11}{'peak roll':>10}{'peak pitch':>11}{'misses':>8}  log")
    def num(b: dict, key: str, spec: str) -> str:
        value = b.get(key)
        return format(value, spec) if isinstance(value, (int, float)) else "--"

    for b in manifest["blimps"]:
        print(f"{b['id']:<6}{b['final_state']:<10}{num(b, 'mean_position_error_m', '11.3f')}"
              f"{num(b, 'peak_roll_deg', '10.2f')}{num(b, 'peak_pitch_deg', '11.2f')}{num(b, 'deadline_misses', '8d')}  {b['log']}")
    closest = manifest.get("closest") or {}
    if manifest.get("min_separation_m") is not None:
        when = closest.get("t_flight")
        print(f"closest approach {manifest['min_separation_m']:.3f} m between {' and '.join(closest.get('between', []))}"
              + (f" at t = {when:.1f} s" if isinstance(when, (int, float)) else ""))


async def _preflight(config, natnet, session, fleet: bool = False) -> bool:
    """The doctor's quick checks before arming (docs/doctor.md): on a failure, say which and how to fix it."""
    from groundstation.doctor.runner import preflight

    t0 = time.monotonic()
    results = await preflight(config, natnet=natnet, session=session)
    who = f"blimp {config.blimp.id}: " if fleet else ""
    for r in results:
        if not r.ok or r.level == "warn":
            print(f"groundstation fly: {who}{'cannot arm: ' if not r.ok else ''}{r.line()}", file=sys.stderr, flush=True)
    passed = all(r.ok for r in results)
    if passed:
        print(f"doctor: {who}{len(results)} quick checks passed in {time.monotonic() - t0:.1f} s", flush=True)
    return passed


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


def _print_report(log_path: Path) -> None:
    try:
        from groundstation.analysis.report import build_report
        from groundstation.analysis.report_text import format_report
    except ImportError:
        return
    try:
        print(format_report(build_report(log_path)))
    except Exception as exc:  # the flight is over and logged: a report problem must not hide that
        print(f"report: {exc}", file=sys.stderr)
