"""Running `groundstation fly --emulator` as a real process from tests, and reading what it left behind."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from groundstation.logs.reader import read_flight_log


@dataclass
class FlightRun:
    proc: subprocess.Popen
    directory: Path
    log: Path
    info_path: Path
    stdout: str = ""
    returncode: int | None = None
    _info: dict = field(default_factory=dict)

    @property
    def info(self) -> dict:
        if not self._info and self.info_path.exists():
            text = self.info_path.read_text()
            if text:
                self._info = json.loads(text)
        return self._info

    def records(self, channel: str | None = None) -> list:
        return [r for r in read_flight_log(self.log) if channel is None or r.channel == channel]

    def events(self) -> list[dict]:
        return [dict(r.data, t=r.t) for r in self.records("event")]

    def wait_state(self, state: str, timeout_s: float = 30.0) -> float:
        """Wait until the (streamed) log shows a transition to `state`; returns that event's time."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"fly exited ({self.proc.returncode}) before reaching {state}: {self.finish()[-2000:]}")
            if self.log.exists():
                try:
                    for e in self.events():
                        if e.get("kind") == "transition" and e["state"] == state:
                            return e["t"]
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

    def kill_leftovers(self) -> None:
        for pid in (self.info.get("children") or {}).values():
            if pid:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


# The shared CI VM pauses as a whole now and then: pauses of 40-140 ms were measured in emulator flights (hypervisor
# steal; the emulator's NatNet stream stops for the same interval as the loop). The default abort streak (10 releases,
# 100 ms at 100 Hz) would abort a test flight on one of them, so test flights abort at 30 (300 ms); the streak abort
# itself is tested in test_safety.py, and the e2e tests still bound the misses.
TEST_DEADLINE_STREAK = 30
TEST_OPTIONS = ("--set", f"safety.missed_deadline_streak={TEST_DEADLINE_STREAK}")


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
