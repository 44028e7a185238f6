"""What survives each kind of crash when one writer process serves a fleet's logs (log.writer: shared): the ground
station runs as a real process (`python -c`) with three logs on one SharedWriter; it is killed, its writer is killed
or terminated, or it exits without closing. Then a real `fly --emulator --blimps 2`: its station killed, or its one
writer killed while the fleet flies on. The same for a per-log writer: tests/e2e/test_flightlog_crashes.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from contextlib import AbstractContextManager
from pathlib import Path

import pytest
from flight_harness import FlightRun, short_line, start_flight
from log_standin import killed_after as standin_killed_after
from log_standin import read_progress, start_standin
from log_waits import process_gone, ticks_in, wait_for

from groundstation.logs.reader import FlightLogReader, inspect_flight_log, read_metadata
from groundstation.records import SafetyState

BLIMPS = 3
pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

# argv: directory, ticks, close (1: close every log at the end and print each one's counters)
GROUND_STATION = """
import dataclasses, json, sys, time
from pathlib import Path
from groundstation.logs.flightlog import FlightLog
from groundstation.logs.shared_writer import SharedWriter
writer = SharedWriter.start()
logs = [FlightLog(Path(sys.argv[1]) / f"b{i}.mcap", {"flight": "crash test", "blimp": i}, flush_interval_s=0.05,
                  writer=writer) for i in range(3)]
print("writer", writer.pid, flush=True)
k = 0
while k < int(sys.argv[2]):
    for i, log in enumerate(logs):
        log.write("tick", time.monotonic(), {"k": k, "blimp": i, "state": [0.5] * 12, "u": [0.01] * 4})
    if k % 25 == 0:
        print("k", k, flush=True)
    k += 1
    time.sleep(0.002)
if sys.argv[3] == "1":
    closed = [log.close() for log in logs]
    print("closed", json.dumps([dataclasses.asdict(c.stats) for c in closed]), writer.close(), flush=True)
