"""Several stations, one fleet, as real processes: a lab PKI for the fleet, one Zenoh router (mutual TLS), the lab
emulator (every blimp's physics, one Motive stream), a real `firmware-bridge` per blimp on its ptys, and one
`groundstation fly --fleet` per shard, each a client of the router; on 127.0.0.1, or with a NetLab (netlab.py)
the router in its namespace and each station and the bridges in their own.

Used by tests/e2e/test_fleet_shards.py (2 + 2) and tests/support/demo_shards.py (4 + 4, figures in docs/results.md).
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np
import yaml
from netlab import ROUTER_PORT, Child, NetLab, bridge_argv, router_argv

from groundstation.config import SystemConfig
from groundstation.logs.reader import read_records
from groundstation.records import BridgeStatusRecord, EventKind, EventRecord, MocapRecord, SafetyState, TickRecord
from groundstation.security.pki import LabPki

# The swap shortened as in test_fly_fleet.py (1 s hover, 20 s crossing, 5 s hover).
SWAP = {"hold_s": 1.0, "move_s": 20.0, "settle_s": 5.0}
ATTACH = re.compile(r"blimp (\S+): .* --motor-port (\S+) --imu-port (\S+)")
NATNET = re.compile(r"commands on [\d.]+:(\d+)")
ROUTER_PRIORITY = 45  # SCHED_FIFO: below the bridges (55 alone, 45 in a fleet) and station (50), above the emulator (40)
MACHINES = ["s1", "s2", "p"]  # with a NetLab: station a, station b, the bridges' Pis (the router's: emulator, router)


def shard_plan(count: int) -> dict[str, list[str]]:
    """Blimps 01..count in a grid, the first half flown by station a, the rest by b: a 2 x 2 grid's diagonal swap
    (01 <-> 04, 02 <-> 03) and a 4 x 2 grid's point reflection both cross from one shard to the other."""
    ids = [f"{i + 1:02d}" for i in range(count)]
    return {"a": ids[: count // 2], "b": ids[count // 2:]}


@dataclass
class ShardedLab:
    """`start()`, `wait_done()` / `kill_station()`, `close()` (every process, on every path)."""

    directory: Path
    shards: dict[str, list[str]]
    trajectory: str = "swap"
    extra: Sequence[str] = ()
    camera_hz: float = 60.0
    net: NetLab | None = None  # machines MACHINES made by the caller; None: everything on 127.0.0.1
    children: list[Child] = field(default_factory=list)
    stations: dict[str, Child] = field(default_factory=dict)

    @property
    def ids(self) -> list[str]:
        return [b for ids in self.shards.values() for b in ids]

    def _child(self, name: str, argv: list[str], machine: str | None = None) -> Child:
        prefix = self.net.prefix(machine) if self.net is not None and machine is not None else []
        c = Child(name, [*prefix, *argv], self.directory)
        self.children.append(c)
        return c

    def _configs(self) -> tuple[Path, Path]:
        pki = LabPki(self.directory / "pki")
        pki.init(self.ids, emulator=True)
        link = yaml.safe_load(pki.overlay.read_text())
        link["link"]["topology"] = "router"
        overlay = self.directory / "link.yaml"
        overlay.write_text(yaml.safe_dump(link))
        fleet = {
            "fleet": {"formation": "grid", "blimps": [{"id": b, "shard": s} for s, ids in self.shards.items() for b in ids]},
            "trajectories": {"swap": SWAP},
            # across namespaces Motive is the router machine's: every station reads it at the router's address
            "emulator": {"motive": {"transport": "unicast", "address": "0.0.0.0" if self.net else "127.0.0.1"}},
            "natnet": {"transport": "unicast"},
            "safety": {"missed_deadline_streak": 25},
            # 60 Hz camera: eight processes and a router share two cores with other work. A lighter blimp: the
            # emulator runs from before the stations start (own processes), and at the lab's 0.014 N a blimp sinks
            # ~1 m in the 3-4 s a loaded machine's station takes to arm (`fly --emulator` arms within ~1 s).
            "realism": {"mocap_rate_hz": self.camera_hz, "net_weight_n": 0.004},
        }
        path = self.directory / "fleet.yaml"
        path.write_text(yaml.safe_dump(fleet))
        return overlay, path

    def start(self) -> None:
        overlay, fleet = self._configs()
        listen = f"tls/0.0.0.0:{ROUTER_PORT}" if self.net else "tls/127.0.0.1:0"
        # In a lab the router has a machine of its own; here it shares two cores with SCHED_FIFO stations, bridges
        # and emulator, and at normal priority it was starved: commands held back past 0.1 s, bridges' status
        # missing for 0.5 s ("bridge lost"). So it runs real-time too, just below the stations.
        router = self._child("router", ["chrt", "-f", str(ROUTER_PRIORITY), *router_argv(overlay, listen, self.ids)], "r")
        local = json.loads(router.wait_for("LOCATORS", 30).split(" ", 1)[1])[0]
        router.wait_for("READY", 10)

        def endpoint(machine: str) -> str:
            return self.net.router_endpoint(machine) if self.net else local

        emulator = self._child("emulator", [sys.executable, "-m", "groundstation", "emulate", "lab", "--config",
                                            str(fleet), "--command-port", "0"], "r")
        port = int(NATNET.search(emulator.wait_for("lab emulator:", 60)).group(1))  # type: ignore[union-attr]
        for _ in self.ids:
            blimp, motor, imu = ATTACH.search(emulator.wait_for("  blimp", 10)).groups()  # type: ignore[union-attr]
            self._child(f"bridge-{blimp}", bridge_argv(overlay, blimp, endpoint("p"), motor, imu), "p")
        # The stations start at once: the blimps sink from the moment the emulator runs (net weight 0.014 N) and
        # each station waits for its bridges before arming anyway.
        for shard, machine in zip(self.shards, MACHINES):
            natnet = (["--set", f"natnet.server_address={self.net.router_address(machine)}",
                       "--set", f"natnet.local_address={self.net.address(machine)}"] if self.net else [])
            self.stations[shard] = self._child(f"station-{shard}", [
                sys.executable, "-m", "groundstation", "fly", "--config", str(overlay), "--config", str(fleet),
                "--set", f"fleet.shard={shard}", "--set", f"natnet.command_port={port}", *natnet,
                "--set", f"link.groundstation.connect=[{endpoint(machine)}]", "--set", "link.groundstation.listen=[]",
                "--trajectory", self.trajectory, "--dashboard", "off", "--skip-doctor", "--json",
                "--log", str(self.log_path(shard)), *self.extra], machine)

    def log_path(self, shard: str) -> Path:
        return self.directory / f"{shard}.mcap"

    def member_logs(self) -> dict[str, Path]:
        """Each blimp's log (a shard of one blimp writes <shard>.mcap, of several <shard>-<id>.mcap)."""
        out = {}
        for shard, ids in self.shards.items():
            base = self.log_path(shard)
            for b in ids:
                out[b] = base if len(ids) == 1 else base.with_name(f"{base.stem}-{b}{base.suffix}")
        return out

    def wait_transition(self, blimp: str, state: SafetyState, timeout_s: float) -> float:
        """Wait until blimp's (streamed) log shows a transition to `state`; that event's time (monotonic)."""
        log = self.member_logs()[blimp]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                for t, e in read_records(log, [EventRecord]):
                    if isinstance(e, EventRecord) and e.kind == EventKind.TRANSITION and e.state == state:
                        return t
            except Exception:
                pass  # not there yet, or the writer is mid-chunk: try again
            time.sleep(0.2)
        raise AssertionError(f"blimp {blimp}: no transition to {state} within {timeout_s} s")

    def wait_done(self, timeout_s: float) -> dict[str, dict]:
        """Each station's --json result (None where it printed none), once every station exited."""
        deadline = time.monotonic() + timeout_s
        results = {}
        for shard, c in self.stations.items():
            try:
                c.proc.wait(max(1.0, deadline - time.monotonic()))
            except Exception:
                c.kill()
            time.sleep(0.1)
            line = next((ln for ln in reversed(c.out.all) if ln.startswith("{")), None)
            results[shard] = json.loads(line) if line else {"returncode": c.proc.returncode, "tail": c.out.all[-20:]}
        return results

    def close(self) -> None:
        for c in reversed(self.children):
            c.stop(timeout=10)


def positions(log: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, NED positions (T, 3), airborne (T,)) of one blimp's log: its tracked mocap samples on the station's
    monotonic clock (every station of this lab runs on one machine: one clock), airborne where its newest tick's
    safety state was not disarmed."""
    t, p, air = [], [], []
    state = SafetyState.DISARMED
    for stamp, record in read_records(log, [TickRecord, MocapRecord]):
        if isinstance(record, TickRecord):
            state = record.safety
        elif isinstance(record, MocapRecord) and record.tracking_valid:
            t.append(stamp)
            p.append(record.position)
            air.append(state != SafetyState.DISARMED)
    return np.array(t), np.array(p, dtype=float).reshape(-1, 3), np.array(air, dtype=bool)


def events(log: Path, kind: EventKind) -> list[tuple[float, str]]:
    """(time, reason) of every event of `kind` in a blimp's log."""
    return [(t, e.reason) for t, e in read_records(log, [EventRecord]) if isinstance(e, EventRecord) and e.kind == kind]


def statuses_lost(log: Path) -> int:
    """How many of the bridge's statuses never reached the station: the gaps between the publish stamps of those
    that did, in status periods (the bridge publishes on a fixed grid of 1 / bridge.status_rate_hz)."""
    stamps = [r.t_pub_ns for _, r in read_records(log, [BridgeStatusRecord]) if isinstance(r, BridgeStatusRecord)]
    period_ns = 1e9 / SystemConfig().bridge.status_rate_hz  # the lab's bridges run the default
    return sum(max(0, round((b - a) / period_ns) - 1) for a, b in pairwise(stamps))


def min_distance(logs: dict[str, Path], max_gap_s: float = 0.1) -> tuple[float, tuple[str, str]]:
    """The closest two blimps came while both were airborne, from their logs (several stations'), each resampled
    onto the other's sample times within max_gap_s."""
    tracks = {b: positions(p) for b, p in logs.items()}
    best = (float("inf"), ("", ""))
    ids = sorted(tracks)
    for i, a in enumerate(ids):
        ta, pa, aa = tracks[a]
        for b in ids[i + 1:]:
            tb, pb, ab = tracks[b]
            if len(ta) < 2 or len(tb) < 2:
                continue
            k = np.clip(np.searchsorted(tb, ta), 1, len(tb) - 1)
            near = np.where(np.abs(tb[k] - ta) < np.abs(tb[k - 1] - ta), k, k - 1)
            ok = aa & ab[near] & (np.abs(tb[near] - ta) <= max_gap_s)
            if ok.any():
                d = np.linalg.norm(pa[ok] - pb[near[ok]], axis=1)
                if d.min() < best[0]:
                    best = (float(d.min()), (a, b))
    return best
