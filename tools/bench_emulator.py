#!/usr/bin/env python3
"""Benchmark the lab emulator with N blimps: its CPU per wall second and its physics step time, for N = 1..16.

Each run starts what `fly --emulator --blimps N` starts for the emulator, through the same code
(flight/children.py): the lab emulator process (spawned; N plants in one BatchPlant at emulator.physics_rate_hz,
one Motive stream of N rigid bodies at --mocap-rate, N gondolas on 2N ptys served by one thread, truth per blimp
over Zenoh to this process), and a load on the ptys:
- `--load serial` (the default): every blimp's bridge traffic from one thread of this process (`SerialLoad`: a
  BNO055 burst read at 100 Hz, a motor packet at --rate with a changing wrench, the 50 Hz re-send), so that the
  full per-blimp load reaches the emulator even at N = 16 on a 2-vCPU machine;
- `--load bridges`: N real `firmware-bridge` processes on the ptys, fed by this process as the station (the
  liveliness token and an armed command per blimp at --rate, each with its own wrench). On a 2-vCPU VM these
  saturate the machine beyond a few blimps (the IMU rate that comes back, reported, then falls below 100 Hz);
- `--load idle`: nothing on the ptys (physics, Motive, idle gondolas).

Reported per N (median over --repeat runs):
- the emulator's CPU: user + system time of the whole process (every thread) from /proc/<pid>/stat over the
  window, per wall second, in % of one core; and per thread (the asyncio thread running physics and Motive, the
  gondolas' serving thread, Zenoh's threads);
- the physics step (wrenches in, RK4 of every blimp, history, truth), p50 / p99 / max in us, as the emulator's own
  histogram saw it over its whole run;
- the IMU answers per second that came back (the slowest blimp: the load really was there), the bridges' CPU
  (sum, `--load bridges`), the machine's steal time over the window (a shared VM: time the hypervisor gave to
  someone else), and the ratio to N = 1.
`--plant` also times BatchPlant.step against N Plant.step (min of repeats, in-process).

    python -m tools.bench_emulator [--blimps 1 2 4 8 16] [--seconds 10] [--repeat 2] [--load serial|bridges|idle]
                                   [--plant] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
import timeit
from collections.abc import Sequence
from pathlib import Path

import yaml

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.session import open_session, own_locators
from firmware_bridge.shared.typed_config import to_plain
from firmware_bridge.shared.wire import encode_command, new_epoch
from groundstation.config import SystemConfig, load_config
from groundstation.emulator.lab_info import LabBlimp
from groundstation.fleet import fleet_members
from groundstation.flight.children import Children
from tools.benchlib import TICKS_PER_S, cpu_seconds, cpu_split, machine, steal_seconds

INSECURE = load_config(overrides={"link": {"security": "insecure"}}).link  # the emulator measured, not TLS


def context_switches(pid: int) -> int:
    """Voluntary + involuntary context switches of every thread of the process."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            for line in (task / "status").read_text().splitlines():
                if line.startswith(("voluntary_ctxt_switches:", "nonvoluntary_ctxt_switches:")):
                    total += int(line.split()[1])
        except OSError:
            continue
    return total


def thread_cpu(pid: int, named: dict[str, int]) -> dict[str, float]:
    """CPU seconds per thread: the emulator's own threads by role (`named`: role -> kernel tid, from its ready
    info), every other thread (Zenoh's runtime) summed as "zenoh and other"."""
    roles = {tid: role for role, tid in named.items() if tid}
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        key = roles.get(int(task.name), "zenoh and other")
        out[key] = out.get(key, 0.0) + (int(fields[11]) + int(fields[12])) / TICKS_PER_S
    return out


