"""Benchmark: the station's 100 Hz stream against a real bridge process under a command flood, with the bridge held
to about a Pi Zero 2 W's CPU share.

    python -m tools.bench_bridge_flood [--seconds 10] [--cpu-share 0.125] [--cpu 1] [--json out.json]
    python -m tools.bench_bridge_flood flood --connect '["tls/..."]' --link DIR/link.yaml --seconds 2   # a flooder

A real `firmware-bridge` on the emulated gondola, mutual TLS with a throw-away lab PKI; this process is the station
(signed commands at 100 Hz, its token) and reads the bridge's status and its timing echo of every applied command.
A second process, the flooder, holds a copy of the station's certificate but not the blimp's secret (issue 17's
insider) and puts as fast as it can. Three windows, one bridge: no flood; junk (signed-looking commands for a random
epoch, no MAC: they meet the sample cap); look-alikes (the flying epoch, the bridge's nonce and a seq just ahead of
the station's, as an insider who reads the commands in clear can make: they pass the cap and are refused by the
MAC). Per window: commands sent and applied, put -> packet written (station put to the bridge's write, on the one
CLOCK_MONOTONIC of the machine) from the echoes of the window's commands, the bridge's failsafe trips and refusals
by reason (status counters, so window edges are within a status period, 0.2 s) and its CPU share.

The Pi's share is emulated by pinning the bridge to one CPU (`taskset`) and a CFS quota on its cgroup (cgroup v2
`cpu.max`, or v1 `cpu.cfs_quota_us`): `--cpu-share` of that CPU in every `--period-ms` (default 1/8 of a core per
8 ms: short periods so the throttling is fine-grained, as a slower CPU is, not 87 ms stops). Why 1/8: CPython on a
Cortex-A53 at 1 GHz is taken as about 8 times slower than on one core of a current x86 server (an estimate, not
measured here: no Pi at hand); the Pi's other three cores are not given, which is pessimistic for Zenoh's own
threads. The bridge runs with `bridge.realtime: off`: a SCHED_FIFO task escapes the CFS quota. Needs root (or a
delegated cgroup); without it the bench says so and runs unlimited.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml
import zenoh

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import GROUNDSTATION, read_command_secret
from firmware_bridge.shared.session import open_session, wait_matching
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from firmware_bridge.shared.wire import (
    BridgeStatus,
    CommandAuth,
    RejectReason,
    decode_cmd_timing,
    decode_status,
    encode_command,
    new_epoch,
)
from tools.benchlib import cpu_seconds, machine, open_epoch, quantiles

REPO = Path(__file__).resolve().parent.parent
W = (0.01, 0.0, -0.02, 0.0)
WINDOWS = ("none", "junk", "lookalike")


# --------------------------------------------------------------------------------------------- the flooder
def flood(args: argparse.Namespace) -> int:
    """Put junk or look-alike commands on blimp/01/cmd as fast as possible for --seconds; print 'FLOOD {...}'."""
    link = build(LinkSettings, yaml.safe_load(Path(args.link).read_text())["link"])
    keys = blimp_keys(link, "01")
    session = open_session(connect=json.loads(args.connect), link=link, role=GROUNDSTATION, blimps=["01"])
    try:
        pub = session.declare_publisher(keys.cmd, express=True)
        if not wait_matching(pub, 10.0):
            print("NO-MATCH", flush=True)
            return 1
        print("READY", flush=True)
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        sent, t0 = 0, time.monotonic()
        period = 1.0 / args.rate if args.rate else 0.0
        while time.monotonic() - t0 < args.seconds and not stop.is_set():
            if args.kind == "lookalike":  # the station's seq now, plus a little: always newer than the bridge's newest
                seq = int((time.monotonic_ns() - args.station_t0_ns) * 1e-9 * args.station_rate) + 20
                epoch = args.epoch
            else:
                seq, epoch = sent + 1, (sent * 2654435761 + 1) & 0xFFFFFFFF
            pub.put(encode_command(seq, *W, epoch=epoch, nonce=args.nonce))
            sent += 1
            if period:
                time.sleep(max(0.0, t0 + sent * period - time.monotonic()))
        print("FLOOD " + json.dumps({"sent": sent, "seconds": time.monotonic() - t0}), flush=True)
    finally:
        session.close()
    return 0


def flood_cmd(connect: list[str], link_file: Path, kind: str, seconds: float, *, nonce: int, epoch: int = 0,
              station_t0_ns: int = 0, rate: float = 0.0) -> list[str]:
    """The command line of a flooder process (also used by tests/e2e/test_bridge_intruders.py)."""
    return [sys.executable, "-m", "tools.bench_bridge_flood", "flood", "--connect", json.dumps(connect), "--link",
            str(link_file), "--kind", kind, "--seconds", str(seconds), "--nonce", str(nonce), "--epoch", str(epoch),
            "--station-t0-ns", str(station_t0_ns), "--rate", str(rate)]


# --------------------------------------------------------------------------------------------- the CPU share
@contextlib.contextmanager
def cpu_limited(pid: int, share: float, period_ms: float):
    """Put process `pid` in a cgroup of its own with a CFS quota of `share` of one CPU per period; yields how."""
    if share <= 0:
        yield "unlimited"
        return
    period_us = int(period_ms * 1000)
    quota_us = max(1000, int(share * period_us))  # the kernel's smallest quota is 1 ms
    v2 = Path("/sys/fs/cgroup/cgroup.controllers")
    if v2.exists() and "cpu" in v2.read_text().split():
        group, files = Path(f"/sys/fs/cgroup/bench-bridge-{pid}"), {"cpu.max": f"{quota_us} {period_us}"}
    else:
        group = Path(f"/sys/fs/cgroup/cpu/bench-bridge-{pid}")
        files = {"cpu.cfs_period_us": str(period_us), "cpu.cfs_quota_us": str(quota_us)}
    try:
        group.mkdir()
    except OSError as exc:
        yield f"unlimited (cannot make a cgroup: {exc})"
        return
    try:
        for name, value in files.items():
            (group / name).write_text(value)
        (group / "cgroup.procs").write_text(str(pid))
        yield f"cgroup {'v2 cpu.max' if 'cpu.max' in files else 'v1 cpu.cfs_quota_us'} {quota_us} us per {period_us} us"
    finally:
        with contextlib.suppress(OSError):
            group.rmdir()  # once the bridge has exited (see run): an empty group


# --------------------------------------------------------------------------------------------- the station
class Station:
    """This process as the ground station: token, signed commands at `rate`, the status and the timing echo."""

    def __init__(self, link: LinkSettings, locators: list[str], rate: float) -> None:
        self.keys = blimp_keys(link, "01")
        self.auth = CommandAuth(read_command_secret(link, "01"), "01")
        self.rate, self.epoch, self.seq, self.t0_ns = rate, new_epoch(), 0, time.monotonic_ns()
        self.status: BridgeStatus | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.latencies_us: dict[int, float] = {}  # by seq: put -> packet written, for every applied command
        self.lock = threading.Lock()
        self.session = open_session(connect=locators, link=link, role=GROUNDSTATION, blimps=["01"])
        s = self.session
        self._subs = [s.declare_subscriber(self.keys.status, self._on_status),
                      s.declare_subscriber(self.keys.timing, self._on_timing)]
        self._token = s.liveliness().declare_token(self.keys.alive_groundstation)
        self.pub = s.declare_publisher(self.keys.cmd, priority=zenoh.Priority.REAL_TIME, express=True)
        if not wait_matching(self.pub, 10.0):
            raise SystemExit("no route to the bridge's command subscriber")

    def _on_status(self, sample: zenoh.Sample) -> None:
        self.status = decode_status(sample.payload.to_bytes())

    def _on_timing(self, sample: zenoh.Sample) -> None:
        t = decode_cmd_timing(sample.payload.to_bytes())
        with self.lock:
            self.latencies_us[t.seq] = (t.written_ns - t.sender_time_ns) / 1000.0

    def fresh_status(self, timeout: float = 3.0) -> BridgeStatus:
        t0 = time.monotonic_ns()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.status
            if s is not None and s.t_pub_ns > t0:
                return s
            time.sleep(0.01)
        raise SystemExit("no fresh bridge status")

    def fly(self) -> None:
        """Signed commands at `rate` until `close()` (a thread): the stream never pauses between windows."""
        self.seq = open_epoch(lambda n: self.pub.put(encode_command(
            n, 0.0, 0.0, 0.0, 0.0, armed=False, epoch=self.epoch,
            nonce=self.status.session_nonce if self.status else 0, auth=self.auth)), self.rate)
        self.t0_ns = time.monotonic_ns()
        period, t0 = 1.0 / self.rate, self.t0_ns * 1e-9 - self.seq / self.rate
        while not self._stop.is_set():
            nonce = self.status.session_nonce if self.status else 0
            self.seq += 1
            self.pub.put(encode_command(self.seq, *W, epoch=self.epoch, nonce=nonce, auth=self.auth))
            self._stop.wait(max(0.0, t0 + self.seq * period - time.monotonic()))

    def start(self) -> None:
        self._thread = threading.Thread(target=self.fly, name="station", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.session.close()


# --------------------------------------------------------------------------------------------- one run
def window(station: Station, bridge_pid: int, kind: str, args: argparse.Namespace, pki) -> dict:
    """--seconds of the station's stream with a flooder of `kind` (or none) beside; the figures of that window."""
    flooder = None
    if kind != "none":  # started first: a Python start-up takes a second or two here
        nonce = station.status.session_nonce if station.status else 0
        flooder = subprocess.Popen(flood_cmd(args.locators, pki.overlay, kind, args.seconds + 30, nonce=nonce,
                                             epoch=station.epoch, station_t0_ns=station.t0_ns, rate=args.flood_rate),
                                   cwd=REPO, stdout=subprocess.PIPE, text=True)
        assert flooder.stdout is not None
        if not flooder.stdout.readline().startswith("READY"):
            raise SystemExit("the flooder did not start")
        time.sleep(0.5)
    before, c0, seq0 = station.fresh_status(), cpu_seconds(bridge_pid), station.seq
    t0 = time.monotonic()
    time.sleep(args.seconds)
    seq1, wall, cpu = station.seq, time.monotonic() - t0, cpu_seconds(bridge_pid) - c0
    after = station.fresh_status()
    time.sleep(0.3)  # the last echoes
    with station.lock:
        applied = [v for k, v in station.latencies_us.items() if seq0 < k <= seq1]
    lat = quantiles(applied, suffix="_us")
    flood_stats: dict = {}
    if flooder is not None:
        flooder.terminate()
        out, _ = flooder.communicate(timeout=30)
        flood_stats = next((json.loads(x.split(" ", 1)[1]) for x in out.splitlines() if x.startswith("FLOOD")), {})
        time.sleep(0.5)
    rejected = {r.name.lower(): after.rejected_by(r) - before.rejected_by(r) for r in RejectReason
                if after.rejected_by(r) != before.rejected_by(r)}
    return {"flood": kind, "seconds": round(wall, 2), "commands_sent": seq1 - seq0, "applied": len(applied),
            "accepted_by_status": after.accepted - before.accepted,
            "put_to_written": lat, "timeout_trips": after.trips[0] - before.trips[0],
            "trips": [a - b for a, b in zip(after.trips, before.trips)], "rejected": rejected,
            "bridge_received": after.received - before.received, "bridge_cpu_pct": round(100 * cpu / wall, 1),
            "bridge_cpu_us_per_sample": round(1e6 * cpu / max(1, after.received - before.received), 1),
            "flood_sent": flood_stats.get("sent", 0),
            "flood_rate_hz": round(flood_stats.get("sent", 0) / max(flood_stats.get("seconds", 1.0), 1e-9))}


