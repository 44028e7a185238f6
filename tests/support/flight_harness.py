"""Running `groundstation fly --emulator` as a real process from tests, and reading what it left behind, typed:
records of the log, the run info, the fleet manifest (tests compare enums and fields, not dict strings)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import yaml

from groundstation.logs.reader import read_flight_metadata, read_records
from groundstation.realtime.loop import DeadlineSummary
from groundstation.records import (
    DeadlineRecord,
    EventKind,
    EventRecord,
    FleetManifest,
    FlightMetadata,
    LogRecordBase,
    SafetyState,
    TickRecord,
)

R = TypeVar("R", bound=LogRecordBase)


@dataclass(frozen=True)
class RunInfo:
    """What `fly --run-info` wrote: the station's pid, its children's pids by name, its endpoints and logs."""

    pid: int
    children: dict[str, int | None]
    endpoints: list[str]
    log: Path
    logs: dict[str, Path]
    link_security: str
    pki: Path | None
    log_writers: tuple[int, ...] = ()  # the pids of the log writer processes (one for a fleet: log.writer shared)

    @classmethod
    def from_json(cls, text: str) -> RunInfo:
        d = json.loads(text)
        return cls(d["pid"], dict(d["children"]), list(d["endpoints"]), Path(d["log"]),
                   {i: Path(p) for i, p in d["logs"].items()}, d["link_security"], Path(d["pki"]) if d["pki"] else None,
                   tuple(d.get("log_writers", ())))


@dataclass(frozen=True)
class TimedEvent:
    """An event record of the log and its record time."""

    t: float
    event: EventRecord

    @property
    def kind(self) -> str | None:
        return self.event.kind

    @property
    def state(self) -> SafetyState | None:
        return self.event.state

    @property
    def reason(self) -> str:
        return self.event.reason

    @property
    def is_transition(self) -> bool:
        return self.event.kind == EventKind.TRANSITION


def fans_off_after(motor_csv: Path, blimp: str, t0: float) -> list[float]:
    """When blimp's board was told fans off after t0 (the emulator's record of every motor packet, one CSV)."""
    with open(motor_csv) as f:
        return [float(r["t"]) for r in csv.DictReader(f) if r["blimp"] == blimp and r["fans_off"] == "1"
                and float(r["t"]) > t0]


def log_events(log: Path) -> list[TimedEvent]:
    """Every event record of a flight log, with its time."""
    return [TimedEvent(t, r) for t, r in read_records(log, [EventRecord]) if isinstance(r, EventRecord)]


@dataclass
class FlightRun:
    proc: subprocess.Popen
    directory: Path
    log: Path
    info_path: Path
    stdout: str = ""
    returncode: int | None = None
    _info: RunInfo | None = None

    @property
    def info(self) -> RunInfo | None:
        """The run info, once fly wrote it (None before)."""
        if self._info is None and self.info_path.exists():
            text = self.info_path.read_text()
            if text:
                self._info = RunInfo.from_json(text)
        return self._info

    def run_info(self) -> RunInfo:
        info = self.info
        assert info is not None, f"fly wrote no run info to {self.info_path}"
        return info

    def records(self, kind: type[R], log: Path | None = None) -> list[R]:
        """Every record of `kind` in the log (or in `log`, a fleet member's), typed."""
        return [r for _, r in read_records(log or self.log, [kind]) if isinstance(r, kind)]

    def ticks(self, log: Path | None = None) -> list[TickRecord]:
        return self.records(TickRecord, log)

    def events(self, log: Path | None = None) -> list[TimedEvent]:
        return log_events(log or self.log)

    def transitions(self, log: Path | None = None) -> list[TimedEvent]:
        return [e for e in self.events(log) if e.is_transition]

    def deadline(self, log: Path | None = None) -> DeadlineRecord:
        records = self.records(DeadlineRecord, log)
        assert records, "no deadline record"
        return records[0]

    def deadline_summary(self, log: Path | None = None) -> DeadlineSummary:
        return DeadlineSummary.from_dict(self.deadline(log).summary)

    def metadata(self, log: Path | None = None) -> FlightMetadata:
        return read_flight_metadata(log or self.log)

    def manifest(self) -> FleetManifest:
        """A fleet's `<stem>.fleet.json`."""
        return FleetManifest.from_json(self.log.with_suffix(".fleet.json").read_text())

    def printed_manifest(self) -> FleetManifest:
        """The manifest `fly --json` printed last."""
        lines = [line for line in self.stdout.splitlines() if line.startswith("{")]
        assert lines, self.stdout[-3000:]
        return FleetManifest.from_json(lines[-1])

    def wait_state(self, state: SafetyState, timeout_s: float = 30.0) -> float:
        """Wait until the (streamed) log shows a transition to `state`; returns that event's time."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"fly exited ({self.proc.returncode}) before reaching {state}: {self.finish()[-2000:]}")
            if self.log.exists():
                try:
                    for e in self.transitions():
                        if e.state == state:
                            return e.t
                except Exception:
                    pass  # the writer is mid-chunk: try again
            time.sleep(0.1)
        raise AssertionError(f"no transition to {state} within {timeout_s} s")

    def finish(self, timeout_s: float = 90.0) -> str:
        if self.returncode is None:
            try:
                out, _ = self.proc.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, _ = self.proc.communicate()
            self.stdout = out or ""
            self.returncode = self.proc.returncode
        return self.stdout

    def motor_packets(self) -> list[tuple[float, bool]]:
        path = self.directory / f"{self.log.stem}.motor.csv"
        with open(path) as f:
            return [(float(r["t"]), r["fans_off"] == "1") for r in csv.DictReader(f)]

    def fans_off_after(self, t0: float) -> list[float]:
        """When the board was told fans off after t0 (every blimp's packets: one blimp's flight)."""
        return [t for t, off in self.motor_packets() if off and t > t0]

    def kill_leftovers(self) -> None:
        info = self.info
        for pid in (info.children if info is not None else {}).values():
            if pid:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


# The shared CI VM pauses as a whole now and then: pauses of 40-140 ms were measured in emulator flights (hypervisor
# steal; the emulator's NatNet stream stops for the same interval as the loop). The default abort streak (10 releases,
# 100 ms at 100 Hz) would abort a test flight on one of them (without the runtime assurance; with it, the default, a
# streak hands over to the backup and only rta.abort_streak, 50, aborts), so test flights use 30 (300 ms); the streak
# abort itself is tested in test_safety.py and test_pilot.py, and the e2e tests still bound the misses.
TEST_DEADLINE_STREAK = 30
TEST_OPTIONS = ("--set", f"safety.missed_deadline_streak={TEST_DEADLINE_STREAK}")


def short_line(settle_s: float = 2.0) -> dict:
    """The overlay of the line a flight flies (`--trajectory line --speed 4`) where the path is not what it tests: its
    first metre (`duration_s` 20 at speed 1: 5 s at x4, away from the room's x_max wall) and a settle of
    `settle_s`. The whole line (2 m, 10 s at x4) is test_fly_e2e's; each flight that flies this one ends 5 s sooner."""
    return {"trajectories": {"line": {"duration_s": 20.0, "settle_s": settle_s}}}


def start_flight(directory: Path, *args: str, overlay: dict | None = None, name: str = "flight") -> FlightRun:
    """Start `groundstation fly --emulator` with a config overlay (merged over the defaults)."""
    directory.mkdir(parents=True, exist_ok=True)
    log = directory / f"{name}.mcap"
    info = directory / f"{name}.run.json"
    cmd = [sys.executable, "-m", "groundstation", "fly", "--emulator", "--dashboard", "off", "--log", str(log),
           "--run-info", str(info), *TEST_OPTIONS, *args]
    if overlay:
        path = directory / f"{name}.overlay.yaml"
        path.write_text(yaml.safe_dump(overlay))
        cmd += ["--config", str(path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return FlightRun(proc, directory, log, info)


def fly(directory: Path, *args: str, overlay: dict | None = None, name: str = "flight", timeout_s: float = 120.0) -> FlightRun:
    """Fly to the end and return the finished run."""
    run = start_flight(directory, *args, overlay=overlay, name=name)
    try:
        run.finish(timeout_s)
    finally:
        run.kill_leftovers()
    return run
