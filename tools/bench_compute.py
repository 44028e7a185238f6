#!/usr/bin/env python3
"""Every controller's per-tick compute time, side by side in one run, beside the paper's figures.

Each controller flies the helix in its own closed loop (lock-step simulation, lab realism: the states it really
meets, its own warm starts), at 20 Hz and at 100 Hz, one after the other in this one process. The time is the wall
clock of `controller.step` (time.perf_counter), as the simulator records it; the paper gives the mean CPU time of
one call (Python + Gurobi for the CBF, Python + CasADi/IPOPT for the NMPC). Also: construction time (the NLP and
its derivatives are generated once, before a flight) and how many ticks were not solved within the budget.

    python -m tools.bench_compute [--duration S] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

from groundstation.analysis.sim import LockstepSimulator, SimOptions
from groundstation.config import SystemConfig
from groundstation.control import make_controller
from tools.benchlib import machine, quantiles

PAPER_MS = {"lqr": 0.3, "fbl": 1.0, "fbl-cbf": 9.87, "nmpc": 63.9}  # mean per call, section V (20 Hz, hardware loop)
CONTROLLERS = ("lqr", "fbl", "fbl-cbf", "nmpc", "nmpc-rti")


def measure(config: SystemConfig, controller: str, rate: float, duration: float | None) -> dict:
    t0 = time.perf_counter()
    make_controller(controller, config, rate)  # construction alone (the simulator builds its own below)
    build_s = time.perf_counter() - t0
    sim = LockstepSimulator(config, SimOptions(controller, "helix", 1.0, rate, "lab", duration))
    res = sim.run()
    ms = res.compute_s * 1e3
    m = res.metrics()
    ladder = m.get("solver_status") or {}
    return {"controller": controller, "rate_hz": rate, "ticks": len(ms), "build_s": build_s,
            **quantiles(ms, suffix="_ms", levels=(50, 99)), "mean_ms": float(ms.mean()),
            "not_solved_on_time": int(sum(v for k, v in ladder.items() if k != "solved")),
            "budget_ms": 1e3 * m["solver_budget_s"] if "solver_budget_s" in m else None,
            "mean_position_error_m": m["mean_position_error_m"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="seconds of the helix (default: all of it, 60 s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    config = SystemConfig()
    rows = [measure(config, c, rate, args.duration) for rate in (20.0, 100.0) for c in CONTROLLERS]
    if args.json:
        print(json.dumps({"machine": machine(), "rows": rows}, indent=1))
        return
    print(f"machine: {machine()}")
    print("| controller | rate | ticks | p50 [ms] | p99 [ms] | max [ms] | mean [ms] | budget [ms] | not solved on time | build [s] "
          "| paper, mean [ms] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        budget = f"{r['budget_ms']:.1f}" if r["budget_ms"] is not None else ""
        late = f"{r['not_solved_on_time']} ({100 * r['not_solved_on_time'] / r['ticks']:.1f} %)" if r["budget_ms"] is not None else ""
        paper = f"{PAPER_MS[r['controller']]:g}" if r["controller"] in PAPER_MS and r["rate_hz"] == 20.0 else ""
        print(f"| {r['controller']} | {r['rate_hz']:g} Hz | {r['ticks']} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.3f} | "
              f"{r['mean_ms']:.3f} | {budget} | {late} | {r['build_s']:.2f} | {paper} |")


if __name__ == "__main__":
    main()