def run(args: argparse.Namespace) -> dict:
    from groundstation.config import SystemConfig
    from groundstation.emulator.gondola import Gondola
    from groundstation.security.pki import ephemeral_pki

    with ephemeral_pki(["01"]) as pki:
        link = build(LinkSettings, yaml.safe_load(pki.overlay.read_text())["link"])
        gondola = Gondola(SystemConfig(), realism="ideal", imu_reset_time_s=0.05).start()
        cmd = ["taskset", "-c", str(args.cpu)] if args.cpu >= 0 else []
        cmd += [sys.executable, "-m", "firmware_bridge.main", "--config", str(pki.overlay), "--listen", "tls/127.0.0.1:0",
                "--motor-port", gondola.motor_path, "--imu-port", gondola.imu_path, "--print-locators", "--stats-on-exit",
                "--set", "bridge.imu_reset_gpio=null", "--set", "bridge.realtime='off'", "--log-level", "ERROR"]
        bridge = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
        station = None
        try:
            assert bridge.stdout is not None
            line = bridge.stdout.readline()
            if not line.startswith("LOCATORS"):
                raise SystemExit("the bridge did not start")
            args.locators = json.loads(line.split(" ", 1)[1])
            bridge.stdout.readline()  # READY
            with cpu_limited(bridge.pid, args.cpu_share, args.period_ms) as how:
                station = Station(link, args.locators, args.rate)
                station.fresh_status()
                station.start()
                time.sleep(1.0)  # the epoch is taken, the IMU runs
                windows = [window(station, bridge.pid, kind, args, pki) for kind in WINDOWS]
                station.close()
                station = None
                bridge.terminate()
                bridge.communicate(timeout=30)
        finally:
            if station is not None:
                station.close()
            if bridge.poll() is None:
                bridge.kill()
                bridge.wait(10)
            gondola.close()
    return {"machine": machine(), "cpu_limit": how, "pinned_cpu": args.cpu, "rate_hz": args.rate,
            "load_average": os.getloadavg(), "windows": windows}


