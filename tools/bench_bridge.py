#!/usr/bin/env python3
"""Benchmark the bridge: command received -> motor packet written, and the bridge's CPU share at 100 Hz commands.

Runs a real `firmware-bridge` process on the emulated gondola's pseudo-terminals (motor board and BNO055, IMU at
100 Hz), and this process as the ground station over Zenoh on 127.0.0.1 (token, REAL_TIME/express publisher).
Every command has its own wrench, so every motor packet can be matched to the command that caused it.

Reported:
- bridge-internal latency, command received (Zenoh callback entry) -> motor packet written (write() returned),
  measured by the bridge itself on its monotonic clock for every applied command (printed by --stats-on-exit);
- end-to-end latency, publisher put() here -> first arrival of that packet at the emulated board (CLOCK_MONOTONIC
  is one clock for all processes of the machine);
- the bridge process's CPU share (user + system time from /proc/<pid>/stat over the window / wall time, in % of one
  core), idle (IMU at 100 Hz, re-send at 50 Hz, no commands) and with commands at --rate.

    python -m tools.bench_bridge [--seconds 20] [--rate 100] [--no-imu] [--json out.json]
    python -m tools.bench_bridge --links tcp,tls --rounds 3      # the secured link's cost, paired and interleaved

`--links`: tls (the default: mutual TLS with a throw-away lab PKI, every command signed, as in a flight) and/or tcp
(`link.security: insecure`); with both, each round runs a bridge on each in turn, so both see the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder
from firmware_bridge.shared.security import GROUNDSTATION, read_command_secret
from firmware_bridge.shared.session import open_session, wait_matching
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build, with_updates
from firmware_bridge.shared.wire import CommandAuth, decode_status, encode_command, new_epoch
from tools.benchlib import (
    add_command_options,
    add_link_options,
    cpu_seconds,
    machine,
    open_epoch,
    over_links,
    print_side_by_side,
    quantiles,
    write_results,
)

REPO = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_command_options(ap, "measurement window with commands (default 20)", "command rate in Hz (default 100)")
    ap.add_argument("--idle-seconds", type=float, default=5.0, help="window without commands for the idle CPU share")
    ap.add_argument("--no-imu", action="store_true", help="run the bridge without the BNO055")
    ap.add_argument("--realtime", type=int, metavar="PRIO", help="start the bridge with --realtime PRIO (SCHED_FIFO)")
    add_link_options(ap)
    args = ap.parse_args()
    results = over_links(args, lambda _round, kind: run_once(args, kind))
    print_side_by_side(results, args.rounds, "us; CPU in % of one core",
                       f"{'rx->written p50':>16} {'p99':>8} {'put->board p50':>15} {'p99':>8} {'CPU idle':>9} {'CPU at rate':>12} "
                       f"{'load':>5}", _side_by_side_cells)
    write_results(args.json, results)
    return 0


def _side_by_side_cells(res: dict) -> str:
    internal, e2e = res["internal_rx_to_write_us"], res["end_to_end_put_to_board_us"]
    return (f"{internal.get('p50_us', 0):16.1f} {internal.get('p99_us', 0):8.1f} {e2e.get('p50', 0):15.1f} "
            f"{e2e.get('p99', 0):8.1f} {res['cpu_share_idle_pct']:9.1f} {res['cpu_share_at_rate_pct']:12.1f} "
            f"{res['load_average'][0]:5.2f}")


def run_once(args: argparse.Namespace, kind: str) -> dict:
    import contextlib

    import yaml

    from groundstation.config import SystemConfig
    from groundstation.emulator.gondola import Gondola
    from groundstation.security.pki import ephemeral_pki

    arrivals: list[tuple[int, bytes]] = []
    lock = threading.Lock()

    def on_packet(_t, p) -> None:
        now = time.monotonic_ns()
        with lock:
            arrivals.append((now, p.to_bytes()))

    mixer, encoder = Mixer(), PacketEncoder()
    # A cycle of distinct wrenches: every command's packet differs from the previous and the next ones.
    wrenches = [(0.002 * (i % 7), 0.0015 * (i % 5), -0.004 - 0.0005 * (i % 61), 1e-5 * (i % 3)) for i in range(420)]
    packets = [encoder.encode(mixer.duties(w)) for w in wrenches]

    stack = contextlib.ExitStack()
    if kind == "tls":
        pki = stack.enter_context(ephemeral_pki(["01"]))
        link_args = ["--config", str(pki.overlay), "--listen", "tls/127.0.0.1:0"]
        link = build(LinkSettings, yaml.safe_load(pki.overlay.read_text())["link"])
    else:
        link_args = ["--set", "link.security=insecure", "--listen", "tcp/127.0.0.1:0"]
        link = with_updates(LinkSettings(), {"security": "insecure"})
    gondola = Gondola(SystemConfig(), realism="ideal", imu_reset_time_s=0.05, on_packet=on_packet)
    gondola.start()
    cmd = [sys.executable, "-m", "firmware_bridge.main", "--motor-port", gondola.motor_path, "--imu-port", gondola.imu_path,
           *link_args, "--print-locators", "--stats-on-exit", "--set", "bridge.imu_reset_gpio=null",
           "--log-level", "WARNING"]
    if args.no_imu:
        cmd.append("--no-imu")
    if args.realtime is not None:
        cmd += ["--realtime", str(args.realtime)]
    bridge = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
    session = None
    try:
        locators = None
        for line in bridge.stdout:
            if line.startswith("LOCATORS"):
                locators = json.loads(line.split(" ", 1)[1])
            if line.startswith("READY"):
                break
        if locators is None:
            raise SystemExit("the bridge did not start")
        keys = blimp_keys(link, "01")
        session = open_session(connect=locators, link=link, role=GROUNDSTATION, blimps=["01"])
        auth = CommandAuth(read_command_secret(link, "01"), "01") if kind == "tls" else None
        nonces: list[int] = []
        status_sub = session.declare_subscriber(  # noqa: F841 (kept alive)
            keys.status, lambda s: nonces.append(decode_status(s.payload.to_bytes()).session_nonce))
        token = session.liveliness().declare_token(keys.alive_groundstation)  # noqa: F841 (kept alive)
        import zenoh

        pub = session.declare_publisher(keys.cmd, priority=zenoh.Priority.REAL_TIME, express=True,
                                        congestion_control=zenoh.CongestionControl.DROP)
        if not wait_matching(pub, 10.0):
            raise SystemExit("no route to the bridge's command subscriber")
        time.sleep(1.0)  # IMU initialised, token seen, a status (the nonce) received
        if not nonces:
            raise SystemExit("no bridge status")
        nonce, epoch = nonces[-1], new_epoch()

        # ---------------------------------------------------------------- idle window
        c0, t0 = cpu_seconds(bridge.pid), time.monotonic()
        time.sleep(args.idle_seconds)
        idle_share = (cpu_seconds(bridge.pid) - c0) / (time.monotonic() - t0)

        # ---------------------------------------------------------------- commands
        sends: list[tuple[int, int]] = []  # (put time ns, index into packets)
        period = 1.0 / args.rate
        seq = open_epoch(lambda n: pub.put(encode_command(n, 0.0, 0.0, 0.0, 0.0, armed=False, epoch=epoch, nonce=nonce,
                                                          auth=auth)), args.rate)
        with lock:
            arrivals.clear()
        c0, t0 = cpu_seconds(bridge.pid), time.monotonic()
        nxt = t0
        while time.monotonic() - t0 < args.seconds:
            seq += 1
            i = seq % len(wrenches)
            t_put = time.monotonic_ns()
            pub.put(encode_command(seq, *wrenches[i], sender_time_ns=t_put, epoch=epoch, nonce=nonce, auth=auth))
            sends.append((t_put, i))
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        wall = time.monotonic() - t0
        busy_share = (cpu_seconds(bridge.pid) - c0) / wall
        time.sleep(0.2)

        with lock:
            arr = list(arrivals)
        # end to end: first arrival of command k's packet after its put and before the next command's put
        e2e, unmatched, j = [], 0, 0
        for k, (t_put, i) in enumerate(sends):
            t_next = sends[k + 1][0] if k + 1 < len(sends) else t_put + int(1e9)
            while j < len(arr) and arr[j][0] < t_put:
                j += 1
            hit = next((t for t, p in arr[j:j + 8] if p == packets[i] and t < t_next + int(50e6)), None)
            if hit is None:
                unmatched += 1
            else:
                e2e.append((hit - t_put) / 1000.0)
    finally:
        if session is not None:
            session.close()
        bridge.terminate()
        out, _ = bridge.communicate(timeout=15)
        gondola.close()
        stack.close()
    stats = next((json.loads(line.split(" ", 1)[1]) for line in out.splitlines() if line.startswith("STATS")), {})
    internal = stats.get("latency", {})
    e2e_q = quantiles(e2e)

    result = {
        "machine": machine(),
        "link": kind,
        "rate_hz": args.rate,
        "seconds": round(wall, 2),
        "commands_sent": len(sends),
        "bridge_received": stats.get("received"),
        "bridge_accepted": stats.get("accepted"),
        "internal_rx_to_write_us": internal,
        "end_to_end_put_to_board_us": e2e_q,
        "unmatched_commands": unmatched,
        "cpu_share_idle_pct": round(100 * idle_share, 2),
        "cpu_share_at_rate_pct": round(100 * busy_share, 2),
        "imu": not args.no_imu,
        "realtime": args.realtime,
        "bridge_rejected": stats.get("rejected"),
        "load_average": os.getloadavg(),
        "bridge_max_rss_kb": stats.get("max_rss_kb"),
    }
    print(f"machine: {result['machine']}")
    print(f"link: {'mutual TLS, signed commands' if kind == 'tls' else 'plain TCP (insecure)'}")
    print(f"commands: {len(sends)} at {args.rate:g} Hz over {wall:.1f} s; bridge received {stats.get('received')}, "
          f"applied {stats.get('accepted')}; IMU {'on (100 Hz)' if not args.no_imu else 'off'}; "
          f"SCHED_FIFO {args.realtime if args.realtime is not None else 'off'}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print("latency (us)                         n      p50      p90      p99      max")
    if internal.get("n"):
        print(f"  received -> packet written  {internal['n']:8d} {internal['p50_us']:8.1f} {internal['p90_us']:8.1f} "
              f"{internal['p99_us']:8.1f} {internal['max_us']:8.1f}   (target p99 <= 1000)")
    if e2e_q.get("n"):
        print(f"  put -> packet at the board  {e2e_q['n']:8d} {e2e_q['p50']:8.1f} {e2e_q['p90']:8.1f} "
              f"{e2e_q['p99']:8.1f} {e2e_q['max']:8.1f}   ({unmatched} unmatched)")
    print(f"bridge CPU share: idle {result['cpu_share_idle_pct']:.1f} %, at {args.rate:g} Hz commands "
          f"{result['cpu_share_at_rate_pct']:.1f} % of one core; max RSS {stats.get('max_rss_kb')} kB")
    return result


if __name__ == "__main__":
    sys.exit(main())
