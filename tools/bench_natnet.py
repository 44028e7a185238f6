#!/usr/bin/env python3
"""NatNet benchmarks: decode time of a frame, and whether the client keeps up with 360 Hz on a busy machine.

    python -m tools.bench_natnet                 # both parts, 10 s stream test
    python -m tools.bench_natnet --decode-only
    python -m tools.bench_natnet --duration 30 --burners 2 --transport unicast --json

Part 1 times `decode()` of a one-rigid-body frame (NatNet 3.0 and 4.1; target p50 <= 20 us), of the
emulator's realistic frame (markers and marker sets), and the client's whole per-frame path (peek, decode,
sequence checks, NED conversion, Euler, MocapSample). Part 2 runs `groundstation emulate mocap --rate 360`
in its own process, loads every core with busy processes, runs a 100 Hz 'control tick' that burns ~3 ms of
CPU per tick in the client's own event loop (as the ground station does), and counts what the client got.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import multiprocessing
import os
import socket
import subprocess
import sys
import time
import timeit

from groundstation.config import SystemConfig
from groundstation.natnet import FrameOfData, RigidBodyData, Version, decode, encode
from tools.benchlib import machine, quantiles

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def time_calls(fn, repeat: int = 2000, number: int = 50) -> dict:
    """Per-call microseconds: `repeat` batches of `number` calls (batching hides timer overhead)."""
    times = timeit.repeat(fn, number=number, repeat=repeat)
    return quantiles(times, scale=1e6 / number, levels=(50, 90, 99))


def realistic_frame(version: Version) -> bytes:
    """One frame exactly as the emulator sends it (one body, 4 labeled markers, 2 marker sets)."""
    from groundstation.emulator.motive import HoverPath, MotiveEmulator

    em = MotiveEmulator.from_config(SystemConfig(), HoverPath(), natnet_version=str(version))
    em._next_send = time.monotonic()
    em._emit(1, time.monotonic())
    return em._last_datagram


def bench_decode() -> dict:
    out = {}
    one = FrameOfData(123456, rigid_bodies=(RigidBodyData(1, (0.1, 1.2, -0.3), (0.0, 0.0, 0.0, 1.0), 2e-4, 1),),
                      timestamp=1028.8, mid_exposure=10**12, data_received=10**12 + 45_000, transmit=10**12 + 55_000)
    for text in ("3.0", "4.1"):
        v = Version.parse(text)
        data = encode(one, v)
        out[f"decode one rigid body, NatNet {text} ({len(data)} B)"] = time_calls(lambda d=data, v=v: decode(d, v))
    for text in ("3.0", "4.1"):
        v = Version.parse(text)
        data = realistic_frame(v)
        out[f"decode emulator frame, NatNet {text} ({len(data)} B)"] = time_calls(lambda d=data, v=v: decode(d, v))
    out["client per-frame path, NatNet 4.1 (decode + NED + sample)"] = bench_client_path()
    return out


def bench_client_path() -> dict:
    from groundstation.natnet import ServerInfo
    from groundstation.natnet.client import NatNetClient
    from groundstation.natnet.wire import I32

    client = NatNetClient(SystemConfig().natnet, rigid_bodies=[1])
    client._on_server_info(ServerInfo(natnet_version=(4, 1, 0, 0)))
    v = client.version
    frames = [encode(FrameOfData(n, rigid_bodies=(RigidBodyData(1, (0.1, 1.2, -0.3), (0.0, 0.0, 0.0, 1.0), 2e-4, 1),),
                                 mid_exposure=10**12 + n, transmit=10**12 + n + 55_000), v) for n in range(1, 100_001)]
    it = iter(frames)

    def one():
        data = next(it)
        client._frames([(I32.unpack_from(data, 4)[0], data, 0.0)])

    result = time_calls(one, repeat=1500, number=50)
    assert client.stats.samples >= 75_000 and client.stats.malformed == 0
    return result


# ------------------------------------------------------------------------------------------ stream test
def burn(stop) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(10_000):
            x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def stream(args) -> dict:
    from groundstation.natnet.client import NatNetClient

    port, data_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "groundstation", "emulate", "mocap", "--rate", str(args.rate), "--natnet", args.natnet,
           "--command-port", str(port), "--data-port", str(data_port), "--duration", str(args.duration + 4)]
    if args.transport == "unicast":
        cmd.append("--unicast")
    # The server must be up before the client starts, and nothing else runs on the loop yet: blocking is harmless.
    server = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # noqa: ASYNC220
    server.stdout.readline()
    settings = dataclasses.replace(SystemConfig().natnet, command_port=port, data_port=data_port,
                                   transport=args.transport)
    latencies, lags, tick_late = [], [], []

    def on_sample(s):
        latencies.append(s.t_arrival - s.t_exposure)
        lags.append(time.monotonic() - s.t_arrival)  # datagram in the socket -> sample delivered

    client = NatNetClient(settings, rigid_bodies=[settings.rigid_body], on_sample=on_sample)
    await client.start()
    await client.wait_for_sample(10.0, synced=True)
    latencies.clear()
    lags.clear()
    base = dataclasses.replace(client.stats)
    stop = multiprocessing.Event()
    burners = [multiprocessing.Process(target=burn, args=(stop,), daemon=True) for _ in range(args.burners)]
    for b in burners:
        b.start()
    t_start = time.monotonic()
    next_tick = t_start
    while time.monotonic() - t_start < args.duration:
        next_tick += 0.01
        await asyncio.sleep(max(0.0, next_tick - time.monotonic()))
        tick_late.append(time.monotonic() - next_tick)
        end = time.perf_counter() + args.tick_work_ms * 1e-3  # the control tick's own CPU work
        while time.perf_counter() < end:
            client.latest()
    elapsed = time.monotonic() - t_start
    stop.set()
    for b in burners:
        b.join(2)
    st = client.stats
    await client.stop()
    server.terminate()
    server.communicate(timeout=10)
    delta = {k: getattr(st, k) - getattr(base, k) for k in ("frames", "accepted", "superseded", "duplicates",
                                                             "out_of_order", "missing", "malformed", "samples")}
    return {
        "rate_hz": args.rate, "transport": args.transport, "natnet": args.natnet, "duration_s": round(elapsed, 2),
        "busy_processes": args.burners, "tick_work_ms": args.tick_work_ms,
        "counts": delta, "samples_per_s": delta["samples"] / elapsed,
        "frames_lost_pct": 100.0 * delta["missing"] / max(1, delta["missing"] + delta["frames"]),
        "max_batch": st.max_batch,
        "latency_exposure_to_arrival_ms": quantiles(latencies, scale=1e3, levels=(50, 90, 99)),
        "arrival_to_sample_ms": quantiles(lags, scale=1e3, levels=(50, 90, 99)),
        "control_tick_late_ms": quantiles(tick_late, scale=1e3, levels=(50, 90, 99)),
        "clock_rtt_min_ms": client.clock.rtt_min * 1e3,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--decode-only", action="store_true")
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=360.0)
    p.add_argument("--natnet", default="4.1")
    p.add_argument("--transport", choices=["multicast", "unicast"], default="multicast")
    p.add_argument("--burners", type=int, default=os.cpu_count() or 2, help="busy processes (default: one per core)")
    p.add_argument("--tick-work-ms", type=float, default=3.0, help="CPU per 100 Hz tick in the client's loop")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    report = {"machine": machine(), "decode_us": bench_decode()}
    if not args.decode_only:
        report["stream"] = asyncio.run(stream(args))
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"machine: {report['machine']}")
    for name, r in report["decode_us"].items():
        print(f"  {name:<58} p50 {r['p50']:6.2f} us  p90 {r['p90']:6.2f}  p99 {r['p99']:6.2f}")
    if "stream" in report:
        s = report["stream"]
        c = s["counts"]
        print(f"stream: {s['rate_hz']:g} Hz {s['transport']} NatNet {s['natnet']} for {s['duration_s']} s, "
              f"{s['busy_processes']} busy processes, {s['tick_work_ms']:g} ms of work per 100 Hz tick in the loop")
        print(f"  frames {c['frames']}, samples {c['samples']} ({s['samples_per_s']:.1f}/s), superseded {c['superseded']}, "
              f"missing {c['missing']} ({s['frames_lost_pct']:.3f} %), malformed {c['malformed']}, "
              f"out of order {c['out_of_order']}, largest batch {s['max_batch']}")
        for key in ("latency_exposure_to_arrival_ms", "arrival_to_sample_ms", "control_tick_late_ms"):
            r = s[key]
            print(f"  {key:<32} p50 {r['p50']:6.2f} ms  p90 {r['p90']:6.2f}  p99 {r['p99']:6.2f}  max {r['max']:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