def report(result: dict) -> None:
    print(f"machine: {result['machine']}; bridge on CPU {result['pinned_cpu']}, {result['cpu_limit']}; "
          f"load average {result['load_average'][0]:.2f}")
    print(f"{'flood':<10} {'flood Hz':>9} {'sent':>6} {'applied':>8} {'(status)':>8} {'p50 us':>8} {'p99 us':>9} "
          f"{'timeouts':>9} {'bridge CPU':>11} {'us/sample':>10}  refused")
    for w in result["windows"]:
        lat = w["put_to_written"]
        print(f"{w['flood']:<10} {w['flood_rate_hz']:>9} {w['commands_sent']:>6} {w['applied']:>8} {w['accepted_by_status']:>8} "
              f"{lat.get('p50_us', float('nan')):8.0f} {lat.get('p99_us', float('nan')):9.0f} {w['timeout_trips']:>9} "
              f"{w['bridge_cpu_pct']:>10.1f}% {w['bridge_cpu_us_per_sample']:>10.1f}  {w['rejected']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode")
    f = sub.add_parser("flood", help="be the flooder (a copied station certificate, no secret)")
    f.add_argument("--connect", required=True)
    f.add_argument("--link", required=True)
    f.add_argument("--kind", choices=("junk", "lookalike"), default="junk")
    f.add_argument("--seconds", type=float, default=2.0)
    f.add_argument("--rate", type=float, default=0.0, help="samples per second (0: as fast as it can)")
    f.add_argument("--nonce", type=int, default=0)
    f.add_argument("--epoch", type=int, default=0)
    f.add_argument("--station-t0-ns", type=int, default=0)
    f.add_argument("--station-rate", type=float, default=100.0)
    ap.add_argument("--seconds", type=float, default=10.0, help="each window (default 10)")
    ap.add_argument("--rate", type=float, default=100.0, help="the station's command rate (default 100)")
    ap.add_argument("--flood-rate", type=float, default=0.0, help="the flooder's rate (0: as fast as it can)")
    ap.add_argument("--cpu", type=int, default=1, help="pin the bridge to this CPU (-1: no pinning)")
    ap.add_argument("--cpu-share", type=float, default=0.125, help="CFS quota, a fraction of that CPU (0: none)")
    ap.add_argument("--period-ms", type=float, default=8.0, help="CFS period (default 8 ms)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    if args.mode == "flood":
        return flood(args)
    result = run(args)
    report(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
