#!/usr/bin/env python3
"""Benchmark: `fly --emulator` over the emulated Wi-Fi (`emulator.link.impairment`, docs/link.md), one flight per
impairment, the same flight each time (the line, its settle stretched to --seconds), and the table of what the
bridge got: camera exposure -> motor packet written p50 / p99 / max (every armed command the bridge applied, joined
to its tick), armed commands applied / sent, the longest gap between two applied commands, the commands the bridge
refused as late (`delayed`), the failsafe's timeout trips, and how the flight ended.

    python -m tools.bench_link                                   # the default matrix, one round
    python -m tools.bench_link --impairments "none;loss=5%;blackout-1s" --rounds 2 --seconds 30
    python -m tools.bench_link --impairments "loss=5%;loss=20%;blackout-200ms" --transports tls,quic   # interleaved
    python -m tools.bench_link --impairments "loss=5%" --qos "default;congestion_control=block;express=false"

--qos: ';'-separated variants of the command publisher's QoS (`link.command_qos.*`, comma-separated key=value, or
`default`), interleaved with the transports per impairment.

With --rounds > 1 the impairments are interleaved (round 1: all of them, then round 2), so that a busier stretch of
the shared machine does not fall on one impairment; the load average is printed with every row. Needs root and
nftables (as the impairment does).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from groundstation.analysis.report_link import link_report
from groundstation.logs.reader import read_records
from groundstation.records import BridgeStatusRecord, BridgeTimingRecord, LinkHealthRecord, SafetyState, TickRecord
from tools.bench_loop import ms_quantiles
from tools.benchlib import machine

MATRIX = ("none", "wifi-good", "loss=1%", "loss=5%", "loss=20%", "jitter=5ms", "delay=25ms,jitter=25ms", "wifi-busy",
          "wifi-bad", "burst=100ms/2s", "blackout-200ms", "blackout-1s")
DELAYED = 11  # RejectReason.DELAYED's index in the status's counters
FLYING = (SafetyState.ARMED, SafetyState.FLYING, SafetyState.LANDING)


def analyse(log: Path) -> dict:
    """The row's figures from one flight's log."""
    ticks: list[TickRecord] = []
    timing: list[BridgeTimingRecord] = []
    health: list[LinkHealthRecord] = []
    status: BridgeStatusRecord | None = None
    for _, rec in read_records(log, [TickRecord, BridgeTimingRecord, LinkHealthRecord, BridgeStatusRecord]):
        if isinstance(rec, TickRecord):
            ticks.append(rec)
        elif isinstance(rec, BridgeTimingRecord):
            timing.append(rec)
        elif isinstance(rec, LinkHealthRecord):
            health.append(rec)
        else:
            status = rec
    by_seq = {t.seq: t for t in ticks if t.safety in FLYING}
    e2e = [r.t_written - tick.mocap_exposure for r in timing
           if (tick := by_seq.get(r.seq)) is not None and tick.mocap_exposure is not None]
    link = link_report(ticks, timing, health, 0.0)  # one host: one clock
    return {"exposure_to_written": ms_quantiles(e2e), "link": None if link is None else link.__dict__,
            "delayed": status.rejected[DELAYED] if status is not None and len(status.rejected) > DELAYED else None,
            "timeouts": status.trips[0] if status is not None and status.trips else None}


def qos_sets(qos: str) -> list[str]:
    """`--set` arguments for one QoS variant ('default': none; else comma-separated key=value of link.command_qos)."""
    if qos == "default":
        return []
    return [a for term in qos.split(",") for a in ("--set", f"link.command_qos.{term.strip()}")]


def fly(impairment: str, seconds: float, log: Path, transport: str = "tls", qos: str = "default") -> dict:
    cmd = [sys.executable, "-m", "groundstation", "fly", "--emulator", "--dashboard", "off", "--skip-doctor", "--json",
           "--trajectory", "line", "--speed", "4", "--log", str(log), "--set", f"trajectories.line.settle_s={seconds}",
           "--set", "safety.missed_deadline_streak=30", "--set", f"emulator.link.transport={transport}",
           *qos_sets(qos)]
    if impairment != "none":
        cmd += ["--set", f"emulator.link.impairment={impairment}"]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)  # the exit status goes in the row
    manifests = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    blimp = json.loads(manifests[-1])["blimps"][0] if manifests else {}
    row = {"impairment": impairment, "transport": transport, "qos": qos, "exit": proc.returncode,
           "wall_s": time.monotonic() - t0,
           "load": os.getloadavg()[0], "ended": blimp.get("reason") or proc.stderr.strip()[-200:]}
    if log.exists():
        row.update(analyse(log))
    return row


def line(row: dict) -> str:
    e = row.get("exposure_to_written") or {}
    link = row.get("link") or {}

    def num(v, fmt: str = ".1f") -> str:
        return "-" if v is None else format(v, fmt)

    ratio = "-" if link.get("delivery_ratio") is None else f"{100 * link['delivery_ratio']:.1f} %"
    return (f"| {row['impairment']} | {row['transport']} | {row.get('qos', 'default')} | "
            f"{num(e.get('p50_ms'))} / {num(e.get('p99_ms'))} / {num(e.get('max_ms'))} | "
            f"{ratio} | {num(link.get('longest_gap_ms'), '.0f')} | {num(row.get('delayed'), 'd')} | "
            f"{num(row.get('timeouts'), 'd')} | {row['ended']} | {row['load']:.2f} |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--impairments", default=None,
                   help="';'-separated specs or profiles ('none': loopback); default: " + "; ".join(MATRIX))
    p.add_argument("--seconds", type=float, default=20.0, help="the line's settle: how long each flight holds")
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--transports", default="tls", help="comma-separated: tls (TLS over TCP), quic (TLS over UDP); "
                   "interleaved per impairment (delay and jitter: netem, else the link process's relay, TCP or datagram)")
    p.add_argument("--qos", default="default", help="';'-separated QoS variants of the command publisher "
                   "(link.command_qos.*: e.g. 'default;congestion_control=block;priority=data,express=false')")
    p.add_argument("--json", metavar="FILE", help="write every row here")
    args = p.parse_args()
    impairments = list(MATRIX) if args.impairments is None else args.impairments.split(";")
    transports = args.transports.split(",")
    print(f"{machine()}; each flight: the line at x4, {args.seconds:g} s of hold, 120 Hz camera, mutual TLS")
    print("| impairment | transport | command QoS | exposure -> written p50 / p99 / max (ms) | applied | longest gap (ms) "
          "| delayed | timeouts | ended | load |")
    print("|---|---|---|---|---:|---:|---:|---:|---|---:|")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-link-") as tmp:
        for r in range(args.rounds):
            for i, impairment in enumerate(impairments):
                for j, (transport, qos) in enumerate((t, q) for t in transports for q in args.qos.split(";")):
                    row = fly(impairment, args.seconds, Path(tmp) / f"r{r}-{i}-{j}.mcap", transport, qos)
                    rows.append(row)
                    print(line(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
