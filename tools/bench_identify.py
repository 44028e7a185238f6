#!/usr/bin/env python3
"""Benchmark: `identify` on a 60 s flight log at 100 Hz (issue 22 item 6: under 30 s here).

The log is a lock-step lab-realism flight of the `sysid` trajectory cut to 60 s (`groundstation sim --trajectory
sysid --realism lab --duration 60 --log`), written once and reused with --log. Timed: reading the log and the whole
fit of every identifiable parameter (the default --params) with the configured solver budget, wall clock and this
process's CPU time (the machine is shared: the CPU time is what the fit costs; wall = CPU + waiting), and the
hypervisor's steal time meanwhile.

    python -m tools.bench_identify [--log PATH] [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from groundstation.analysis.identify import identify
from groundstation.analysis.identify_data import load_flight_data
from groundstation.analysis.identify_params import parse_components
from groundstation.config import load_config
from tools.benchlib import machine, steal_seconds

DURATION_S = 60.0
RATE_HZ = 100.0


def make_log(path: Path) -> None:
    from groundstation.analysis.sim import LockstepSimulator, SimOptions
    from groundstation.commands.sim_cmd import write_sim_log

    config = load_config()
    sim = LockstepSimulator(config, SimOptions(controller=config.controller.kind, trajectory="sysid",  # type: ignore[arg-type]
                                               rate_hz=RATE_HZ, realism="lab", duration_s=DURATION_S))
    write_sim_log(str(path), config, sim.run(), sim)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=None, help="a log to time (default: make the 60 s sysid log first)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    path = args.log
    if path is None:
        path = Path(tempfile.mkdtemp(prefix="bench-identify-")) / "sysid-60s.mcap"
        make_log(path)
    config = load_config()
    runs = []
    for _ in range(args.repeat):
        wall0, cpu0, steal0 = time.perf_counter(), time.process_time(), steal_seconds()
        data = load_flight_data(path)
        result = identify(config, parse_components(None), [data])
        runs.append({"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0,
                     "steal_s": steal_seconds() - steal0, "log_s": data.duration_s, "ticks": len(data.t),
                     "segments": result.segments, "evaluations": result.solver["evaluations"],
                     "improvement": result.misfit.get("improvement")})
    report = {"machine": machine(), "log": str(path), "runs": runs}
    if args.json:
        print(json.dumps(report))
        return 0
    print(machine())
    for r in runs:
        print(f"identify {r['log_s']:.1f} s log ({r['ticks']} ticks, {r['segments']['fitted']} fitted + "
              f"{r['segments']['held_out']} held-out segments): wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, "
              f"steal {r['steal_s']:.1f} s, {r['evaluations']} batched evaluations; held-out misfit "
              f"{100 * (r['improvement'] or 0):.0f} % below the nominal model's")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
