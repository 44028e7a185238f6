#!/usr/bin/env python3
"""Benchmark: where a control tick's time goes, stage by stage, for one blimp and for a fleet.

A real `Flight` (its `_tick`, as a release calls it) with real pieces around it: every blimp has a real
`GroundLink` on one station Zenoh session (TCP on 127.0.0.1), a stand-in bridge session in the same process
publishes each blimp's IMU packet every tick and a status at 10 Hz and holds its liveliness token, commands are
signed (a throw-away command secret, as on a secured link) and put, and every blimp logs into a real `FlightLog`
(a fleet's logs on one shared writer process, `log.writer`, as the station opens them; the writers' CPU, from
/proc over the measured seconds, is printed with the load average). The blimps replay a simulated flight (the
line, by default x8: the barrier binds on most ticks) shifted onto a grid 2 m apart: mocap samples and gyro are
the simulated truth, so the controller meets the states, references and active sets of a flight. Ticks are
`1 / rate` apart in real time (caches go cold between them, as in a flight); each frame is preceded,
`loop.prepare_lead_s` before it, by the flight's preparation (link inputs, predicted state, the controller's model
terms), as the frame-triggered loop does; it is timed apart.

Each stage is timed by wrapping the function that does it (wall: perf_counter_ns, CPU: thread_time_ns):
link inputs (`Pilot._take_link_inputs`), estimate (`StateEstimator.estimate`), supervisor (`Pilot._supervise`),
neighbours (`set_neighbours`, a fleet), controller (`controller.step`, or the fleet's batch step), rta (the runtime
assurance: `RuntimeAssurance.decide`, and a batch's `FleetRtaCheck.checks`), sign (`wire.encode_command`), put (the
command publisher's `put`), records (`Pilot.finish_tick`); "other" is the rest of `Flight._tick` (the schedule, the
separation monitor, the deadline monitors, the pilot's own bookkeeping). The wrappers cost ~1 us a stage
(measured and printed). Figures are per tick (summed over the fleet) and per blimp; arrival -> published is the
frame's arrival to the end of each blimp's put (the worst blimp for a fleet).

`--knob JSON` adds a run of this checkout with OS knobs set (GIL switch interval, CPU affinity, a
/dev/cpu_dma_latency request held for the run), `fleet.batch_from` (`{"batch_from": 0}`: the fleet's tick blimp
by blimp instead of as one batch), `log.writer` (`{"log_writer": "per-log"}`: a writer process per log) or
`controller.cbf.qp.least_distance` (`{"least_distance": false}`: OSQP for every QP, the same replayed flight),
alternating with the plain run.

`--compare DIR` runs the same benchmark on the code in DIR (an export of another commit, `git archive COMMIT | tar
-x -C DIR`: this venv, DIR first on PYTHONPATH) and on this checkout, alternately, `--rounds` times each, and prints
them side by side.

    python -m tools.bench_tick --blimps 1 --blimps 8 --seconds 20
    python -m tools.bench_tick --blimps 1 --blimps 8 --seconds 15 --rounds 2 --compare /tmp/before
    python -m tools.bench_tick --blimps 16 --seconds 10 --knob '{"log_writer": "per-log"}'   # the writers' CPU
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

STAGES = ("link_inputs", "estimate", "supervisor", "neighbours", "controller", "rta", "sign", "put", "records",
          "other")


class StageClock:
    """Per-stage wall and CPU nanoseconds of the current tick, then one row per tick."""

    def __init__(self) -> None:
        self.current = {s: [0, 0] for s in STAGES}
        self.rows: list[dict[str, tuple[int, int]]] = []
        self.published: list[int] = []  # perf_counter_ns at the end of each put of this tick

    def wrap(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        acc = self.current[stage]
        wall, cpu = time.perf_counter_ns, time.thread_time_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            w0, c0 = wall(), cpu()
            try:
                return fn(*args, **kwargs)
            finally:
                acc[0] += wall() - w0
                acc[1] += cpu() - c0
        return timed

    def discard(self) -> None:
        """Forget what the stages accumulated (the preparation before the frame is not the tick)."""
        for v in self.current.values():
            v[0] = v[1] = 0

    def end_tick(self, wall_ns: int, cpu_ns: int) -> dict[str, tuple[int, int]]:
        inner_wall = sum(v[0] for s, v in self.current.items() if s != "other")
        inner_cpu = sum(v[1] for s, v in self.current.items() if s != "other")
        row = {s: (v[0], v[1]) for s, v in self.current.items() if s != "other"}
        row["other"] = (wall_ns - inner_wall, cpu_ns - inner_cpu)
        row["tick"] = (wall_ns, cpu_ns)
        for v in self.current.values():
            v[0] = v[1] = 0
        return row


class PutTimer:
    """Stands in for a publisher: times its `put` and notes when each command left."""

    def __init__(self, publisher: Any, clock: StageClock) -> None:
        self._put = clock.wrap("put", publisher.put)
        self._clock = clock
        self.publisher = publisher

    def put(self, payload: bytes) -> None:
        self._put(payload)
        self._clock.published.append(time.perf_counter_ns())

    def undeclare(self) -> None:
        self.publisher.undeclare()


class ReplayMocap:
    """A MocapSource whose samples the benchmark hands over itself."""

    def __init__(self) -> None:
        from groundstation.natnet.samples import NatNetStats

        self.on_sample: Any = None
        self.on_frame_end: Any = None
        self.stats = NatNetStats()

    async def start(self) -> None:
        return None

    async def stop(self) -> None:
        return None

    def poll(self) -> None:
        return None

    def warm(self) -> None:
        return None


def simulated_flight(config: Any, trajectory: str, speed: float, rate: float) -> tuple[np.ndarray, float]:
    """The true states of a lock-step simulated flight (lab realism) and its rate."""
    from groundstation.analysis.sim import LockstepSimulator, SimOptions

    res = LockstepSimulator(config, SimOptions("fbl-cbf", trajectory, speed, rate, "lab")).run()
    return np.asarray(res.state), rate


def bench_config(blimps: int, batch_from: int | None = None, log_writer: str | None = None,
                 least_distance: bool | None = None) -> Any:
    """The benchmark's configuration; `batch_from`: fleet.batch_from, `log_writer`: log.writer, `least_distance`:
    controller.cbf.qp.least_distance (None: the default; knobs of this checkout only, older code has no such
    options)."""
    from groundstation.config import SystemConfig

    c = SystemConfig()
    if batch_from is not None:
        c = dataclasses.replace(c, fleet=dataclasses.replace(c.fleet, batch_from=batch_from))
    if log_writer is not None:
        c = dataclasses.replace(c, log=dataclasses.replace(c.log, writer=cast("Literal['shared', 'per-log']", log_writer)))
    if least_distance is not None:
        cbf = c.controller.cbf
        cbf = dataclasses.replace(cbf, qp=dataclasses.replace(cbf.qp, least_distance=least_distance))
        c = dataclasses.replace(c, controller=dataclasses.replace(c.controller, cbf=cbf))
    return dataclasses.replace(
        c, link=dataclasses.replace(c.link, security="insecure"),
        loop=dataclasses.replace(c.loop, trigger="timer"),
        # A shared machine stalls the replay now and then: neither a deadline streak nor a late stand-in status
        # (10 Hz) may end a run early (the run measures the tick, not the supervisor).
        safety=dataclasses.replace(c.safety, missed_deadline_streak=100000, bridge_lost_s=5.0),
        log=dataclasses.replace(c.log, directory=tempfile.mkdtemp(prefix="bench-tick-")))


def grid_offsets(n: int, spacing: float = 1.0) -> list[np.ndarray]:
    """n horizontal offsets on a square grid `spacing` apart, centred on 0."""
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([[spacing * (i // side), spacing * (i % side), 0.0] for i in range(n)])
    return list(grid - grid.mean(axis=0))


class Rig:
    """N pilots in a real Flight, a station session, a stand-in bridge session, N logs."""

    def __init__(self, blimps: int, states: np.ndarray, rate: float, port: int, stages: bool = True,
                 batch_from: int | None = None, log_writer: str | None = None, least_distance: bool | None = None) -> None:
        from firmware_bridge.shared import wire
        from firmware_bridge.shared.keys import blimp_keys
        from groundstation.fleet import FleetMember, member_config
        from groundstation.flight.flight import Flight, FlightPlan, Seat
        from groundstation.flight.link import GroundLink, open_station_session
        from groundstation.logs.flightlog import FlightLog
        from groundstation.records import ControllerKind, TrajectoryKind

        self.wire = wire
        config = bench_config(blimps, batch_from, log_writer, least_distance)
        self.config, self.states, self.rate = config, states, rate
        middle = (states[:, 6:8].max(axis=0) + states[:, 6:8].min(axis=0)) / 2  # the flight centred in the room
        self.offsets = [o - np.array([*middle, 0.0]) for o in grid_offsets(blimps)]
        ids = [f"{i + 1:02d}" for i in range(blimps)]
        members = [FleetMember(j, i, str(j + 1), tuple(o)) for j, (i, o) in enumerate(zip(ids, self.offsets))]
        self.configs = [member_config(config, m) for m in members]
        endpoint = f"tcp/127.0.0.1:{port}"
        self.session = open_station_session(config, ids, [endpoint], [])
        import zenoh

        self.bridge = zenoh.open(self._bridge_config(endpoint))
        self.keys = [blimp_keys(config.link, i) for i in ids]
        self.imu_pubs = [self.bridge.declare_publisher(k.imu) for k in self.keys]
        self.status_pubs = [self.bridge.declare_publisher(k.status) for k in self.keys]
        self.tokens = [self.bridge.liveliness().declare_token(k.alive_bridge) for k in self.keys]
        self.links = [GroundLink(c, session=self.session).open() for c in self.configs]
        self.log_writer = shared_log_writer(config, blimps)
        self.logs = [FlightLog.open(config.log, {"bench": "tick"}, label=f"bench-{i}", **self.log_writer) for i in ids]
        self.clock = StageClock()
        for link, blimp in zip(self.links, ids):
            link.auth = wire.CommandAuth(os.urandom(32), blimp)  # signed as on a secured link
            link._cmd = PutTimer(link._cmd, self.clock)
        self.mocap = ReplayMocap()
        plan = FlightPlan(ControllerKind.FBL_CBF, TrajectoryKind(self.trajectory), self.speed, rate)
        self.flight = Flight(config, plan, mocap=self.mocap, clock=time.monotonic,
                             seats=[Seat(c, link, log) for c, link, log in zip(self.configs, self.links, self.logs)])
        if stages:
            self._instrument()
        else:  # bare: only the controller and the put are timed (two wrappers a blimp), the rest is "other"
            for pilot in self.flight.pilots:
                self._wrap_controller(pilot)
        batch = getattr(self.flight, "batch", None)  # a fleet ticked as one batch (older code: none)
        if batch is not None:  # its step is every blimp's controller at once
            batch.step = self.clock.wrap("controller", batch.step)
        rta_check = getattr(self.flight, "rta_check", None)  # every blimp's monitor check at once (older code: none)
        if stages and rta_check is not None:
            rta_check.checks = self.clock.wrap("rta", rta_check.checks)

    trajectory = "line"
    speed = 8.0

    @staticmethod
    def _bridge_config(endpoint: str) -> Any:
        import zenoh

        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        return cfg

    def _instrument(self) -> None:
        c = self.clock
        for pilot in self.flight.pilots:
            pilot._take_link_inputs = c.wrap("link_inputs", pilot._take_link_inputs)
            pilot.estimator.estimate = c.wrap("estimate", pilot.estimator.estimate)
            pilot._supervise = c.wrap("supervisor", pilot._supervise)
            pilot.set_neighbours = c.wrap("neighbours", pilot.set_neighbours)
            pilot.finish_tick = c.wrap("records", pilot.finish_tick)
            if pilot.rta is not None:
                pilot.rta.decide = c.wrap("rta", pilot.rta.decide)
            self._wrap_controller(pilot)
        self.wire.encode_command = c.wrap("sign", self.wire.encode_command)

    def _wrap_controller(self, pilot: Any) -> None:
        """Times `controller.step` of whatever controller the pilot holds (it may be rebuilt: retime)."""
        controller = pilot.controller
        controller.step = self.clock.wrap("controller", controller.step)

    def close(self) -> None:
        for link in self.links:
            link.close()
        for log in self.logs:
            log.close()
        if self.log_writer:
            self.log_writer["writer"].close()
        for t in self.tokens:
            t.undeclare()
        self.bridge.close()
        self.session.close()

    # ------------------------------------------------------------------------------------------------- replay
    def _state(self, index: int) -> np.ndarray:
        """The replayed true state of blimp `index` now (its start pose until its trajectory runs)."""
        pilot = self.flight.pilots[index]
        k = 0
        if pilot.flown and pilot.trajectory is not None:
            k = min(len(self.states) - 1, max(0, int((time.monotonic() - pilot.t_trajectory) * self.rate)))
        x = self.states[k].copy()
        x[6:9] += self.offsets[index]
        return x

    def publish_bridge(self, k: int, xs: list[np.ndarray]) -> None:
        """What each blimp's bridge sends before the frame: its IMU packet every tick, its status at 10 Hz."""
        from firmware_bridge.shared.attitude import euler_to_quat

        wire, now_ns = self.wire, time.monotonic_ns()
        for i, x in enumerate(xs):
            packet = wire.ImuPacket(k, now_ns - 2_000_000, now_ns, tuple(float(v) for v in x[3:6]),
                                    tuple(euler_to_quat(*map(float, x[9:12]))), (0.0, 0.0, 0.0))
            self.imu_pubs[i].put(wire.encode_imu(packet))
            if k % max(1, round(self.rate / 10)) == 0:
                status = wire.BridgeStatus(seq=k, t_pub_ns=now_ns, state=wire.BridgeState.ACTIVE)
                self.status_pubs[i].put(wire.encode_status(status))

    def deliver_frame(self, k: int, xs: list[np.ndarray]) -> None:
        """Frame k's samples, as the NatNet reader hands them to the flight."""
        from firmware_bridge.shared.attitude import euler_to_quat
        from groundstation.natnet.samples import MocapSample

        now = time.monotonic()
        for i, x in enumerate(xs):
            euler = (float(x[9]), float(x[10]), float(x[11]))
            self.mocap.on_sample(MocapSample(k, i + 1, now - 0.004, now, now - 0.001, tuple(map(float, x[6:9])),
                                             tuple(euler_to_quat(*euler)), euler, True, 0.0001, clock_synced=True, body=i))

    async def run(self, seconds: float) -> dict[str, Any]:
        """Tick for `seconds` (after a second of warm-up, left out), one frame every 1 / rate."""
        period, n = 1.0 / self.rate, len(self.flight.pilots)
        c = self.clock
        rows, arrival_to_put, mocap_ns, prepare_ns, telemetry_ns = [], [], [], [], []
        t_next = time.monotonic() + period
        warm = int(self.rate)
        writers = WriterCpu({log.writer_pid for log in self.logs})
        for k in range(1, int((seconds + 1.0) * self.rate) + 1):
            if k == warm + 1:
                writers.start()
            await asyncio.sleep(max(0.0, t_next - time.monotonic()))
            xs = [self._state(i) for i in range(n)]
            self.publish_bridge(k, xs)
            await asyncio.sleep(0.0005)  # the IMU packets cross the link
            p0 = time.perf_counter_ns()
            self.flight._prepare()  # as the frame-triggered loop does loop.prepare_lead_s before the frame
            prepare_ns.append(time.perf_counter_ns() - p0)
            c.discard()
            await asyncio.sleep(self.config.loop.prepare_lead_s)
            c.published.clear()
            a0 = time.perf_counter_ns()
            self.deliver_frame(k, xs)
            w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            self.flight._tick(time.monotonic(), k, 0)
            row = c.end_tick(time.perf_counter_ns() - w0, time.thread_time_ns() - c0)
            if k > warm:
                rows.append(row)
                mocap_ns.append(w0 - a0)
                if c.published:
                    arrival_to_put.append(max(c.published) - a0)
                # One blimp's telemetry message a tick, built and encoded as Flight._publish_telemetry does after
                # the tick (outside it; a fleet at telemetry.rate_hz sends n * rate_hz of them a second)
                t0 = time.perf_counter_ns()
                self.flight.telemetry(k % n).to_wire()
                telemetry_ns.append(time.perf_counter_ns() - t0)
            t_next += period
        out = summarise(rows, arrival_to_put, mocap_ns, self.flight, n)
        out["prepare_p50_us"] = float(np.median(prepare_ns[warm:])) / 1e3
        out["telemetry_message_us"] = {"p50": float(np.median(telemetry_ns)) / 1e3,
                                       "p99": float(np.percentile(telemetry_ns, 99)) / 1e3}
        out["log_writers"], out["writers_cpu_pct"] = len(writers.pids), writers.percent()
        return out