class Station:
    """The station's side of the link for N blimps: token + armed commands at `rate`, a changing wrench each."""

    def __init__(self, ids: list[str], rate: float, config: SystemConfig) -> None:
        self.session = open_session(listen=["tcp/127.0.0.1:0"], link=INSECURE, admin=True)
        try:
            self.endpoints = own_locators(self.session)
            self.tokens: list = []
            self.pubs = []
            self.imu_count = dict.fromkeys(ids, 0)  # IMU samples that came back, per blimp
            for i in ids:
                k = blimp_keys(config.link, i)
                self.tokens.append(self.session.liveliness().declare_token(k.alive_groundstation))
                self.pubs.append(self.session.declare_publisher(k.cmd, express=True))
                self.tokens.append(self.session.declare_subscriber(k.imu, lambda _s, i=i: self._count(i)))
        except BaseException:
            self.session.close()
            raise
        self.period = 1.0 / rate
        self.sending = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _count(self, blimp: str) -> None:
        self.imu_count[blimp] += 1

    def wait_for_imu(self, timeout_s: float) -> None:
        """Until every blimp's bridge publishes IMU samples (N bridges starting on a small VM take a while)."""
        deadline = time.monotonic() + timeout_s
        while min(self.imu_count.values()) < 20:
            if time.monotonic() > deadline:
                raise RuntimeError(f"not every bridge publishes IMU samples after {timeout_s:g} s: {self.imu_count}")
            time.sleep(0.1)

    def _run(self) -> None:
        epoch = new_epoch()
        seq = 0
        t_next = time.monotonic()
        while not self._stop.is_set():
            t_next += self.period
            time.sleep(max(0.0, t_next - time.monotonic()))
            if not self.sending.is_set():
                continue
            seq += 1
            # A small wrench that changes every command (a new packet each time), different per blimp.
            for j, pub in enumerate(self.pubs):
                phase = 0.05 * seq + j
                pub.put(encode_command(seq, 0.004 * (seq % 7) / 7, -0.003 * ((seq + j) % 5) / 5,
                                       -0.01 - 0.002 * ((seq + 2 * j) % 3), 1e-4 * ((seq % 11) - 5) + 0.0 * phase,
                                       armed=True, epoch=epoch))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.tokens.clear()
        self.session.close()


class SerialLoad:
    """What N bridges do on their serial lines, from one cheap thread: per blimp a BNO055 burst read at 100 Hz
    (the bridge's request, answer read back), a motor packet at `rate` with a changing wrench, and the bridge's
    50 Hz re-send of the last packet; the blimps' phases spread over the period, as independent bridges would be.
    N real bridges on a 2-vCPU VM saturate it beyond a few blimps (`--load bridges` shows it): this delivers the
    full per-blimp load to the emulator at N = 16 and measures the emulator, not the machine."""

    def __init__(self, blimps: Sequence[LabBlimp], rate: float) -> None:
        import heapq

        from firmware_bridge.shared import bno055_protocol as reg
        from firmware_bridge.shared.mixer import Mixer
        from firmware_bridge.shared.motor_packet import PacketEncoder

        self._heapq = heapq
        self.n = len(blimps)
        flags = os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK
        self.motor = [os.open(b.motor_port, flags) for b in blimps]
        self.imu = [os.open(b.imu_port, flags) for b in blimps]
        self.request = bytes([reg.START, reg.OP_READ, reg.BURST_START, reg.BURST_LEN])
        self.answer_len = 2 + reg.BURST_LEN
        encoder, mixer = PacketEncoder(), Mixer()
        self.packets = [encoder.encode(mixer.duties((0.004 * (k % 7) / 7, -0.003 * (k % 5) / 5, -0.01 - 0.002 * (k % 3),
                                                     1e-4 * ((k % 11) - 5)))) for k in range(64)]
        self.imu_bytes = [0] * self.n
        self.period = 1.0 / rate
        self._stop = threading.Event()
        for fd in self.imu:  # fusion mode (IMUPLUS): the emulated chip refreshes its data registers from then on
            os.write(fd, bytes([reg.START, reg.OP_WRITE, reg.OPR_MODE, 1, reg.MODE_IMUPLUS]))
        time.sleep(0.05)
        self._drain_all()
        self.imu_bytes = [0] * self.n
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _drain_all(self) -> None:
        for i, fd in enumerate(self.imu):
            self._drain(i, fd)
        for fd in self.motor:
            try:
                os.read(fd, 4096)
            except BlockingIOError:
                pass

    def _drain(self, i: int, fd: int) -> None:
        while True:
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                return
            self.imu_bytes[i] += len(data)

    def answers(self) -> list[float]:
        return [b / self.answer_len for b in self.imu_bytes]

    def _run(self) -> None:
        import select

        heapq = self._heapq
        t0 = time.monotonic() + 0.01
        imu_period = 0.01
        events = []
        for i in range(self.n):
            phase = i / self.n
            heapq.heappush(events, (t0 + phase * imu_period, 0, i))
            heapq.heappush(events, (t0 + (phase + 0.5) * self.period, 1, i))
            heapq.heappush(events, (t0 + (phase + 0.25) * 0.02, 2, i))
        k = 0
        fd_index = {fd: i for i, fd in enumerate(self.imu)}
        while not self._stop.is_set():
            t, kind, i = events[0]
            wait = t - time.monotonic()
            if wait > 0:
                ready, _, _ = select.select(self.imu, [], [], wait)
                for fd in ready:
                    self._drain(fd_index[fd], fd)
                continue
            heapq.heappop(events)
            try:
                if kind == 0:
                    os.write(self.imu[i], self.request)
                    heapq.heappush(events, (t + imu_period, 0, i))
                elif kind == 1:
                    k += 1
                    os.write(self.motor[i], self.packets[(k + i) % len(self.packets)])
                    heapq.heappush(events, (t + self.period, 1, i))
                else:  # the bridge's re-send of the last packet
                    os.write(self.motor[i], self.packets[(k + i) % len(self.packets)])
                    heapq.heappush(events, (t + 0.02, 2, i))
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for fd in self.motor + self.imu:
            os.close(fd)


