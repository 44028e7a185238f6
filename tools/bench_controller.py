#!/usr/bin/env python3
"""Benchmark: one FBL + HOCBF control tick (FBL, HOCBF rows, OSQP QP), and the lock-step simulator's speed.

`--controller KIND` replays the same recorded states through another controller (lqr, fbl, nmpc, nmpc-rti); for the
NMPC the states are FBL + HOCBF's, so its warm start follows a trajectory it did not fly itself (tools/bench_compute.py
measures every controller in its own closed loop).

Ticks are replayed from simulated lab flights (the states and references the controller really meets), in order,
so OSQP's warm start behaves as in flight. Reported separately: every tick, and the ticks where the QP had to run
(the nominal FBL command violated a barrier or the fans' envelope), and the ticks where it did not (the nominal
command is the answer, no QP). Wall clock (time.perf_counter_ns), not CPU time.

`--neighbours K` times fbl-cbf as one blimp of a fleet: K other blimps on a 1 m ring around it (d = 0.8 m), passed
with `set_neighbours` before every step (inside the timing), so every tick computes K separation rows and the QP
carries them.

    python -m tools.bench_controller [--repeat N] [--controller KIND] [--neighbours K] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import time
from typing import Any

import numpy as np

from groundstation.analysis.sim import LockstepSimulator, SimOptions
from groundstation.config import SystemConfig
from groundstation.control import make_controller
from groundstation.trajectory import cbf_gamma_override
from tools.benchlib import machine, quantiles

PAPER_MEDIAN_MS = 9.0  # Python + Gurobi, CPU time of one call (gt-mab.md section 5)
NEIGHBOUR_RING_M = 1.0  # --neighbours: where the other blimps are (d = 0.8 m)


def recorded_flights(config):
    """(states, references, rate, gamma) of a few lab flights: nominal and aggressive."""
    runs = [("helix", 1.0, 20.0), ("sawtooth", 1.0, 20.0), ("line", 3.0, 100.0), ("sawtooth", 8.0, 100.0)]
    out = []
    for trajectory, speed, rate in runs:
        sim = LockstepSimulator(config, SimOptions("fbl-cbf", trajectory, speed, rate, "lab"))
        res = sim.run()
        refs = [sim.trajectory(float(t)) for t in res.t]
        gamma = cbf_gamma_override(trajectory, config.trajectories)
        out.append((f"{trajectory} x{speed:g} @ {rate:g} Hz", res.estimate, refs, rate, gamma))
    return out


def ring(x, count, radius=NEIGHBOUR_RING_M):
    """`count` neighbours on a horizontal ring of `radius` around the blimp at x, at rest (NED): the blimp's own
    motion closes on some of them, so their rows are computed every tick and now and then bind."""
    p = np.asarray(x[6:9], dtype=float)
    return [(f"{j + 2:02d}", p + radius * np.array([np.cos(a), np.sin(a), 0.0]), np.zeros(3))
            for j, a in enumerate(np.linspace(0.0, 2 * np.pi, count, endpoint=False) + 0.3)]


def time_ticks(config, flights, repeat, kind="fbl-cbf", neighbours=0):
    all_ns, qp_ns, inactive_ns, statuses, osqp_ns = [], [], [], {}, []
    for _, states, refs, rate, gamma in flights:
        for _ in range(repeat):
            controller = make_controller(kind, config, rate, gamma=gamma, fleet_size=neighbours + 1)
            for k, (x, ref) in enumerate(zip(states, refs)):
                around = ring(x, neighbours) if neighbours else None  # built outside the timing: the flight has them
                t0 = time.perf_counter_ns()
                if around is not None:
                    controller.set_neighbours(around)
                out = controller.step(k / rate, x, ref)
                dt = time.perf_counter_ns() - t0
                all_ns.append(dt)
                status = out.cbf.status if out.cbf else (out.solver.status if out.solver else "none")
                statuses[status] = statuses.get(status, 0) + 1
                if out.cbf is not None:
                    (inactive_ns if status == "inactive" else qp_ns).append(dt)
                    if status != "inactive" and out.cbf.iterations > 0:  # 0: answered exactly (HocbfFilter, least_distance)
                        osqp_ns.append(dt)
    return np.array(all_ns) / 1e3, np.array(qp_ns) / 1e3, np.array(inactive_ns) / 1e3, statuses, np.array(osqp_ns) / 1e3


_SPEED_FLIGHT: list[Any] = []  # (state, reference) pairs of the calibration flight, simulated once a process


def machine_speed_us(seconds: float = 1.0) -> float:
    """How fast this machine runs the station's code now, in one figure comparable across runs and days: the median
    of `time_ticks`' ticks the barrier let be (the "inactive" row of this benchmark), on one recorded line x3 at 100 Hz
    (ideal realism) replayed for at least `seconds` (~2 s more the first call: the simulation). On 2026-12-24 the
    shared guest of docs/results.md read 54.7 and 55.2 us here when this benchmark's row read 58.2 and 56.7 (run
    alternately); that row was 49-51 us on its fastest phase and 68-74 us on its slowest. A fleet's figures are only
    comparable between runs whose speed is alike (tools/bench_fleet.py prints it before every flight)."""
    from groundstation.config import load_config

    config = load_config()
    if not _SPEED_FLIGHT:
        sim = LockstepSimulator(config, SimOptions("fbl-cbf", "line", 3.0, 100.0, "ideal"))
        result = sim.run()
        _SPEED_FLIGHT.extend(zip(result.estimate, [sim.trajectory(float(t)) for t in result.t]))
    flight = [("line x3 @ 100 Hz", [x for x, _ in _SPEED_FLIGHT], [ref for _, ref in _SPEED_FLIGHT], 100.0, None)]
    inactive: list[np.ndarray] = []
    end = time.monotonic() + seconds
    while not inactive or time.monotonic() < end:
        inactive.append(time_ticks(config, flight, 1)[2])
    ticks = np.concatenate(inactive)
    return float(np.median(ticks)) if len(ticks) else math.nan


def sim_speed(config):
    out = {}
    for realism in ("ideal", "lab"):
        sim = LockstepSimulator(config, SimOptions("fbl-cbf", "line", 1.0, 100.0, realism))
        t0 = time.perf_counter()
        res = sim.run()
        out[realism] = {"simulated_s": float(res.t[-1]), "wall_s": time.perf_counter() - t0, "physics_step_s": sim.dt}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controller", default="fbl-cbf", choices=["fbl-cbf", "fbl", "lqr", "nmpc", "nmpc-rti"])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--neighbours", type=int, default=0, metavar="K",
                    help="fbl-cbf of a fleet: K neighbours on a 1 m ring around the blimp, set before every step "
                         "(the separation barrier's K rows; set_neighbours is inside the timing)")
    ap.add_argument("--no-sim-speed", action="store_true", help="skip the lock-step simulator's speed")
    args = ap.parse_args()
    config = SystemConfig()
    flights = recorded_flights(config)
    # As in a flight (groundstation/realtime/gc_pauses.py): everything built before the loop is frozen out of the
    # collector. Without it the timings depend on how many objects the recorded flights left alive (a collection
    # of them lands inside some ticks), not on the controller.
    gc.collect()
    gc.freeze()
    all_us, qp_us, inactive_us, statuses, osqp_us = time_ticks(config, flights, args.repeat, args.controller,
                                                              args.neighbours)
    result = {
        "machine": machine(),
        "controller": args.controller,
        "neighbours": args.neighbours,
        "flights": [f[0] for f in flights],
        "tick_all": quantiles(all_us, suffix="_us", levels=(50, 99)),
        "tick_qp_ran": quantiles(qp_us, suffix="_us", levels=(50, 99)),
        "tick_barrier_inactive": quantiles(inactive_us, suffix="_us", levels=(50, 99)),
        "tick_osqp_ran": quantiles(osqp_us, suffix="_us", levels=(50, 99)),
        "statuses": statuses,
        "paper_median_ms": PAPER_MEDIAN_MS,
        "speedup_vs_paper_median": PAPER_MEDIAN_MS * 1e3 / float(np.median(all_us)),
        "sim_60s_100hz_1khz": {} if args.no_sim_speed else sim_speed(config),
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"machine: {result['machine']}")
    for key, label in (("tick_all", "every tick"), ("tick_qp_ran", "ticks where the QP ran"),
                       ("tick_barrier_inactive", "ticks the barrier let be"),
                       ("tick_osqp_ran", "ticks OSQP was called")):
        p = result[key]
        if not p["n"]:
            print(f"{args.controller} tick, {label:<24} none")
            continue
        print(f"{args.controller} tick, {label:<24} p50 {p['p50_us']:7.1f} us  p99 {p['p99_us']:7.1f} us  "
              f"max {p['max_us']:8.1f} us  (n={p['n']})")
    print(f"statuses: {statuses}")
    print(f"paper (Python + Gurobi): median {PAPER_MEDIAN_MS} ms -> {result['speedup_vs_paper_median']:.0f}x faster at the median")
    for realism, s in result["sim_60s_100hz_1khz"].items():
        print(f"lock-step sim, {realism:<5}: {s['simulated_s']:.0f} s at 100 Hz control, "
              f"{1 / s['physics_step_s']:.0f} Hz physics in {s['wall_s']:.2f} s")


if __name__ == "__main__":
    main()
