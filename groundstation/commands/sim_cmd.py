"""`groundstation sim`: the lock-step simulator (faster than real time), with the paper's metrics."""

from __future__ import annotations

import argparse
import json
import sys

from groundstation.cli import add_config_arguments, config_from_args
from groundstation.records import ControllerKind, TrajectoryKind

METRIC_LABELS = [
    ("mean_position_error_m", "mean position error", "m", 4),
    ("rms_position_error_m", "RMS position error", "m", 4),
    ("mean_yaw_error_deg", "mean |psi error|", "deg", 3),
    ("peak_roll_deg", "peak |phi|", "deg", 3),
    ("peak_pitch_deg", "peak |theta|", "deg", 3),
]


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """--controller/--trajectory/--speed/--rate/--gamma, shared by sim and fly."""
    p.add_argument("--controller", type=ControllerKind, choices=list(ControllerKind), default=None,
                   help="default: config controller.kind")
    p.add_argument("--trajectory", type=TrajectoryKind, choices=list(TrajectoryKind), default=TrajectoryKind.HELIX)
    p.add_argument("--speed", type=float, default=1.0, help="speed factor K of the motion (the paper's 'aggressive' runs)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="control rate (default: config loop.rate_hz)")
    p.add_argument("--gamma", type=float, default=None, help="override the CBF gammas (default: as flown for the trajectory)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="lock-step simulation of one flight (or a fleet's) with the paper's metrics")
    add_config_arguments(p)
    add_flight_arguments(p)
    p.add_argument("--realism", choices=["ideal", "lab"], default=None, help="default: config sim.realism")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: the whole trajectory)")
    p.add_argument("--plant-config", action="append", default=[], metavar="FILE",
                   help="the plant's vehicle from these config files (repeatable, merged) instead of the controller's: "
                        "re-fly the same blimp with an identified overlay (`--config OVERLAY --plant-config BASE`)")
    p.add_argument("--rta", choices=["on", "off"], default=None,
                   help="runtime assurance: the monitor and the backup (default: config rta.enabled, on)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--log", metavar="FILE", help="write a flight log (MCAP, as flown: metadata, tick and truth records); "
                   "a fleet writes one per blimp, FILE with -<id> before its suffix")
    p.add_argument("--blimps", type=int, default=1, metavar="N",
                   help="simulate a fleet of N blimps flying together (default 1: the single-blimp simulation)")
    p.add_argument("--formation", choices=["line", "grid", "circle"], default=None,
                   help="the fleet's formation (default: config fleet.formation), spacing fleet.spacing_m")
    p.add_argument("--no-separation", action="store_true",
                   help="fly the fleet without the separation barrier (fleet.separation off)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from groundstation.analysis.sim import LockstepSimulator, SimOptions

    config = config_from_args(args)
    if args.rate is not None and not 20 <= args.rate <= 500:
        print("groundstation sim: --rate must be within 20..500 Hz", file=sys.stderr)
        return 2
    if args.blimps < 1:
        print("groundstation sim: --blimps must be at least 1", file=sys.stderr)
        return 2
    plant_vehicle = None
    if args.plant_config:
        from groundstation.config import load_config

        plant_vehicle = load_config(args.plant_config).vehicle
    options = SimOptions(controller=args.controller or config.controller.kind, trajectory=args.trajectory, speed=args.speed,
                         rate_hz=args.rate, realism=args.realism, duration_s=args.duration, gamma=args.gamma,
                         plant_vehicle=plant_vehicle, rta=None if args.rta is None else args.rta == "on")
    if args.blimps > 1:
        if plant_vehicle is not None:
            print("groundstation sim: --plant-config flies one blimp (not a fleet)", file=sys.stderr)
            return 2
        return run_fleet(args, config, options)
    sim = LockstepSimulator(config, options)
    result = sim.run()
    metrics = result.metrics()
    metrics.update(result.rta_metrics(config.room))
    if args.log:
        write_sim_log(args.log, config, result, sim)
        metrics["log"] = args.log
    if args.json:
        print(json.dumps(metrics))
    else:
        print_metrics(metrics)
    return 0


def run_fleet(args: argparse.Namespace, config, options) -> int:
    """`sim --blimps N`: the fleet in lock step; one JSON object with a `blimps` list and the closest approach."""
    from pathlib import Path

    from groundstation.analysis.fleet_sim import FleetSimulator
    from groundstation.fleet import member_config

    sim = FleetSimulator(config, options, args.blimps, args.formation, separation=False if args.no_separation else None)
    result = sim.run()
    metrics = result.metrics()
    if args.log:
        path = Path(args.log)
        logs = []
        for member, member_result in zip(result.members, result.results):
            member_path = str(path.with_name(f"{path.stem}-{member.id}{path.suffix}"))
            write_sim_log(member_path, member_config(sim.config, member), member_result, sim)
            logs.append(member_path)
        metrics["logs"] = logs
    if args.json:
        print(json.dumps(metrics))
    else:
        print_fleet_metrics(metrics)
    return 0


def print_fleet_metrics(m: dict) -> None:
    """The terminal summary of one simulated fleet flight: a line per blimp, then the closest approach."""
    barrier = "with" if m["separation"] else "without"
    print(f"{len(m['blimps'])} blimps in a {m['formation']}, {m['controller']} on {m['trajectory']} x{m['speed']:g} at "
          f"{m['rate_hz']:g} Hz, {m['realism']} realism, {barrier} the separation barrier: {m['simulated_s']:.1f} s "
          f"simulated in {m['wall_time_s']:.2f} s")
    print(f"  {'id':<6} {'mean pos. err':>13} {'final err':>10} {'mean |psi|':>10} {'peak |phi|':>10} {'peak |theta|':>12} "
          f"{'CBF active':>10}")
    for b in m["blimps"]:
        print(f"  {b['id']:<6} {b['mean_position_error_m']:11.4f} m {b['final_position_error_m']:8.3f} m "
              f"{b['mean_yaw_error_deg']:6.2f} deg {b['peak_roll_deg']:6.2f} deg {b['peak_pitch_deg']:8.2f} deg "
              f"{100 * b['cbf_active_fraction']:8.1f} %")
    closest = m["closest"]
    if closest is not None:
        print(f"  closest approach {m['min_separation_m']:.3f} m at t = {closest['t']:.2f} s, between "
              f"{closest['between'][0]} and {closest['between'][1]}")


def print_metrics(m: dict) -> None:
    """The terminal summary of one simulated flight."""
    print(f"{m['controller']} on {m['trajectory']} x{m['speed']:g} at {m['rate_hz']:g} Hz, {m['realism']} realism: "
          f"{m['simulated_s']:.1f} s simulated in {m['wall_time_s']:.2f} s")
    for key, label, unit, digits in METRIC_LABELS:
        print(f"  {label:<22} {m[key]:.{digits}f} {unit}")
    print(f"  CBF active on {100 * m['cbf_active_fraction']:.1f} % of {m['ticks']} ticks "
          f"(relaxed {m['cbf_infeasible']}, solver fallbacks {m['cbf_solver_failed']}); controller errors {m['controller_errors']}")
    print(f"  controller compute p50 {m['compute_p50_us']:.0f} us, p99 {m['compute_p99_us']:.0f} us, max {m['compute_max_us']:.0f} us")
    if m.get("rta"):
        print(f"  runtime assurance: {m['rta_switches']} switches to the backup, on it {100 * m['rta_backup_fraction']:.1f} % "
              f"of the ticks")
    print(f"  closest to a wall  {m['room_min_margin_m']:.3f} m (surface to wall)")
    if m.get("aborted"):
        print(f"  aborted: {m['reason']}")
    if "solver_status" in m:
        ladder = ", ".join(f"{k} {v}" for k, v in m["solver_status"].items())
        print(f"  NMPC ladder: {ladder}; mean iterations {m['solver_iterations_mean']:.1f}; budget {1e3 * m['solver_budget_s']:.1f} ms")


def write_sim_log(path: str, config, result, sim) -> None:
    """The simulated flight as a flight log (the same records a real flight writes: metadata, tick, truth)."""
    import time

    from groundstation.logs.flightlog import FlightLog, flight_metadata

    opts = result.options
    meta = flight_metadata(config, controller=opts.controller, trajectory=opts.trajectory, rate_hz=result.rate_hz,
                           source="sim", realism=opts.realism, speed=opts.speed)
    with FlightLog(path, meta, flush_interval_s=config.log.flush_interval_s) as log:
        t0 = time.monotonic()  # records carry monotonic-like times: the flight starts when the log does
        for (t, tick), (_, truth) in zip(result.tick_records(t0), result.truth_records(t0)):
            log.write_record(tick, t)
            log.write_record(truth, t)
        for t, record in result.event_records(t0):
            log.write_record(record, t)
