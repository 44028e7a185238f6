#!/usr/bin/env python3
"""Benchmark: the runtime assurance's per-tick cost (`RuntimeAssurance.decide`: the one-tick prediction, the
closed-form backup rollout over rta.horizon_s and its barrier checks), per blimp at 100 Hz.

The states and nominal commands are replayed from lock-step flights (line x3, helix x2, breakout), in order; each
decision is timed with time.perf_counter_ns (wall clock) and time.thread_time_ns (this thread's CPU time: on a shared
machine the wall clock's tail is the other processes' time slices, the CPU time's is the code's own). The issue's
budget: p99 <= 0.3 ms per blimp.

    python -m tools.bench_rta [--repeat N] [--neighbours K] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time

import numpy as np

from groundstation.analysis.sim import simulate
from groundstation.config import load_config
from groundstation.control import actuator_envelope
from groundstation.control.rta import RuntimeAssurance
from tools.benchlib import machine, quantiles

BUDGET_MS = 0.3
RATE_HZ = 100.0


def recorded(config) -> list[tuple[np.ndarray, np.ndarray]]:
    """(state, nominal command) of every tick of a few flights."""
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for trajectory, speed in (("line", 3.0), ("helix", 2.0), ("breakout", 1.0)):
        r = simulate(config, trajectory=trajectory, speed=speed, rate_hz=RATE_HZ, rta=False, duration_s=20.0)
        out.extend(zip(r.estimate, r.u_nominal))
    return out


def run(repeat: int, neighbours: int) -> dict:
    config = load_config()
    ticks = recorded(config)
    rta = RuntimeAssurance(config, RATE_HZ, actuator_envelope(config))
    ring = [(f"n{i}", (1.0 * np.cos(i), 1.0 * np.sin(i), -1.0), (0.0, 0.0, 0.0)) for i in range(neighbours)]
    times: list[float] = []
    cpu: list[float] = []
    gc.disable()
    try:
        for _ in range(repeat):
            for k, (x, u) in enumerate(ticks):
                if ring:
                    rta.set_neighbours(ring)
                t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
                rta.decide(k / RATE_HZ, x, u)
                c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
                times.append((t1 - t0) * 1e-6)
                cpu.append((c1 - c0) * 1e-6)
    finally:
        gc.enable()
    q = quantiles(times, suffix="_ms")
    load = os.getloadavg()[0]
    return {"machine": machine(), "load_1min": load, "ticks": len(times), "neighbours": neighbours,
            "samples": rta.rollout.samples, "budget_p99_ms": BUDGET_MS, **q,
            "cpu": quantiles(cpu, suffix="_ms"), "within_budget": bool(q.get("p99_ms", 1e9) <= BUDGET_MS)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--neighbours", type=int, default=0, help="other blimps checked in each rollout")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    result = run(args.repeat, args.neighbours)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['machine']}: {result['ticks']} decisions, {result['samples']} rollout samples, "
              f"{args.neighbours} neighbours")
        cpu = result["cpu"]
        print(f"  wall p50 {result['p50_ms']:.3f} ms, p99 {result['p99_ms']:.3f} ms, max {result['max_ms']:.3f} ms "
              f"(budget p99 {BUDGET_MS} ms: {'met' if result['within_budget'] else 'NOT met'}); load {result['load_1min']:.2f}")
        print(f"  CPU  p50 {cpu['p50_ms']:.3f} ms, p99 {cpu['p99_ms']:.3f} ms, max {cpu['max_ms']:.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