def run_once(config: SystemConfig, n: int, seconds: float, warmup: float, load: str, rate: float) -> dict:
    members = fleet_members(config, n)
    ids = [m.id for m in members]
    with tempfile.TemporaryDirectory(prefix="bench-emulator-") as tmp:
        directory = Path(tmp)
        config_path = directory / "bench.config.yaml"
        config_path.write_text(yaml.safe_dump(to_plain(config), sort_keys=False))
        station = Station(ids, rate, config)
        children = Children(directory, "bench")
        serial: SerialLoad | None = None
        try:
            info = children.start_emulator(config, station.endpoints, members=members)
            if load in ("bridges", "hub"):
                children.start_bridges(config_path, station.endpoints, hub=load == "hub")
                station.wait_for_imu(120.0)
                station.sending.set()
            elif load == "serial":
                serial = SerialLoad(info.blimps, rate)
            time.sleep(warmup)
            pid = info.pid
            bridge_pids = [p for name, p in children.pids().items() if name.startswith("bridge") and p]
            named = info.threads_by_role()
            u0, x0 = cpu_split(pid)
            cs0 = context_switches(pid)
            c0, w0, s0, th0 = cpu_seconds(pid), time.monotonic(), steal_seconds(), thread_cpu(pid, named)
            b0 = sum(cpu_seconds(p) for p in bridge_pids)
            imu0 = dict(station.imu_count) if serial is None else dict(zip(ids, serial.answers()))
            time.sleep(seconds)
            c1, w1, s1, th1 = cpu_seconds(pid), time.monotonic(), steal_seconds(), thread_cpu(pid, named)
            u1, x1 = cpu_split(pid)
            cs1 = context_switches(pid)
            b1 = sum(cpu_seconds(p) for p in bridge_pids)
            imu1 = dict(station.imu_count) if serial is None else dict(zip(ids, serial.answers()))
        finally:
            station.sending.clear()
            if serial is not None:
                serial.close()
            children.stop_all()
            station.close()
    wall = w1 - w0
    stats = children.emulator_stats
    threads = {name: round(100 * (th1.get(name, 0.0) - th0.get(name, 0.0)) / wall, 2) for name in th1}
    return {
        "blimps": n, "cpu_pct": 100 * (c1 - c0) / wall, "threads_pct": threads,
        "user_pct": 100 * (u1 - u0) / wall, "system_pct": 100 * (x1 - x0) / wall,
        "context_switches_per_s": (cs1 - cs0) / wall,
        "bridges_cpu_pct": 100 * (b1 - b0) / wall if load in ("bridges", "hub") else None,
        "steal_pct_of_machine": 100 * (s1 - s0) / wall / (os.cpu_count() or 1),
        "step_us": stats.get("step_us", {}), "steps": stats.get("steps"), "vectorised": stats.get("vectorised"),
        "frames_sent": (stats.get("motive") or {}).get("sent"),
        "packets_good": sum(g["packets_good"] for g in (stats.get("gondolas") or {}).values()),
        "imu_requests": sum(g["imu_requests"] for g in (stats.get("gondolas") or {}).values()),
        "max_step_lag_s": stats.get("max_step_lag_s"),
        # the load really was there: IMU samples (answers) per second that came back, per blimp (slowest blimp)
        "imu_hz_min": min((imu1[i] - imu0[i]) / wall for i in ids) if load != "idle" else 0.0,
    }