def shared_log_writer(config: Any, blimps: int) -> dict[str, Any]:
    """`{"writer": SharedWriter}` when the fleet's logs share one writer process (log.writer), else {} (a writer
    per log; older code, without shared writers, too)."""
    shares = getattr(config.log, "shares_writer", None)
    if shares is None or not shares(blimps):
        return {}
    from groundstation.logs.shared_writer import SharedWriter

    return {"writer": SharedWriter.start()}


class WriterCpu:
    """The log writer processes' CPU (user + system, from /proc) over the measured seconds, % of one core."""

    def __init__(self, pids: set[int]) -> None:
        self.pids = pids
        self._t0 = time.monotonic()
        self._cpu0 = self._cpu()

    def _cpu(self) -> float:
        from tools.benchlib import cpu_seconds

        return sum(cpu_seconds(pid) for pid in self.pids)

    def start(self) -> None:
        self._t0, self._cpu0 = time.monotonic(), self._cpu()

    def percent(self) -> float:
        return 100.0 * (self._cpu() - self._cpu0) / max(1e-9, time.monotonic() - self._t0)


def summarise(rows: list[dict[str, tuple[int, int]]], arrival_to_put: list[int], mocap_ns: list[int], flight: Any,
              n: int) -> dict[str, Any]:
    """Medians and p99s (us) per stage, per tick and per blimp; the CBF's statuses; the pilots' states."""
    out: dict[str, Any] = {"blimps": n, "ticks": len(rows), "stages": {}}
    for stage in (*STAGES, "tick"):
        wall = np.array([r[stage][0] for r in rows]) / 1e3
        cpu = np.array([r[stage][1] for r in rows]) / 1e3
        out["stages"][stage] = {"wall_p50": float(np.median(wall)), "wall_p99": float(np.percentile(wall, 99)),
                                "cpu_p50": float(np.median(cpu)), "cpu_mean": float(np.mean(cpu))}
    out["mocap_in_p50_us"] = float(np.median(mocap_ns)) / 1e3
    a = np.array(arrival_to_put) / 1e3
    out["arrival_to_last_put_us"] = {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99))} if len(a) else {}
    counts: dict[str, int] = {}
    for p in flight.pilots:
        for status, count in p.cbf_counts.items():
            counts[str(status)] = counts.get(str(status), 0) + count
    out["cbf"] = counts
    out["states"] = [str(p.supervisor.state) for p in flight.pilots]
    out["aborts"] = sorted({e.reason for p in flight.pilots for e in p.supervisor.events if e.state == "aborted"})
    beyond = out["stages"]["tick"]["wall_p50"] - out["stages"]["controller"]["wall_p50"]
    out["beyond_controller_per_blimp_p50_us"] = beyond / n
    return out


