#!/usr/bin/env python3
"""Benchmark the router's added latency: a command's put at the station -> its arrival in the bridge's callback,
straight to the bridge (topology direct) against through `groundstation router` (topology router), paired.

Each round starts a router and two real `firmware-bridge` processes, each on an emulated gondola (IMU at 100 Hz):
blimp 01's bridge listens and this process connects to it as a peer (direct); blimp 02's bridge is a client of the
router, and so is this process's second session (routed). Commands go out alternately, one to each, `--rate` per
second on each path, so every routed command has a direct neighbour a few milliseconds away on the same machine:
the difference of a pair is the router's cost, with the machine's load common to both. The order within a pair
swaps every round. Everything is mutual TLS with a throw-away lab PKI and every command signed, as in a flight.

Publish -> receive is the bridge's own receive time (`blimp/<id>/bridge/timing`: its CLOCK_MONOTONIC at the
callback's entry) minus the command's `sender_time_ns` (the same clock: one machine), for every applied command.
Also reported: put -> that timing message back here (the round trip, two crossings each way through the router for
the routed path) and the router process's CPU share.

    python -m tools.bench_router [--rounds 3] [--seconds 20] [--rate 100] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import GROUNDSTATION, read_command_secret
from firmware_bridge.shared.session import open_session, wait_matching
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build, with_updates
from firmware_bridge.shared.wire import CommandAuth, decode_cmd_timing, decode_status, encode_command, new_epoch
from tools.benchlib import add_command_options, cpu_seconds, machine, open_epoch, quantiles

REPO = Path(__file__).resolve().parent.parent
PATHS = ("direct", "router")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="rounds, each with fresh processes (default 3)")
    add_command_options(ap, "commands per round, in seconds (default 20)", "commands per second on each path (default 100)")
    args = ap.parse_args()
    results = [run_round(args, r) for r in range(args.rounds)]
    print("\nside by side: put -> received by the bridge (us); router CPU in % of one core")
    print(f"{'round':>5} {'first':>7} {'direct p50':>11} {'p99':>8} {'router p50':>11} {'p99':>8} "
          f"{'pair diff p50':>14} {'p90':>7} {'router CPU':>11} {'load':>5}")
    for i, res in enumerate(results):
        d, r, diff = res["direct"]["put_to_rx_us"], res["router"]["put_to_rx_us"], res["paired_difference_us"]
        print(f"{i + 1:>5} {res['first']:>7} {d.get('p50', 0):11.1f} {d.get('p99', 0):8.1f} {r.get('p50', 0):11.1f} "
              f"{r.get('p99', 0):8.1f} {diff.get('p50', 0):14.1f} {diff.get('p90', 0):7.1f} "
              f"{res['router_cpu_pct']:11.1f} {res['load_average'][0]:5.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


class Lines:
    """The LOCATORS / READY / STATS lines of a child, read on a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()

    def wait_for(self, prefix: str, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                hit = next((x for x in self.lines if x.startswith(prefix)), None)
                if hit is not None:
                    return hit
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SystemExit(f"no {prefix} line from a child within {timeout} s")
                self.cond.wait(left)


class CommandPath:
    """One station -> bridge path: the session, the signed publisher, the bridge's timing and status."""

    def __init__(self, name: str, session, link: LinkSettings, blimp_id: str) -> None:
        import zenoh

        self.name, self.session, self.blimp = name, session, blimp_id
        keys = blimp_keys(link, blimp_id)
        self.auth = CommandAuth(read_command_secret(link, blimp_id), blimp_id)
        self.epoch = new_epoch()
        self.nonce = 0
        self.sent: dict[int, int] = {}  # seq -> put time (ns)
        self.received: dict[int, int] = {}  # seq -> the bridge's receive time (ns)
        self.back: dict[int, int] = {}  # seq -> the timing message's arrival here (ns)
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(keys.timing, self._on_timing),
                     session.declare_subscriber(keys.status, self._on_status)]
        self.token = session.liveliness().declare_token(keys.alive_groundstation)
        self.pub = session.declare_publisher(keys.cmd, priority=zenoh.Priority.REAL_TIME, express=True,
                                             congestion_control=zenoh.CongestionControl.DROP)

    def _on_timing(self, sample) -> None:
        now = time.monotonic_ns()
        t = decode_cmd_timing(sample.payload.to_bytes())
        with self.lock:
            self.received[t.seq] = t.received_ns
            self.back[t.seq] = now

    def _on_status(self, sample) -> None:
        self.nonce = decode_status(sample.payload.to_bytes()).session_nonce

    def ready(self, timeout: float = 20.0) -> None:
        if not wait_matching(self.pub, timeout):
            raise SystemExit(f"{self.name}: no route to the bridge's command subscriber")
        deadline = time.monotonic() + timeout
        while not self.nonce and time.monotonic() < deadline:
            time.sleep(0.02)
        if not self.nonce:
            raise SystemExit(f"{self.name}: no bridge status (nonce)")

    def put_disarmed(self, seq: int) -> None:
        """A disarmed command (the epoch's opening: tools.benchlib.open_epoch), not timed."""
        self.pub.put(encode_command(seq, 0.0, 0.0, 0.0, 0.0, armed=False, epoch=self.epoch, nonce=self.nonce,
                                    auth=self.auth))

    def put(self, seq: int, wrench: tuple[float, float, float, float]) -> None:
        t_put = time.monotonic_ns()
        self.pub.put(encode_command(seq, *wrench, sender_time_ns=t_put, epoch=self.epoch, nonce=self.nonce, auth=self.auth))
        self.sent[seq] = t_put

    def latencies(self) -> tuple[dict[int, float], dict[int, float]]:
        with self.lock:
            rx = {s: (self.received[s] - t) / 1000.0 for s, t in self.sent.items() if s in self.received}
            rtt = {s: (self.back[s] - t) / 1000.0 for s, t in self.sent.items() if s in self.back}
        return rx, rtt


