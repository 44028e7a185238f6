"""Benchmark the fixed-rate scheduler alone: release lateness, misses and CPU share at 100 / 500 Hz.

Each run is a fresh asyncio loop with a `FixedRateLoop` whose tick does a fixed amount of numpy work (calibrated
to --work-us on this machine), optionally with a UDP datagram stream (a NatNet-sized frame at --udp-hz, sent by
a child process) received by a reader callback on the same event loop, as the ground station receives Motive.

    python -m tools.bench_scheduler --seconds 60 --rate 100 --rate 500 --udp-hz 0 --udp-hz 360
    python -m tools.bench_scheduler --seconds 10 --timer asyncio --json runs.json

Prints one row per run: lateness p50/p90/p99/p99.9/max (microseconds, every release counted, coordinated-omission
corrected), deadline misses, compute time, and the process CPU share (user + system time / wall time; the sender
child is not included). Also prints the deadline monitor's own cost per tick.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import itertools
import json
import os
import resource
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np

from groundstation.realtime.loop import DeadlineMonitor, FixedRateLoop
from tools.benchlib import machine

FRAME_BYTES = 320  # a NatNet 4.1 frame with one rigid body and its markers is a few hundred bytes


# ----------------------------------------------------------------------------- synthetic work
def make_work(target_us: float):
    """A function doing ~target_us of small numpy operations (a stand-in for estimator + controller + QP)."""
    rng = np.random.default_rng(0)
    m = rng.standard_normal((12, 12))
    v = rng.standard_normal(12)

    def one() -> None:
        nonlocal v
        a = m @ v
        v = a / np.linalg.norm(a)

    def run(reps: int) -> None:
        for _ in range(reps):
            one()

    if target_us <= 0:
        return lambda: None, 0
    # Calibrate the way ticks run: one burst after a few milliseconds of idle (cold caches, clocked-down vCPU).
    # Back-to-back repetitions are about twice as fast and would under-shoot the target.
    reps = 50
    for _ in range(2):  # the second round corrects for the burst length's own effect
        samples = []
        for _ in range(15):
            time.sleep(0.004)
            t0 = time.perf_counter_ns()
            run(reps)
            samples.append((time.perf_counter_ns() - t0) / reps)
        per_rep_ns = sorted(samples)[len(samples) // 2]
        reps = max(1, round(target_us * 1000 / per_rep_ns))
    return (lambda: run(reps)), reps


# ----------------------------------------------------------------------------- UDP stream
def _normal_scheduling() -> None:
    """In the sender child: back to SCHED_OTHER, so only the loop under test runs real-time."""
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def udp_sender(port: int, rate_hz: float, seconds: float) -> None:
    """Child process: datagrams of FRAME_BYTES to 127.0.0.1:port at rate_hz on an absolute schedule."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    period = 1.0 / rate_hz
    start = time.monotonic()
    payload = bytearray(FRAME_BYTES)
    for k in itertools.count():
        due = start + k * period
        if due - start > seconds:
            break
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        struct.pack_into("<Id", payload, 0, k, time.monotonic())
        sock.sendto(payload, ("127.0.0.1", port))
    sock.close()


class FrameReceiver(asyncio.DatagramProtocol):
    """Reader callback on the control loop: unpacks a few fields (like a NatNet parse would) and keeps the latest."""

    def __init__(self) -> None:
        self.count = 0
        self.latest_arrival = 0.0
        self.latest_sent = 0.0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        arrival = time.monotonic()
        _seq, sent = struct.unpack_from("<Id", data, 0)
        # Touch the body the way a frame parser does: a few fixed-size records.
        for offset in range(12, min(len(data), 12 + 8 * 28), 28):
            struct.unpack_from("<i7f", data, offset)
        self.count += 1
        self.latest_arrival, self.latest_sent = arrival, sent


# ----------------------------------------------------------------------------- one run
@dataclass
class RunResult:
    timer: str
    rate_hz: float
    udp_hz: float
    work_us: float
    seconds: float
    cpu_percent: float
    involuntary_switches: int
    datagrams: int
    gc_collections: int
    summary: dict