def wrapper_cost_us() -> float:
    """What one timed call costs beyond the call itself (median of many)."""
    c = StageClock()
    f = c.wrap("other", lambda: None)
    samples = []
    for _ in range(2000):
        t0 = time.perf_counter_ns()
        f()
        samples.append(time.perf_counter_ns() - t0)
    return float(np.median(samples)) / 1e3


def apply_knobs(knobs: dict[str, Any]) -> Any:
    """The OS knobs of a run: the GIL switch interval, CPU affinity, and a /dev/cpu_dma_latency request (held while
    the returned file is open; None when not asked for)."""
    if knobs.get("switch_interval") is not None:
        sys.setswitchinterval(knobs["switch_interval"])
    if knobs.get("cpus"):
        os.sched_setaffinity(0, set(knobs["cpus"]))
    if knobs.get("dma_latency_us") is None:
        return None
    holder = open("/dev/cpu_dma_latency", "wb", buffering=0)  # held for the run: the caller closes it
    holder.write(int(knobs["dma_latency_us"]).to_bytes(4, "little"))
    return holder


async def measure(blimps: int, seconds: float, port: int, stages: bool = True,
                  knobs: dict[str, Any] | None = None) -> dict[str, Any]:
    knobs = knobs or {}
    holder = apply_knobs(knobs)
    try:
        result = await _measure(blimps, seconds, port, stages, knobs.get("batch_from"), knobs.get("log_writer"),
                                knobs.get("least_distance"))
    finally:
        if holder is not None:
            holder.close()
    result["knobs"] = knobs
    return result