"""


def start_ground_station(directory: Path, ticks: int = 10**9, close: bool = False) -> tuple[subprocess.Popen, int]:
    return start_standin(GROUND_STATION, str(directory), str(ticks), "1" if close else "0")


def killed_after(directory: Path) -> AbstractContextManager[tuple[subprocess.Popen, int]]:
    """A stand-in station logging three blimps into `directory` (and its one writer's pid), SIGKILLed at the end."""
    return standin_killed_after(GROUND_STATION, str(directory), str(10**9), "0")


def paths(directory: Path) -> list[Path]:
    return [directory / f"b{i}.mcap" for i in range(BLIMPS)]


def test_sigkill_of_the_ground_station_finalises_every_log(tmp_path):
    with killed_after(tmp_path) as (proc, writer_pid):
        reached = read_progress(proc, 150)
    wait_for(lambda: process_gone(writer_pid), 10.0, "the writer to finish after the ground station died")
    for i, path in enumerate(paths(tmp_path)):
        info = inspect_flight_log(path)
        assert info.finalised, (path, info.problem)
        assert info.end["reason"] == "ground station vanished (pipe EOF without close)"
        ks = ticks_in(path)
        assert ks == list(range(len(ks))) and ks[-1] >= reached  # everything that entered its pipe
        assert read_metadata(path)["blimp"] == i


def test_sigkill_of_the_writer_leaves_every_log_readable_to_its_last_flush(tmp_path):
    """One writer's death is the whole fleet's: every log stops at its last flush, none is lost before it."""
    with killed_after(tmp_path) as (proc, writer_pid):
        flushed = read_progress(proc, 150)
        time.sleep(0.3)  # > flush interval (0.05 s): tick `flushed` is in every file by now
        os.kill(writer_pid, signal.SIGKILL)
        wait_for(lambda: process_gone(writer_pid), 5.0, "the writer to die")
        assert proc.poll() is None  # the station flies on: its writes fail and are counted, never raised
        read_progress(proc, flushed + 50)
    for i, path in enumerate(paths(tmp_path)):
        reader = FlightLogReader(path)
        ks = [r.data["k"] for r in reader.records(("tick",))]
        assert not reader.finalised and reader.problem
        assert ks == list(range(len(ks))) and ks[-1] >= flushed
        assert read_metadata(path)["blimp"] == i


def test_sigterm_of_the_writer_takes_what_is_in_the_pipes_and_finalises_every_log(tmp_path):
    proc, writer_pid = start_ground_station(tmp_path, ticks=400, close=True)
    try:
        reached = read_progress(proc, 100)
        os.kill(writer_pid, signal.SIGTERM)
        wait_for(lambda: process_gone(writer_pid), 5.0, "the writer to end on SIGTERM")
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0
    words = out.strip().splitlines()[-1].split(" ", 1)[1].rsplit(" ", 1)
    stats = json.loads(words[0])
    for path, s in zip(paths(tmp_path), stats):
        info = inspect_flight_log(path)
        assert info.finalised and info.end["reason"] == "writer terminated (SIGTERM)"
        ks = ticks_in(path)
        assert ks == list(range(len(ks))) and ks[-1] >= reached
        assert s["records_dropped"] > 0  # the writes after the writer's end fail with EPIPE: counted per log
        # Records that entered the pipe between the writer's last read and its exit are lost with the pipe (queued,
        # not written): a few ms of them at most (docs/flightlog.md, crash behaviour).
        assert 1 + len(ks) <= s["records_queued"] <= 1 + len(ks) + 20


def test_normal_exit_without_close_finalises_every_log_through_atexit(tmp_path):
    proc, writer_pid = start_ground_station(tmp_path, ticks=60)
    assert proc.wait(timeout=30) == 0
    assert process_gone(writer_pid)
    for path in paths(tmp_path):
        info = inspect_flight_log(path)
        assert info.finalised and info.end["reason"] == "closed"
        assert ticks_in(path) == list(range(60))


# ------------------------------------------------------------------------------------------------ a real fleet flight
LINE = short_line()


def test_a_fleet_flight_killed_leaves_every_log_finalised_by_its_one_writer(tmp_path):
    """`fly --emulator --blimps 2`: the station's two logs share one writer; SIGKILL the station mid-flight."""
    run = start_flight(tmp_path, "--blimps", "2", "--trajectory", "line", "--speed", "4", overlay=LINE)
    try:
        second = FlightRun(run.proc, tmp_path, run.log.with_name(f"{run.log.stem}-02.mcap"), run.info_path)
        second.wait_state(SafetyState.FLYING, timeout_s=90)
        info = run.run_info()
        assert len(info.log_writers) == 1 and len(info.logs) == 2
        os.kill(run.proc.pid, signal.SIGKILL)
        run.finish(30)
        wait_for(lambda: process_gone(info.log_writers[0]), 10.0, "the writer to finish after the station died")
    finally:
        run.kill_leftovers()
    for path in info.logs.values():
        log = inspect_flight_log(path)
        assert log.finalised, (path, log.problem)
        assert log.end["reason"] == "ground station vanished (pipe EOF without close)"
        assert log.channels.get("tick", 0) > 100 and log.channels.get("mocap", 0) > 100


def test_a_fleet_flight_whose_writer_is_killed_flies_on_and_every_log_reads_to_its_last_flush(tmp_path):
    run = start_flight(tmp_path, "--blimps", "2", "--trajectory", "line", "--speed", "4", "--json", overlay=LINE)
    try:
        second = FlightRun(run.proc, tmp_path, run.log.with_name(f"{run.log.stem}-02.mcap"), run.info_path)
        second.wait_state(SafetyState.FLYING, timeout_s=90)
        info = run.run_info()
        time.sleep(0.5)
        os.kill(info.log_writers[0], signal.SIGKILL)
        run.finish(180)
    finally:
        run.kill_leftovers()
    assert run.returncode == 0, run.stdout[-3000:]  # the flight does not depend on its log: both blimps landed
    for path in info.logs.values():
        reader = FlightLogReader(path)
        ks = [r.data["k"] for r in reader.records(("tick",))]
        assert not reader.finalised and reader.problem
        assert len(ks) > 100 and ks == list(range(ks[0], ks[0] + len(ks)))  # every tick up to the last flush
