#!/usr/bin/env python3
"""How long a horizon and how fine a step the NMPC fits in its loop: helix, lab realism, a grid of (N, step).

For `nmpc` (IPOPT) at 20 Hz and `nmpc-rti` at 100 Hz, each grid point is one closed-loop simulation of the whole
helix; a point *fits* when the per-tick compute p99 is within the budget (default: 0.8 x 50 ms = 40 ms for
nmpc, 0.5 x 10 ms = 5 ms for nmpc-rti) and at least 99 % of the ticks were solved on time. One simulation at a
time (the compute time is the measurement); run it under `nice` on a shared machine.

    python -m tools.nmpc_sweep [--kind nmpc|nmpc-rti|both] [--grid N:STEP,N:STEP,...] [--set KEY=VALUE ...] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from firmware_bridge.shared.typed_config import build, merge, to_plain
from groundstation.analysis.sim import LockstepSimulator, SimOptions
from groundstation.config import SystemConfig, parse_assignment

GRIDS = {
    # (N, step): the paper's step with longer horizons, then a 1 s and a 2 s horizon with finer steps.
    "nmpc": [(10, 0.05), (20, 0.05), (30, 0.05), (40, 0.05), (50, 0.05), (10, 0.1), (30, 1 / 30), (40, 0.025),
             (20, 0.1), (10, 0.2)],
    "nmpc-rti": [(10, 0.05), (15, 0.05), (20, 0.05), (10, 0.1), (15, 1 / 15), (20, 0.1), (10, 0.2), (15, 0.1)],
}
RATES = {"nmpc": 20.0, "nmpc-rti": 100.0}
SECTION = {"nmpc": "ipopt", "nmpc-rti": "rti"}


def run(kind: str, n: int, step: float, overrides: dict) -> dict:
    section = SECTION[kind]
    raw = merge(overrides, {"controller": {"nmpc": {section: {"horizon_steps": n, "step_s": step}}}})
    config = build(SystemConfig, merge(to_plain(SystemConfig()), raw))
    sim = LockstepSimulator(config, SimOptions(kind, "helix", 1.0, RATES[kind], "lab", None))
    res = sim.run()
    m = res.metrics()
    ms = res.compute_s * 1e3
    ladder = m["solver_status"]
    on_time = ladder.get("solved", 0) / max(1, sum(ladder.values()))
    p99 = float(np.percentile(ms, 99))
    budget_ms = 1e3 * m["solver_budget_s"]
    return {"kind": kind, "rate_hz": RATES[kind], "N": n, "step_s": step, "horizon_s": n * step, "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": p99, "max_ms": float(ms.max()), "budget_ms": budget_ms, "solved_on_time": on_time,
            "fits": bool(p99 <= budget_ms and on_time >= 0.99), "build_s": sim.controller.build_time_s,
            "mean_position_error_m": m["mean_position_error_m"], "peak_roll_deg": m["peak_roll_deg"],
            "peak_pitch_deg": m["peak_pitch_deg"], "iterations_mean": m["solver_iterations_mean"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=["nmpc", "nmpc-rti", "both"], default="both")
    ap.add_argument("--grid", default=None, help="N:STEP,N:STEP,... (default: the built-in grid)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    overrides: dict = {}
    for text in args.overrides:
        overrides = merge(overrides, parse_assignment(text))
    kinds = ["nmpc", "nmpc-rti"] if args.kind == "both" else [args.kind]
    rows = []
    for kind in kinds:
        grid = GRIDS[kind] if args.grid is None else [(int(a), float(b)) for a, b in (p.split(":") for p in args.grid.split(","))]
        for n, step in grid:
            row = run(kind, n, step, overrides)
            rows.append(row)
            if not args.json:
                print(f"| {kind} | {row['rate_hz']:g} Hz | {n} | {1e3 * step:.1f} | {row['horizon_s']:.2f} | {row['p50_ms']:.2f} | "
                      f"{row['p99_ms']:.2f} | {row['max_ms']:.1f} | {row['budget_ms']:.0f} | {100 * row['solved_on_time']:.1f} % | "
                      f"{'yes' if row['fits'] else 'no'} | {row['mean_position_error_m']:.4f} | {row['peak_roll_deg']:.2f} | "
                      f"{row['iterations_mean']:.1f} | {row['build_s']:.2f} |", flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