async def _measure(blimps: int, seconds: float, port: int, stages: bool, batch_from: int | None,
                   log_writer: str | None, least_distance: bool | None = None) -> dict[str, Any]:
    config = bench_config(blimps)
    states, rate = simulated_flight(config, Rig.trajectory, Rig.speed, 100.0)
    rig = Rig(blimps, states, rate, port, stages, batch_from, log_writer, least_distance)
    try:
        await asyncio.sleep(0.5)  # the bridge session's declarations reach the station
        result = await rig.run(seconds)
    finally:
        rig.close()
    result["wrapper_us"] = wrapper_cost_us()
    result["mode"] = "stages" if stages else "bare"
    result["load_average"] = os.getloadavg()[0]
    import groundstation

    result["code_path"] = str(Path(groundstation.__file__).parent)
    return result


def print_table(results: list[dict[str, Any]]) -> None:
    print(f"{'code':<14} {'N':>2} {'mode':<6} " + " ".join(f"{s[:10]:>10}" for s in (*STAGES, "tick"))
          + f" {'beyond/N':>8} {'arr->put p50':>12} {'p99':>7} {'writers':>7} {'wCPU%':>5} {'load':>5}")
    for r in results:
        st = r["stages"]
        cells = " ".join(f"{st[s]['wall_p50']:5.0f}/{st[s]['cpu_p50']:<4.0f}" for s in (*STAGES, "tick"))
        a = r.get("arrival_to_last_put_us") or {}
        print(f"{r.get('code', 'this'):<14} {r['blimps']:>2} {r['mode']:<6} {cells} {r['beyond_controller_per_blimp_p50_us']:8.0f} "
              f"{a.get('p50', 0):12.0f} {a.get('p99', 0):7.0f} {r['log_writers']:7d} {r['writers_cpu_pct']:5.1f} "
              f"{r['load_average']:5.2f}")
    print("cells: wall p50 / CPU p50 in us per tick (a fleet: summed over its blimps); beyond/N: tick - controller, "
          "per blimp; arr->put: the frame's arrival to the last blimp's command put; writers: log writer processes, "
          "wCPU%: their CPU together (% of one core); load: the 1-minute load average at the end")