def run_round(args: argparse.Namespace, index: int) -> dict:
    import yaml

    from groundstation.config import SystemConfig
    from groundstation.emulator.gondola import Gondola
    from groundstation.security.pki import ephemeral_pki

    first = PATHS[index % 2]
    print(f"--- round {index + 1}/{args.rounds} ({first} first in each pair)", flush=True)
    stack = contextlib.ExitStack()
    procs: list[subprocess.Popen] = []
    sessions: list = []
    try:
        pki = stack.enter_context(ephemeral_pki(["01", "02"]))
        direct_link = build(LinkSettings, yaml.safe_load(pki.overlay.read_text())["link"])
        routed_link = with_updates(direct_link, {"topology": "router"})
        routed_overlay = pki.directory.parent / "routed.yaml"
        routed_overlay.write_text(yaml.safe_dump({"link": {**yaml.safe_load(pki.overlay.read_text())["link"], "topology": "router"}}))
        gondolas = {b: Gondola(SystemConfig(), realism="ideal", imu_reset_time_s=0.05) for b in ("01", "02")}
        for g in gondolas.values():
            g.start()
            stack.callback(g.close)

        def spawn(argv: list[str]) -> Lines:
            p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, text=True)
            procs.append(p)
            return Lines(p)

        router = spawn([sys.executable, "-m", "groundstation", "router", "--config", str(routed_overlay), "--listen",
                        "tls/127.0.0.1:0", "--blimps", "02"])
        router_loc = json.loads(router.wait_for("LOCATORS").split(" ", 1)[1])
        router_pid = procs[-1].pid
        common = ["--stats-on-exit", "--set", "bridge.imu_reset_gpio=null", "--log-level", "WARNING"]
        g1, g2 = gondolas["01"], gondolas["02"]
        direct = spawn([sys.executable, "-m", "firmware_bridge.main", "--config", str(pki.overlay), "--id", "01",
                        "--motor-port", g1.motor_path, "--imu-port", g1.imu_path, "--listen", "tls/127.0.0.1:0",
                        "--print-locators", *common])
        direct_loc = json.loads(direct.wait_for("LOCATORS").split(" ", 1)[1])
        routed = spawn([sys.executable, "-m", "firmware_bridge.main", "--config", str(routed_overlay), "--id", "02",
                        "--motor-port", g2.motor_path, "--imu-port", g2.imu_path, "--connect", router_loc[0],
                        "--set", "link.bridge.listen=[]", *common])
        routed.wait_for("READY")
        s_direct = open_session(connect=direct_loc, link=direct_link, role=GROUNDSTATION, blimps=["01"])
        sessions.append(s_direct)
        s_routed = open_session(connect=router_loc, link=routed_link, role=GROUNDSTATION, blimps=["02"])
        sessions.append(s_routed)
        paths = {"direct": CommandPath("direct", s_direct, direct_link, "01"), "router": CommandPath("router", s_routed, routed_link, "02")}
        for p in paths.values():
            p.ready()
        time.sleep(1.0)  # the bridges have seen the tokens; IMU running
        order = [paths[first], paths[PATHS[1 - PATHS.index(first)]]]
        period = 1.0 / args.rate
        wrenches = [(0.002 * (i % 7), 0.0015 * (i % 5), -0.004 - 0.0005 * (i % 61), 1e-5 * (i % 3)) for i in range(420)]
        seq = open_epoch(lambda n: [p.put_disarmed(n) for p in order], args.rate)
        c0, t0 = cpu_seconds(router_pid), time.monotonic()
        nxt = t0
        while time.monotonic() - t0 < args.seconds:
            seq += 1
            for k, p in enumerate(order):
                p.put(seq, wrenches[seq % len(wrenches)])
                if k == 0:
                    time.sleep(period / 4)  # the pair's second command a quarter period later, not in the same burst
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        wall = time.monotonic() - t0
        router_cpu = (cpu_seconds(router_pid) - c0) / wall
        time.sleep(0.5)
        lat = {name: p.latencies() for name, p in paths.items()}
        pairs = [lat["router"][0][s] - lat["direct"][0][s] for s in range(1, seq + 1)
                 if s in lat["router"][0] and s in lat["direct"][0]]
        result: dict = {"machine": machine(), "round": index + 1, "first": first, "rate_hz": args.rate,
                        "commands_per_path": seq, "seconds": round(wall, 2), "load_average": os.getloadavg(),
                        "router_cpu_pct": round(100 * router_cpu, 2)}
        for name in PATHS:
            rx, rtt = lat[name]
            result[name] = {"put_to_rx_us": quantiles(list(rx.values())), "round_trip_us": quantiles(list(rtt.values())),
                            "lost": seq - len(rx)}
        result["paired_difference_us"] = quantiles(pairs)
        result["paired_difference_mean_us"] = round(statistics.fmean(pairs), 1) if pairs else None
    finally:
        for s in sessions:
            s.close()
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
            try:
                p.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate(timeout=5)
        stack.close()
    for name in PATHS:
        q, rt = result[name]["put_to_rx_us"], result[name]["round_trip_us"]
        print(f"  {name:<6} put -> bridge rx p50 {q.get('p50', 0):7.1f}  p90 {q.get('p90', 0):7.1f}  p99 {q.get('p99', 0):8.1f}"
              f"  max {q.get('max', 0):8.1f} us;  round trip p50 {rt.get('p50', 0):7.1f} p99 {rt.get('p99', 0):8.1f} us;"
              f"  lost {result[name]['lost']} of {seq}")
    d = result["paired_difference_us"]
    print(f"  router - direct, paired: p50 {d.get('p50', 0):.1f}  p90 {d.get('p90', 0):.1f}  mean "
          f"{result['paired_difference_mean_us']} us; router CPU {result['router_cpu_pct']:.1f} % of one core at "
          f"{args.rate:g} Hz; load average {result['load_average'][0]:.2f}")
    return result


if __name__ == "__main__":
    sys.exit(main())