async def run_once(rate_hz: float, timer: str, seconds: float, work, work_us: float, udp_hz: float) -> RunResult:
    loop = asyncio.get_running_loop()
    receiver = FrameReceiver()
    transport = None
    sender = None
    if udp_hz > 0:
        transport, _ = await loop.create_datagram_endpoint(lambda: receiver, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        # Spawned before the loop under test starts (nothing to block yet). preexec_fn: this process runs no other
        # threads (the loop under test is single-threaded), and only it can reset SCHED_FIFO before the child runs.
        sender = subprocess.Popen(  # noqa: ASYNC220
            [sys.executable, __file__, "--send", str(port), str(udp_hz), str(seconds + 2)],
            preexec_fn=_normal_scheduling,  # noqa: PLW1509
        )
        await asyncio.sleep(0.5)  # let the stream start before measuring

    monitor = DeadlineMonitor(rate_hz)

    def tick(release_time: float, index: int, missed: int) -> None:
        work()
        if receiver.count:
            now = time.monotonic()
            # The stand-ins for "mocap exposure -> publish" and "arrival -> publish" (sender clock = ours).
            monitor.report_sample_age(now - receiver.latest_sent)
            monitor.report_stage("arrival_to_publish", now - receiver.latest_arrival)

    gc_before = sum(s["collections"] for s in gc.get_stats())
    t0_cpu, t0_wall = os.times(), time.monotonic()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    fixed = FixedRateLoop(rate_hz, tick, timer=timer, monitor=monitor)
    fixed.start()
    # Telemetry-like reads at 20 Hz, as the ground station will do.
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await asyncio.sleep(0.05)
        monitor.snapshot()
    fixed.stop()
    await fixed.wait()
    t1_cpu, t1_wall = os.times(), time.monotonic()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    gc_after = sum(s["collections"] for s in gc.get_stats())
    if transport is not None:
        transport.close()
    if sender is not None:
        sender.terminate()
        sender.wait()
    cpu = (t1_cpu.user - t0_cpu.user) + (t1_cpu.system - t0_cpu.system)
    return RunResult(
        timer=fixed.timer_kind or timer, rate_hz=rate_hz, udp_hz=udp_hz, work_us=work_us, seconds=seconds,
        cpu_percent=100.0 * cpu / (t1_wall - t0_wall), involuntary_switches=ru1.ru_nivcsw - ru0.ru_nivcsw,
        datagrams=receiver.count, gc_collections=gc_after - gc_before, summary=monitor.summary().as_dict(),
    )


# ----------------------------------------------------------------------------- monitor cost
def monitor_overhead_us(n: int = 200_000) -> dict[str, float]:
    """Cost of the monitor's per-tick calls: begin + end, and each report_* call (microseconds)."""
    monitor = DeadlineMonitor(100.0)
    period = monitor.period_ns
    base = time.monotonic_ns()
    t0 = time.perf_counter_ns()
    for k in range(n):
        release = base + k * period
        monitor.begin_tick(release, release + 150_000, 0)
        monitor.end_tick(release + 300_000)
    t1 = time.perf_counter_ns()
    for _ in range(n):
        monitor.report_sample_age(0.0123)
    t2 = time.perf_counter_ns()
    for _ in range(n):
        monitor.report_stage("arrival_to_publish", 0.0021)
    t3 = time.perf_counter_ns()
    for _ in range(200):
        monitor.snapshot()
    t4 = time.perf_counter_ns()
    return {"begin_end_us": (t1 - t0) / n / 1000, "report_sample_age_us": (t2 - t1) / n / 1000,
            "report_stage_us": (t3 - t2) / n / 1000, "snapshot_us": (t4 - t3) / 200 / 1000}


def row(r: RunResult) -> str:
    lat, comp = r.summary["lateness_us"], r.summary["compute_us"]
    age = r.summary["sample_age_us"]
    return (f"{r.timer:8s} {r.rate_hz:5.0f} {r.udp_hz:5.0f} {r.work_us:5.0f} {r.summary['releases']:7d} "
            f"{lat['p50']:6d} {lat['p90']:6d} {lat['p99']:6d} {lat['p99.9']:7d} {lat['max']:7d} "
            f"{r.summary['deadline_misses']:5d} {r.summary['missed_releases']:5d} {r.summary['longest_streak']:4d} "
            f"{comp['p50']:6d} {comp['p99']:6d} {comp['max']:7d} {age['p99'] if age['count'] else '-':>6} "
            f"{r.cpu_percent:5.1f} {r.involuntary_switches:6d} {r.gc_collections:4d}")


HEADER = ("timer     rate   udp  work releases  lat50  lat90  lat99 lat99.9  latmax  miss  swal strk "
          " cmp50  cmp99  cmpmax  age99  cpu%   nivcsw  gc  load1")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="duration of each run (default 60)")
    parser.add_argument("--rate", type=float, action="append", help="loop rate, Hz (repeatable; default 100 and 500)")
    parser.add_argument("--timer", action="append", choices=["timerfd", "asyncio"], help="release timer (repeatable; default timerfd)")
    parser.add_argument("--work-us", type=float, default=150.0, help="synthetic numpy work per tick (default 150 us)")
    parser.add_argument("--udp-hz", type=float, action="append", help="concurrent datagram stream rate (repeatable; 0 = none; default 0)")
    parser.add_argument("--fifo", type=int, metavar="PRIO", help="run under SCHED_FIFO at this priority (needs root or CAP_SYS_NICE)")
    parser.add_argument("--json", metavar="FILE", help="also write every run's numbers as JSON")
    parser.add_argument("--send", nargs=3, metavar=("PORT", "HZ", "SECONDS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.send:
        udp_sender(int(args.send[0]), float(args.send[1]), float(args.send[2]))
        return 0

    rates, timers, udp_rates = args.rate or [100.0, 500.0], args.timer or ["timerfd"], args.udp_hz or [0.0]
    if args.fifo is not None:
        # Before the sender child is spawned, which then does not inherit it (it resets to SCHED_OTHER below).
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
    work, reps = make_work(args.work_us)
    print(f"# {machine()}")
    print(f"# synthetic work: {reps} x (12x12 matvec + normalise) ~ {args.work_us:g} us; {args.seconds:g} s per run; "
          f"scheduling {f'SCHED_FIFO {args.fifo:d}' if args.fifo is not None else 'SCHED_OTHER'}; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    overhead = monitor_overhead_us()
    print("# monitor cost: " + ", ".join(f"{k} {v:.2f}" for k, v in overhead.items()))
    print(HEADER)
    results = []
    for timer, rate, udp in itertools.product(timers, rates, udp_rates):
        result = asyncio.run(run_once(rate, timer, args.seconds, work, args.work_us, udp))
        results.append(result)
        print(row(result) + f"  {os.getloadavg()[0]:.2f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine(), "monitor_cost_us": overhead,
                       "runs": [r.__dict__ for r in results]}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
