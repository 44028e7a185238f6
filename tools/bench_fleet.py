#!/usr/bin/env python3
"""Benchmark a fleet flight against the whole emulator on this machine: N blimps x camera rate.

Each run is one real `groundstation fly --emulator --blimps N --formation grid --trajectory line --speed 4`: the
station (one process: one NatNet client, N pilots, one Zenoh session), the lab emulator (one process: N plants, one
Motive stream of N bodies, N gondolas on ptys), the N blimps' real bridges (N `firmware-bridge` processes, or one
hub process: `--bridges`, emulator.bridges) and the log writer (one for the fleet: log.writer), all on this
machine's cores. Ticks are frame-triggered; the emulated camera runs at --rate (so a 100 Hz run ticks at 100 Hz).

Reported per run (the station's own figures come from each blimp's flight log, its "deadline" record):
- whether every blimp landed, and the worst blimp's deadline misses (count and % of its releases);
- frame arrival -> command published, p50 / p99 of the worst blimp (the k-th blimp of a tick waits for k-1 others);
- the CPU (user + system, % of one core, from /proc/<pid>/stat over the flight) of the station, the emulator and the
  bridges together; the station's CPU per extra blimp ((station(N) - station(1)) / (N - 1)) and the emulator's
  ratio to one blimp;
- the worst blimp's mean position error while flying, and the closest approach the station measured live (the
  formation is laid out to fit the room: LINE_M, spacing_m below);
- the machine's steal time over the run (a shared VM: time the hypervisor gave to someone else), and the 1-minute
  load average before and after it;
- how long the station's loop thread waited, runnable, for a CPU (ms a second of flight: its schedstat);
- the machine's speed just before the flight (`bench_controller.machine_speed_us`: the controller's tick in a tight loop,
  in us): the same guest ran it 1.4x slower on some days than on others, and only runs of alike speed compare.

    python -m tools.bench_fleet [--blimps 1 2 4 8 16] [--rate 100] [--repeat 1] [--bridges auto] [--json out.json]
    python -m tools.bench_fleet --blimps 8 --bridges process hub --repeat 2     # the two, flight by flight
    python -m tools.bench_fleet --blimps 16 --keep /tmp/fleet                  # and keep the logs (report them)
    python -m tools.bench_fleet --blimps 16 --bridges hub --variant default \
        --variant "split:loop.cpu_affinity=[1];emulator.cpu_affinity=[0];bridge.cpu_affinity=[0]"   # config variants, interleaved
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from groundstation.logs.reader import read_flight_log
from tools.bench_controller import machine_speed_us
from tools.benchlib import cpu_seconds, machine, steal_seconds

HERE = Path(__file__).resolve().parent


def cpu_of(pids: dict[str, int]) -> dict[str, float] | None:
    """CPU seconds of each named process, None once one of them is gone."""
    try:
        return {name: cpu_seconds(pid) for name, pid in pids.items()}
    except OSError:
        return None


def runqueue_wait_s(pid: int) -> float:
    """Seconds the process's main thread (the station's loop) has spent runnable but waiting for a CPU
    (/proc/<pid>/task/<pid>/schedstat, its second field); NaN when the kernel does not say."""
    try:
        return int(Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return math.nan


def child_pids(pid: int) -> set[int]:
    """The live children of process `pid` (every thread's) but multiprocessing's resource tracker, from /proc; empty
    once it is gone."""
    out: set[int] = set()
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            out.update(int(c) for c in (task / "children").read_text().split())
        return {c for c in out if b"resource_tracker" not in Path(f"/proc/{c}/cmdline").read_bytes()}
    except OSError:
        return set()


# The line flies 2.0 m along +x (trajectories.line: 0.05 m/s for 40 s, at any speed factor). The formation is
# centred on it (start x = -1.0 m) and spaced so that every blimp's part stays inside the room's barriers: k x k
# blimps s apart need (k - 1) s + 2.0 m of the 5.04 m between them (a 6 m room less 0.4 m of blimp radius and 0.08 m
# of the runtime assurance's margin at each wall), plus braking room at the front. A blimp started on a barrier is
# held there by the runtime assurance for the whole flight (docs/fleet.md).
LINE_M = 2.0


ROOM_M = 6.0  # the default room's length along x (room.min_ned/max_ned: walls at -3 and 3 m)
BRAKING_M = 1.0  # room left at the front wall to brake from the line's speed (docs/fleet.md: what the RTA needs)


def spacing_m(n: int, room_m: float = ROOM_M) -> float:
    """The grid's spacing for n blimps: 1.5 m where k x k of them at 1.5 m plus the line and braking room fit the
    room's length less the barriers (0.48 m at each wall); else, in the default room, 1.2 m up to 3 x 3 and 0.9 m
    up to 4 x 4 (fleet.min_separation_m is 0.8 m: those are held by the walls, docs/fleet.md)."""
    k = math.ceil(math.sqrt(n))
    if (k - 1) * 1.5 + LINE_M + BRAKING_M <= room_m - 2 * 0.48:
        return 1.5
    return 1.5 if n <= 4 else 1.2 if n <= 9 else 0.9


def room_overrides(room_m: float) -> list[str]:
    """--set arguments for a room `room_m` long along x (walls and geofence at +-room_m / 2; y and z as default)."""
    if room_m == ROOM_M:
        return []
    half = room_m / 2
    return ["--set", f"room.min_ned=[{-half:g},-3.0,-3.0]", "--set", f"room.max_ned=[{half:g},3.0,0.0]",
            "--set", f"safety.geofence.min_ned=[{-half:g},-3.0,-3.0]", "--set", f"safety.geofence.max_ned=[{half:g},3.0,-0.1]"]


def parse_variant(text: str) -> tuple[str, list[str]]:
    """"NAME:KEY=VALUE;KEY=VALUE" (or "NAME" alone) -> (NAME, its --set arguments)."""
    name, _, sets = text.partition(":")
    return name, [arg for item in sets.split(";") if item.strip() for arg in ("--set", item.strip())]


def fly_once(n: int, rate: float, directory: Path, bridges: str = "auto", room_m: float = ROOM_M,
             extra: list[str] | None = None) -> dict:
    """One fleet flight (`bridges`: emulator.bridges; `room_m`: the room's length along x; `extra`: more --set
    arguments, a variant's); returns its figures."""
    log = directory / "f.mcap"
    info_path = directory / "run.json"
    argv = [sys.executable, "-m", "groundstation", "fly", "--emulator", "--blimps", str(n), "--formation", "grid",
            "--trajectory", "line", "--speed", "4", "--dashboard", "off", "--no-report", "--json",
            "--log", str(log), "--run-info", str(info_path),
            "--set", f"realism.mocap_rate_hz={rate:g}", "--set", "trajectories.line.settle_s=2",
            "--set", f"emulator.start_ned=[{-LINE_M / 2:g},0.0,-1.0]", "--set", f"fleet.spacing_m={spacing_m(n, room_m):g}",
            "--set", f"emulator.bridges={bridges}", *room_overrides(room_m), *(extra or [])]
    # Into a file, not a pipe read after the flight: 16 blimps' output outgrows a pipe and the station's exit blocks.
    out_path = directory / "fly.out"
    with open(out_path, "w") as out_file:
        proc = subprocess.Popen(argv, stdout=out_file, stderr=subprocess.STDOUT, text=True, cwd=HERE.parent)
    # CPU samples: (time, {name: cpu seconds}) every 0.25 s while the flight runs; the window is from the first
    # sample with every child known to the last one before the station exits.
    samples: list[tuple[float, dict[str, float]]] = []
    waits: list[float] = []  # the station's loop thread: seconds it waited, runnable, for a CPU (at each sample)
    pids: dict[str, int] = {}
    steal0 = steal_seconds()
    load = [os.getloadavg()[0]]
    t_begin = time.monotonic()
    while proc.poll() is None:
        if not pids and info_path.exists():
            try:
                info = json.loads(info_path.read_text())
                pids = {"station": info["pid"], **{k: v for k, v in info["children"].items() if v}}
                # the station's log writers (one for the fleet's logs, log.writer: shared), counted apart; older
                # run infos do not name them: the station's other children are
                writers = set(info.get("log_writers") or child_pids(info["pid"]) - set(pids.values()))
                pids.update({f"writer-{pid}": pid for pid in writers})
            except (ValueError, KeyError):
                pids = {}
        if pids:
            now = cpu_of(pids)
            if now is not None:
                samples.append((time.monotonic(), now))
                waits.append(runqueue_wait_s(pids["station"]))
        time.sleep(0.25)
    load.append(os.getloadavg()[0])
    out = out_path.read_text()
    for pid in pids.values():  # a child the station could not stop would load the next run
        if pid != proc.pid:
            try:
                os.kill(pid, 9)
            except (ProcessLookupError, PermissionError):
                pass
    steal = (steal_seconds() - steal0) / (time.monotonic() - t_begin) / (os.cpu_count() or 1)
    summary = next((json.loads(line) for line in reversed(out.splitlines()) if line.startswith("{")), None)
    if summary is None or len(samples) < 4:
        raise RuntimeError(f"{n} blimps at {rate:g} Hz: the flight gave no summary:\n{out[-3000:]}")
    (t0, c0), (t1, c1) = samples[1], samples[-1]
    span = t1 - t0
    waited = 1e3 * (waits[-1] - waits[1]) / span  # ms a second

    def cpu(names: list[str]) -> float:
        return 100.0 * sum(c1[k] - c0[k] for k in names) / span

    bridges = [k for k in c0 if k.startswith("bridge")]
    writers = [k for k in c0 if k.startswith("writer-")]
    blimps = summary["blimps"]
    stage = []
    for b in blimps:
        record = next(iter(read_flight_log(b["log"], ["deadline"])), None)
        stages = record.data["summary"]["stages_us"] if record is not None else {}
        a2p = stages.get("arrival_to_publish", {})
        stage.append((a2p.get("p50"), a2p.get("p99")))
    worst = max(blimps, key=lambda b: (b["deadline_misses"] or 0) / max(1, b["releases"] or 1))
    return {
        "blimps": n, "rate_hz": rate, "bridges": "hub" if "bridge-hub" in c0 else "process", "returncode": proc.returncode,
        "writers": len(writers), "writers_cpu_pct": cpu(writers), "load_before": load[0], "load_after": load[1],
        "landed": sum(b["final_state"] == "disarmed" and b["flown"] for b in blimps),
        "worst_misses": worst["deadline_misses"], "worst_releases": worst["releases"],
        "worst_miss_pct": 100.0 * (worst["deadline_misses"] or 0) / max(1, worst["releases"] or 1),
        "arrival_to_publish_p50_us": max((s[0] or 0) for s in stage), "arrival_to_publish_p99_us": max((s[1] or 0) for s in stage),
        "mean_position_error_m": max((b["mean_position_error_m"] or 0.0) for b in blimps),
        "station_cpu_pct": cpu(["station"]), "emulator_cpu_pct": cpu(["emulator"]), "bridges_cpu_pct": cpu(bridges),
        "steal_pct": 100.0 * steal, "min_separation_m": summary.get("min_separation_m"),
        "station_runqueue_ms_per_s": waited,
        "not_landed": {b["id"]: b["reason"] for b in blimps if not (b["final_state"] == "disarmed" and b["flown"])},
    }


def settle(limit: float = 1.0, timeout_s: float = 60.0) -> None:
    """Wait until the 1-minute load average is below `limit` (the previous run's processes gone), at most timeout_s."""
    deadline = time.monotonic() + timeout_s
    while os.getloadavg()[0] > limit and time.monotonic() < deadline:
        time.sleep(2.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--blimps", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--rate", type=float, nargs="+", default=[100.0], help="emulated camera rates (Hz): ticks follow them")
    ap.add_argument("--repeat", type=int, default=1, help="flights per cell (the median run by worst miss %% is shown)")
    ap.add_argument("--bridges", nargs="+", default=["auto"], choices=["auto", "process", "hub"],
                    help="emulator.bridges for each cell (several: interleaved, flight by flight)")
    ap.add_argument("--settle-s", type=float, default=60.0,
                    help="longest wait before each flight for the load average to fall below 1 (a shared machine)")
    ap.add_argument("--room-m", type=float, default=ROOM_M,
                    help="the room's length along x (default 6 m, the config's room): a longer one lets a big grid fly "
                         "the line at 1.5 m spacing without being held at a wall")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME[:KEY=VALUE;...]",
                    help="a configuration variant (--set overrides), repeatable: each cell flies every variant, "
                         "interleaved flight by flight with the bridge modes")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--keep", metavar="DIR", help="keep each flight's logs in DIR/<blimps>-<rate>-<bridges>-<run>")
    args = ap.parse_args()
    print(f"machine: {machine()}; load average {os.getloadavg()[0]:.2f}", flush=True)
    variants = dict(parse_variant(v) for v in (args.variant or ["default"]))
    rows = []
    for rate in args.rate:
        for n in args.blimps:
            cells: dict[tuple[str, str], list[dict]] = {(mode, v): [] for mode in args.bridges for v in variants}
            for _ in range(args.repeat):
                for mode, v in cells:  # interleaved: a load change hits every mode and variant alike
                    settle(timeout_s=args.settle_s)
                    speed = machine_speed_us()  # just before the flight: the machine's speed changes within the hour
                    runs = cells[(mode, v)]
                    if args.keep:
                        kept = Path(args.keep) / f"{n}-{rate:g}-{mode}-{v}-{len(runs)}"
                        kept.mkdir(parents=True, exist_ok=False)
                    with (contextlib.nullcontext(str(kept)) if args.keep
                          else tempfile.TemporaryDirectory(prefix="bench-fleet-")) as directory:
                        runs.append(dict(fly_once(n, rate, Path(directory), mode, args.room_m, variants[v]), variant=v,
                                         machine_speed_us=speed))
            for runs in cells.values():
                rows.append(report_cell(n, rate, runs))
            if args.json:  # after every cell: a run cut short keeps what it measured
                Path(args.json).write_text(json.dumps({"machine": machine(), "rows": rows}, indent=1))
    print_table(rows)
    return 0 if all(r["landed"] == r["blimps"] for r in rows) else 1


def report_cell(n: int, rate: float, runs: list[dict]) -> dict:
    """The median run of a cell (by worst miss %), said in one line."""
    runs.sort(key=lambda r: r["worst_miss_pct"])
    row = dict(runs[len(runs) // 2], runs=runs)
    print(f"  {n:2d} blimps at {rate:g} Hz, bridges {row['bridges']}, {row['variant']}: landed {row['landed']}/{n}, worst misses "
          f"{row['worst_misses']} ({row['worst_miss_pct']:.2f} %), station CPU {row['station_cpu_pct']:.0f} %, worst mean "
          f"error {row['mean_position_error_m']:.3f} m; machine speed {row['machine_speed_us']:.1f} us (bench_controller); "
          f"the station's loop waited for a CPU {row['station_runqueue_ms_per_s']:.1f} ms a second"
          + (f"; not landed: {row['not_landed']}" if row["not_landed"] else ""), flush=True)
    return row


def print_table(rows: list[dict]) -> None:
    print()
    print("| blimps | rate (Hz) | bridges | variant | landed | worst blimp's misses | arrival -> publish p50 / p99 (ms, worst blimp) "
          "| station CPU (% of a core) | per extra blimp | emulator CPU | x N=1 | bridges CPU (sum) | log writers CPU "
          "(sum) | worst mean position error (m) | closest approach (m) | steal | load before / after | machine speed (us) "
          "| station waited for a CPU (ms/s) |")
    print("|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        base = next((r for r in rows if r["blimps"] == 1 and r["rate_hz"] == row["rate_hz"]), None)
        n = row["blimps"]
        extra = ((row["station_cpu_pct"] - base["station_cpu_pct"]) / (n - 1)) if base and n > 1 else None
        ratio = row["emulator_cpu_pct"] / base["emulator_cpu_pct"] if base else None
        print(f"| {n} | {row['rate_hz']:g} | {row['bridges']} | {row['variant']} | {row['landed']}/{n} | {row['worst_misses']} of "
              f"{row['worst_releases']} ({row['worst_miss_pct']:.2f} %) | {row['arrival_to_publish_p50_us'] / 1e3:.2f} / "
              f"{row['arrival_to_publish_p99_us'] / 1e3:.2f} | {row['station_cpu_pct']:.0f} | "
              f"{'-' if extra is None else f'{extra:.1f}'} | {row['emulator_cpu_pct']:.0f} | "
              f"{'-' if ratio is None else f'{ratio:.2f}'} | {row['bridges_cpu_pct']:.0f} | "
              f"{row['writers_cpu_pct']:.0f} ({row['writers']}) | {row['mean_position_error_m']:.3f} | "
              f"{'-' if row['min_separation_m'] is None else format(row['min_separation_m'], '.2f')} | {row['steal_pct']:.1f} % | "
              f"{row['load_before']:.1f} / {row['load_after']:.1f} | {row['machine_speed_us']:.1f} | "
              f"{row['station_runqueue_ms_per_s']:.1f} |")


if __name__ == "__main__":
    sys.exit(main())