def bench_plant(config: SystemConfig, counts: list[int]) -> list[dict]:
    from groundstation.emulator.plant import BatchPlant, Plant

    dt = 1.0 / config.emulator.physics_rate_hz
    out = []
    for n in counts:
        starts = [((0.0, 1.5 * i, -1.0), 0.0) for i in range(n)]
        wrench = [(0.01, 0.002 * i, -0.02, 1e-4) for i in range(n)]
        row: dict = {"blimps": n}
        for label, vectorised in (("vectorised_us", True), ("plain_float_us", False)):
            bp = BatchPlant(config.vehicle, config.realism, starts, vectorised=vectorised)
            bp.set_wrenches(wrench)
            row[label] = min(timeit.repeat(lambda bp=bp: bp.step(dt), number=500, repeat=7)) / 500 * 1e6
        plants = [Plant(config.vehicle, config.realism, p, yaw) for p, yaw in starts]
        for p, w in zip(plants, wrench):
            p.set_wrench(w)

        def step_all(plants=plants) -> None:
            for p in plants:
                p.step(dt)

        row["n_plants_us"] = min(timeit.repeat(step_all, number=500, repeat=7)) / 500 * 1e6
        out.append(row)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blimps", type=int, nargs="+", default=[1, 2, 4, 8, 16], help="fleet sizes (default 1 2 4 8 16)")
    ap.add_argument("--seconds", type=float, default=10.0, help="measurement window per run (default 10)")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds before the window (bridges initialise their IMU)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per fleet size, interleaved; the median is reported")
    ap.add_argument("--load", choices=["serial", "bridges", "hub", "idle"], default="serial",
                    help="serial: every blimp's bridge traffic on its ptys from one thread here (default); bridges: a "
                         "real firmware-bridge per blimp and Zenoh commands at --rate; hub: the same bridges in one bridge-hub "
                         "process (emulator.bridges: hub); idle: nothing on the ptys")
    ap.add_argument("--rate", type=float, default=100.0, help="command rate per blimp in Hz (default 100)")
    ap.add_argument("--mocap-rate", type=float, default=100.0, help="Motive frame rate in Hz (default 100)")
    ap.add_argument("--plant", action="store_true", help="also time BatchPlant.step against N Plant.step")
    ap.add_argument("--physics-rate", type=float, nargs="+", metavar="HZ",
                    help="emulator.physics_rate_hz of each run (several: interleaved, run by run; default the config's)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args()

    # Plain TCP: the emulator measured here, not the TLS of its link (docs/security.md has that cost)
    overrides = {"realism": {"mocap_rate_hz": args.mocap_rate}, "link": {"security": "insecure"}}
    config = load_config(overrides=overrides)
    physics = args.physics_rate or [config.emulator.physics_rate_hz]
    configs = {hz: load_config(overrides={**overrides, "emulator": {"physics_rate_hz": hz}}) for hz in physics}
    print(f"machine: {machine()}; load average {os.getloadavg()[0]:.2f}", flush=True)
    print(f"physics {', '.join(f'{hz:g}' for hz in physics)} Hz, Motive {args.mocap_rate:g} Hz, load: {args.load}"
          f"{f' (motor packets / commands at {args.rate:g} Hz per blimp)' if args.load != 'idle' else ''}", flush=True)
    cells = [(n, hz) for n in args.blimps for hz in physics]
    runs: dict[tuple[int, float], list[dict]] = {cell: [] for cell in cells}
    for r in range(args.repeat):
        for n, hz in cells:
            res = run_once(configs[hz], n, args.seconds, args.warmup, args.load, args.rate)
            runs[n, hz].append(res)
            print(f"  run {r + 1} N={n:2d}, physics {hz:g} Hz: emulator {res['cpu_pct']:5.1f} % of a core, step p50 "
                  f"{res['step_us'].get('p50')} us p99 {res['step_us'].get('p99')} us, steal "
                  f"{res['steal_pct_of_machine']:.1f} %; user {res['user_pct']:.1f} % system {res['system_pct']:.1f} %, "
                  f"{res['context_switches_per_s']:.0f} context switches/s", flush=True)
    summary = []
    for n, hz in cells:
        rs = runs[n, hz]
        summary.append({
            "blimps": n, "physics_rate_hz": hz,
            "cpu_pct": statistics.median(r["cpu_pct"] for r in rs),
            "cpu_pct_runs": [round(r["cpu_pct"], 2) for r in rs],
            "step_p50_us": statistics.median(r["step_us"].get("p50", 0) for r in rs),
            "step_p99_us": statistics.median(r["step_us"].get("p99", 0) for r in rs),
            "step_max_us": max(r["step_us"].get("max", 0) for r in rs),
            "bridges_cpu_pct": (statistics.median(r["bridges_cpu_pct"] for r in rs)
                                if args.load in ("bridges", "hub") else None),
            "steal_pct": statistics.median(r["steal_pct_of_machine"] for r in rs),
            "threads_pct": rs[len(rs) // 2]["threads_pct"],
            "vectorised": rs[0]["vectorised"],
            "imu_hz_min": min(r["imu_hz_min"] for r in rs),
        })
    one = {s["physics_rate_hz"]: s["cpu_pct"] for s in summary if s["blimps"] == 1}
    print()
    print("| blimps | physics (Hz) | emulator CPU (% of a core) | x N=1 | physics step p50 / p99 / max (us) "
          "| bridges CPU (sum) | IMU back (Hz, slowest blimp) | steal |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for s in summary:
        base = one.get(s["physics_rate_hz"])
        ratio = f"{s['cpu_pct'] / base:.2f}" if base else "-"
        bridges = f"{s['bridges_cpu_pct']:.1f} %" if s["bridges_cpu_pct"] is not None else "-"
        print(f"| {s['blimps']} | {s['physics_rate_hz']:g} | {s['cpu_pct']:.1f} | {ratio} | {s['step_p50_us']:g} / {s['step_p99_us']:g} / "
              f"{s['step_max_us']:g} | {bridges} | {s['imu_hz_min']:.0f} | {s['steal_pct']:.1f} % |")
    print()
    print("emulator CPU by thread (% of a core, the median run):")
    for s in summary:
        top = sorted(s["threads_pct"].items(), key=lambda kv: -kv[1])
        print(f"  N={s['blimps']:2d}, {s['physics_rate_hz']:g} Hz: " + ", ".join(f"{k} {v:.1f}" for k, v in top if v >= 0.05))
    plant = None
    if args.plant:
        plant = bench_plant(config, args.blimps)
        print()
        print("| blimps | BatchPlant vectorised (us/step) | BatchPlant plain floats | N x Plant |")
        print("|---:|---:|---:|---:|")
        for row in plant:
            print(f"| {row['blimps']} | {row['vectorised_us']:.1f} | {row['plain_float_us']:.1f} | {row['n_plants_us']:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine(), "load": args.load, "mocap_rate_hz": args.mocap_rate,
                                               "physics_rates_hz": physics, "summary": summary,
                                               "runs": {f"{n}@{hz:g}": rs for (n, hz), rs in runs.items()},
                                               "plant": plant}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
