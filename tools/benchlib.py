"""What every bench script needs: the machine it ran on, a process's CPU seconds, the hypervisor's steal time,
quantiles of a sample, and the options and loop of a run that measures links side by side.

Standard library only, besides the CPU model the flight logs record too (groundstation/logs/numerics.py). Linux only:
CPU times come from /proc.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from groundstation.logs.numerics import cpu_model

TICKS_PER_S = os.sysconf("SC_CLK_TCK")
CPU_FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
LINK_KINDS = ("tls", "tcp")
T = TypeVar("T")


def machine() -> str:
    """One line for a bench's output: architecture, CPU count and model, kernel, Python."""
    return (f"{platform.machine()}, {os.cpu_count()} CPUs ({cpu_model()}), Linux {platform.release()}, "
            f"Python {platform.python_version()}")


def cpu_split(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of every thread of a live process; OSError once it is gone."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()  # the name may hold spaces and ')'
    return int(fields[11]) / TICKS_PER_S, int(fields[12]) / TICKS_PER_S


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of every thread of a live process; OSError once it is gone."""
    user, system = cpu_split(pid)
    return user + system


def machine_cpu_seconds() -> dict[str, float]:
    """Machine-wide CPU time by kind from /proc/stat (seconds since boot); {} where it cannot be read."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return {}
    return {name: int(value) / TICKS_PER_S for name, value in zip(CPU_FIELDS, fields[1:])}


def steal_seconds() -> float:
    """Machine-wide steal time (the hypervisor ran another guest on our CPUs), seconds since boot; 0 if unknown."""
    return machine_cpu_seconds().get("steal", 0.0)


class StealSampler(threading.Thread):
    """Machine-wide steal time every `period_s`, with the monotonic time of each sample (a daemon thread)."""

    def __init__(self, period_s: float = 0.1) -> None:
        super().__init__(daemon=True)
        self.period_s = period_s
        self.samples: list[tuple[float, float]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            jiffies = machine_cpu_seconds()
            if jiffies:
                self.samples.append((time.monotonic(), jiffies["steal"]))

    def steal_around(self, t: float, window_s: float) -> float:
        """Steal seconds between the last sample `window_s` before `t` and the first `window_s` after it."""
        before = [s for tt, s in self.samples if tt <= t - window_s]
        after = [s for tt, s in self.samples if tt >= t + window_s]
        if not before or not after:
            return 0.0
        return after[0] - before[-1]


def quantiles(values: Iterable[float], *, scale: float = 1.0, suffix: str = "",
              levels: tuple[float, ...] = (50, 90, 99, 99.9)) -> dict[str, float | int]:
    """{"n", "p50<suffix>", ..., "max<suffix>"} of the finite values times `scale`, by nearest rank.

    Nearest rank (the smallest value with at least p % of the sample at or below it) is always a measured value,
    never an interpolation between two; with n < 100 the p99 is the maximum, as it should be read."""
    v = sorted(x * scale for x in values if math.isfinite(x))
    if not v:
        return {"n": 0}
    out: dict[str, float | int] = {"n": len(v)}
    for p in levels:
        rank = max(1, math.ceil(p / 100 * len(v)))
        out[f"p{p:g}{suffix}"] = v[min(len(v), rank) - 1]
    out[f"max{suffix}"] = v[-1]
    return out


def add_command_options(ap: argparse.ArgumentParser, seconds_help: str, rate_help: str) -> None:
    """--seconds and --rate of a stream of commands, and --json FILE for the results."""
    ap.add_argument("--seconds", type=float, default=20.0, help=seconds_help)
    ap.add_argument("--rate", type=float, default=100.0, help=rate_help)
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")


def add_link_options(ap: argparse.ArgumentParser) -> None:
    """--links (the link kinds to measure) and --rounds of them, interleaved: compared side by side in one run."""
    ap.add_argument("--links", default="tls", help="tls, tcp or tcp,tls (default tls)")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of --links, interleaved (default 1)")


def link_kinds(args: argparse.Namespace) -> list[str]:
    """The link kinds --links names, in its order (exits on a word that is not one)."""
    kinds = [k.strip() for k in args.links.split(",") if k.strip()]
    if not kinds or any(k not in LINK_KINDS for k in kinds):
        raise SystemExit("--links: tls, tcp or both, comma-separated")
    return kinds


def over_links(args: argparse.Namespace, run: Callable[[int, str], T]) -> list[T]:
    """`run(round, kind)` for every round and, within it, every kind of --links in turn."""
    results = []
    for r in range(args.rounds):
        for kind in link_kinds(args):
            print(f"--- round {r + 1}/{args.rounds}, link {kind}", flush=True)
            results.append(run(r, kind))
    return results


def write_results(path: str | None, results: list[Any]) -> None:
    """The results as JSON in `path` (if given): one run's dict alone, several as a list."""
    if path:
        Path(path).write_text(json.dumps(results if len(results) > 1 else results[0], indent=2) + "\n")


def print_side_by_side(results: list[dict[str, Any]], rounds: int, title: str, header: str,
                       cells: Callable[[dict[str, Any]], str]) -> None:
    """With more than one run of `over_links`: a table of them, one row each (its link and round, then `cells(run)`
    under `header`), so the kinds of one round stand next to each other."""
    if len(results) < 2:
        return
    per_round = len(results) // rounds
    print(f"\nside by side ({title})")
    print(f"{'link':<5} {'round':>5} {header}")
    for i, res in enumerate(results):
        print(f"{res['link']:<5} {i // per_round + 1:>5} {cells(res)}")


def open_epoch(put_disarmed: Callable[[int], None], rate_hz: float, seconds: float = 0.15) -> int:
    """Disarmed commands first, for `seconds` at `rate_hz`, as the station sends them before it arms: a bridge flies an
    epoch's armed commands only `bridge.epoch_hold_s` (0.1 s) after the epoch's first command. `put_disarmed(seq)`
    puts one; returns the last sequence number used."""
    seq, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        seq += 1
        put_disarmed(seq)
        time.sleep(1.0 / rate_hz)
    return seq

