#!/usr/bin/env python3
"""Benchmark: the real-time loop of `groundstation fly --emulator`, measured end to end over a long flight.

Flies the helix (its settle phase stretched to fill the duration) against the lab emulator and reads the log:
- NatNet datagram arrival (kernel receive stamp) -> command published, for the first command from each datagram;
- camera mid-exposure -> motor packet written by the bridge (ticks joined to the bridge's per-command timing);
- deadline misses from the deadline monitor, each classified: inside a whole-VM stall (the hypervisor's steal
  counter grew by >= 20 ms within 0.5 s of it, or the frame itself reached us late: the emulator, which sends it,
  stalled too), or not (the station's own doing);
- watchdog releases, frames lost and coalesced, release lateness (frame-triggered: arrival -> tick start);
- the ground-station process's CPU share (user + system over the flight, all its threads).
Targets (issue 11, default configuration): arrival -> published p99 <= 1.0 ms, exposure -> motor packet written
p99 <= 9 ms, zero misses outside whole-VM stalls; with a busy loop on every core (--hogs): misses <= 1 % and
exposure -> written p99 <= 15 ms.

    python -m tools.bench_loop --minutes 10                                   # default: frame-triggered, 120 Hz camera
    python -m tools.bench_loop --minutes 10 --mocap-rate 360 --divisor 3      # a 360 Hz camera, 120 Hz control
    python -m tools.bench_loop --minutes 10 --hogs 2                          # a busy loop on each core
    python -m tools.bench_loop --minutes 10 --trigger timer --sync free --mocap-rate 120   # the old default
    python -m tools.bench_loop --minutes 2 --links tcp,tls --rounds 3     # the secured link's cost, interleaved

`--links`: tls (the default, as `fly --emulator` flies: mutual TLS with a throw-away PKI, signed commands) and/or
tcp (`link.security: insecure`); with both, each round flies once on each in turn and a side-by-side table ends
the output.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

from groundstation.logs.reader import read_records
from groundstation.records import ACTIVE_STATES, BridgeTimingRecord, DeadlineRecord, TickRecord
from tools.benchlib import (
    StealSampler,
    add_link_options,
    link_kinds,
    machine,
    machine_cpu_seconds,
    over_links,
    print_side_by_side,
    quantiles,
    write_results,
)

STALL_STEAL_S = 0.020  # steal growth within STALL_WINDOW_S of a miss that marks a whole-VM stall
STALL_WINDOW_S = 0.5
LATE_FRAME_S = 0.015  # exposure -> arrival beyond this: the emulator (the frame's sender) was stalled too


def ms_quantiles(values_s: Iterable[float]) -> dict[str, float | int]:
    """Quantiles of durations in seconds, in milliseconds."""
    return quantiles(values_s, scale=1e3, suffix="_ms", levels=(50, 99, 99.9))


def analyse(log: Path, steal: StealSampler | None) -> dict:
    ticks: list[TickRecord] = []
    timing: dict[int, BridgeTimingRecord] = {}
    deadline: DeadlineRecord | None = None
    for _, rec in read_records(log, [TickRecord, BridgeTimingRecord, DeadlineRecord]):
        if isinstance(rec, TickRecord):
            ticks.append(rec)
        elif isinstance(rec, BridgeTimingRecord):
            timing[rec.seq] = rec
        elif isinstance(rec, DeadlineRecord):
            deadline = rec
    s = (deadline.summary if deadline else None) or {}
    budget = float(s.get("budget_us", 1e4)) / 1e6
    flying = [t for t in ticks if t.safety in ACTIVE_STATES]
    e2e, fresh = [], []
    last_arrival = None
    misses_total = misses_in_stalls = 0
    for t in ticks:
        late = t.t_publish is not None and t.t_release is not None and t.t_publish - t.t_release > budget
        swallowed = t.missed or 0
        if not (late or swallowed):
            continue
        n = swallowed + int(late)
        misses_total += n
        frame_late = (t.mocap_arrival is not None and t.mocap_exposure is not None
                      and t.mocap_arrival - t.mocap_exposure > LATE_FRAME_S)
        stolen = steal is not None and t.t_start is not None and steal.steal_around(t.t_start, STALL_WINDOW_S) >= STALL_STEAL_S
        if frame_late or stolen:
            misses_in_stalls += n
    for t in flying:
        bt = timing.get(t.seq) if t.seq is not None else None
        if bt is not None and t.mocap_exposure is not None:
            e2e.append(bt.t_written - t.mocap_exposure)
        arrival = t.mocap_arrival
        if arrival is not None and arrival != last_arrival and t.t_publish is not None:
            fresh.append(t.t_publish - arrival)  # the first command computed from this datagram
        last_arrival = arrival
    published_to_received = [timing[t.seq].t_received - t.t_publish for t in flying
                             if t.seq in timing and t.t_publish is not None]
    return {
        "ticks": len(ticks), "ticks_flying": len(flying), "trigger": s.get("trigger", "timer"),
        "rate_hz": s.get("rate_hz"), "budget_ms": budget * 1e3,
        "releases": s.get("releases"), "deadline_misses": s.get("deadline_misses"),
        "misses_recounted": misses_total, "misses_in_whole_vm_stalls": misses_in_stalls,
        "misses_outside_stalls": misses_total - misses_in_stalls,
        "longest_streak": s.get("longest_streak"), "watchdog_releases": s.get("watchdog_releases"),
        "dropped_frames": s.get("dropped_frames"), "coalesced_frames": s.get("missed_releases"),
        "lateness_us": s.get("lateness_us"), "compute_us": s.get("compute_us"),
        "arrival_to_publish": ms_quantiles(fresh),
        "exposure_to_written": ms_quantiles(e2e),
        "publish_to_received": ms_quantiles(published_to_received),
        "received_to_written": ms_quantiles([b.t_written - b.t_received for b in timing.values()]),
        "cpu": deadline.cpu if deadline else None,
        "natnet": deadline.natnet if deadline else None,
    }


def _hog() -> None:
    os.nice(0)
    while True:  # a busy loop under the normal scheduler: what another user's job does to the machine
        pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0, help="loop.rate_hz (frame-triggered: the expected rate)")
    ap.add_argument("--trigger", choices=["frame", "timer"], default="frame")
    ap.add_argument("--divisor", type=int, default=1, help="loop.frame_divisor")
    ap.add_argument("--sync", choices=["free", "mocap"], default="free", help="trigger timer only")
    ap.add_argument("--mocap-rate", type=float, default=120.0, help="the emulated Motive's frame rate")
    ap.add_argument("--realtime", choices=["auto", "require", "off"], default="auto",
                    help="loop/bridge/emulator.realtime (SCHED_FIFO where allowed)")
    ap.add_argument("--prepare-lead", type=float, default=None, help="loop.prepare_lead_s (0: off)")
    ap.add_argument("--skip-doctor", action="store_true", help="fly without the doctor's pre-arm checks")
    ap.add_argument("--hogs", type=int, default=0, help="busy-loop processes beside the flight (one per core: 2)")
    ap.add_argument("--abort-streak", type=int, default=1000,
                    help="safety.missed_deadline_streak for the run (default 1000: a benchmark measures stalls instead "
                         "of aborting on the first one; flights use 10)")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--keep", metavar="DIR", help="keep the flight's files here")
    add_link_options(ap)
    args = ap.parse_args()
    kinds = link_kinds(args)
    directory = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-loop-"))
    directory.mkdir(parents=True, exist_ok=True)

    def fly(r: int, kind: str) -> dict:
        name = "bench" if args.rounds == 1 and len(kinds) == 1 else f"bench-{r + 1}-{kind}"
        return fly_once(args, directory / f"{name}.mcap", kind)

    results = over_links(args, fly)
    print_side_by_side(results, args.rounds, "ms", f"{'arrival->published p50':>23} {'p99':>7} {'published->bridge rx p50':>25} {'p99':>7} "
                       f"{'station CPU %':>13} {'load':>5}", _side_by_side_cells)
    write_results(args.json, results)
    return 0


def _side_by_side_cells(res: dict) -> str:
    a, b = res["arrival_to_publish"], res["publish_to_received"]
    cpu = res.get("cpu") or {}
    return (f"{a.get('p50_ms', 0):23.3f} {a.get('p99_ms', 0):7.3f} {b.get('p50_ms', 0):25.3f} {b.get('p99_ms', 0):7.3f} "
            f"{100 * cpu.get('share_of_one_core', 0):13.1f} {res['load_average_end']:5.2f}")


def fly_once(args: argparse.Namespace, log: Path, kind: str) -> dict:
    """One benchmark flight on link `kind` (tls or tcp); prints its figures and returns them."""
    settle = max(args.minutes * 60 - 40.0, 1.0)
    cmd = [sys.executable, "-m", "groundstation", "fly", "--emulator", "--dashboard", "off", "--no-report",
           "--trajectory", "helix", "--rate", str(args.rate), "--log", str(log),
           "--set", f"trajectories.helix.settle_s={settle}", "--set", f"loop.trigger={args.trigger}",
           "--set", f"loop.frame_divisor={args.divisor}", "--set", f"loop.sync={args.sync}",
           "--set", f"realism.mocap_rate_hz={args.mocap_rate}", "--set", "safety.arm_timeout_s=60",
           "--set", f"safety.missed_deadline_streak={args.abort_streak}",
           "--set", f"loop.realtime={args.realtime}", "--set", f"bridge.realtime={args.realtime}",
           "--set", f"emulator.realtime={args.realtime}"]
    if kind == "tcp":
        cmd += ["--set", "link.security=insecure"]
    if args.skip_doctor:
        cmd += ["--skip-doctor"]
    if args.prepare_lead is not None:
        cmd += ["--set", f"loop.prepare_lead_s={args.prepare_lead}"]
    hogs = [multiprocessing.get_context("spawn").Process(target=_hog, daemon=True) for _ in range(args.hogs)]
    for h in hogs:
        h.start()
    steal = StealSampler()
    steal.start()
    t0 = time.monotonic()
    before = machine_cpu_seconds()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)  # the exit status goes in the result
    finally:
        for h in hogs:
            h.kill()
        steal.stop.set()
    after = machine_cpu_seconds()
    machine_cpu = {k: after[k] - before[k] for k in after} if before and after else {}
    result = {
        "machine": f"{machine()}, load average {os.getloadavg()[0]:.2f} at the end",
        "command": " ".join(cmd[2:]), "exit": proc.returncode, "wall_s": time.monotonic() - t0,
        "mocap_rate_hz": args.mocap_rate, "hogs": args.hogs, "realtime": args.realtime,
        "link": kind, "load_average_end": os.getloadavg()[0], "machine_cpu_s": machine_cpu,
        "scheduling": [line for line in proc.stdout.splitlines() if "SCHED" in line],
        **analyse(log, steal),
    }
    lat = result["lateness_us"] or {}
    print(f"{result['machine']}\n{result['trigger']}-triggered, {result['rate_hz']:g} Hz ticks, Motive at "
          f"{args.mocap_rate:g} Hz, {args.hogs} hogs, realtime {args.realtime}, link {kind}: {result['ticks']} ticks, exit "
          f"{proc.returncode}")
    print(f"misses {result['deadline_misses']} of {result['releases']} releases (budget {result['budget_ms']:.2f} ms): "
          f"{result['misses_in_whole_vm_stalls']} in whole-VM stalls, {result['misses_outside_stalls']} outside; "
          f"longest streak {result['longest_streak']}; watchdog releases {result['watchdog_releases']}, frames lost "
          f"{result['dropped_frames']}, coalesced {result['coalesced_frames']}")
    print(f"release lateness  p50 {lat.get('p50', 0) / 1e3:.3f} ms  p99 {lat.get('p99', 0) / 1e3:.3f} ms  "
          f"p99.9 {lat.get('p99.9', 0) / 1e3:.3f} ms  max {lat.get('max', 0) / 1e3:.3f} ms")
    for key in ("arrival_to_publish", "publish_to_received", "received_to_written", "exposure_to_written"):
        p = result[key]
        if p.get("n"):
            print(f"{key:<20} p50 {p['p50_ms']:.3f} ms  p99 {p['p99_ms']:.3f} ms  p99.9 {p['p99.9_ms']:.3f} ms  "
                  f"max {p['max_ms']:.3f} ms  (n={p['n']})")
    cpu = result.get("cpu") or {}
    if cpu:
        print(f"ground-station CPU: {100 * cpu['share_of_one_core']:.1f} % of one core over {cpu['wall_s']:.0f} s")
    if machine_cpu:
        busy = sum(v for k, v in machine_cpu.items() if k not in ("idle", "iowait", "steal"))
        print(f"machine: busy {busy:.1f} s, idle {machine_cpu['idle']:.1f} s, steal {machine_cpu['steal']:.2f} s "
              f"over {result['wall_s']:.0f} s wall on {os.cpu_count()} CPUs")
    if proc.returncode not in (0,):
        print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
    return result

if __name__ == "__main__":
    raise SystemExit(main())