def run_child(code_dir: Path | None, blimps: int, seconds: float, port: int, bare: bool,
              knobs: dict[str, Any] | None = None) -> dict[str, Any]:
    """One measurement in a fresh process, on the code in `code_dir` (None: this checkout)."""
    env = dict(os.environ)
    here = Path(__file__).resolve().parent.parent
    root = code_dir if code_dir is not None else here
    env["PYTHONPATH"] = f"{root}{os.pathsep}{env.get('PYTHONPATH', '')}"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--blimps", str(blimps), "--seconds",
           str(seconds), "--port", str(port), "--knobs", json.dumps(knobs or {})] + (["--bare"] if bare else [])
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"child on {root} failed:\n{proc.stderr[-3000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["code"] = ("before" if code_dir is not None else "after") + ("+" + ",".join(sorted(knobs)) if knobs else "")
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blimps", type=int, action="append", help="fleet sizes (repeatable; default 1 and 8)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--compare", type=Path, metavar="DIR", help="the code to compare with, alternately")
    ap.add_argument("--port", type=int, default=17447)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--bare", action="store_true",
                    help="time only the controller and the put (the stage wrappers' own cost left out of the tick)")
    ap.add_argument("--knob", action="append", default=[], metavar="JSON",
                    help='OS knobs of an extra run beside the plain one, alternately, e.g. \'{"dma_latency_us": 0}\', '
                         '\'{"switch_interval": 0.0005}\', \'{"cpus": [1]}\', or fleet.batch_from \'{"batch_from": 0}\' '
                         '(repeatable: one run each)')
    ap.add_argument("--knobs", default="{}", help=argparse.SUPPRESS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    sizes = args.blimps or [1, 8]
    if args.child:
        print(json.dumps(asyncio.run(measure(sizes[0], args.seconds, args.port, not args.bare, json.loads(args.knobs)))))
        return 0
    from tools.benchlib import machine

    print(machine())
    results = []
    for _ in range(args.rounds):
        for n in sizes:
            for code in ([args.compare] if args.compare else []) + [None]:
                results.append(run_child(code, n, args.seconds, args.port, args.bare))
                print_table(results[-1:])
            for knob in args.knob:
                results.append(run_child(None, n, args.seconds, args.port, args.bare, json.loads(knob)))
                print_table(results[-1:])
    print()
    print_table(results)
    for r in results:
        print(f"{r['code']:<14} N={r['blimps']}: CBF {r['cbf']}, states {sorted(set(r['states']))}, "
              f"wrappers {r['wrapper_us']:.2f} us each, preparation p50 {r.get('prepare_p50_us', 0):.0f} us, "
              f"a telemetry message p50 / p99 {r['telemetry_message_us']['p50']:.0f} / {r['telemetry_message_us']['p99']:.0f} us, "
              f"code {r['code_path']}, aborts {r['aborts']}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
