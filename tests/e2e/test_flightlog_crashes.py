"""What survives each kind of crash of the ground station: the ground station runs as a real process (`python -c`),
whose FlightLog spawns the real writer; it is killed, or it exits without closing the log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from contextlib import AbstractContextManager
from pathlib import Path

import pytest
from log_standin import killed_after as standin_killed_after
from log_standin import read_progress, start_standin
from log_waits import process_gone, ticks_in, wait_for

from groundstation.logs.reader import FlightLogReader, inspect_flight_log, read_metadata

# ------------------------------------------------------------------------------------------------ crashes
GROUND_STATION = """
import sys, time
from groundstation.logs.flightlog import FlightLog
log = FlightLog(sys.argv[1], {"flight": "crash test"}, flush_interval_s=0.05)
print("writer", log.writer_pid, flush=True)
k = 0
while k < int(sys.argv[2]):
    log.write("tick", time.monotonic(), {"k": k, "state": [0.5] * 12, "u": [0.01] * 4})
    if k % 25 == 0:
        print("k", k, flush=True)
    k += 1
    time.sleep(0.002)
"""


def start_ground_station(path: Path, ticks: int = 10**9) -> tuple[subprocess.Popen, int]:
    return start_standin(GROUND_STATION, str(path), str(ticks))


def killed_after(path: Path) -> AbstractContextManager[tuple[subprocess.Popen, int]]:
    """A stand-in ground station logging to `path` (and its writer's pid), SIGKILLed when the block ends."""
    return standin_killed_after(GROUND_STATION, str(path), str(10**9))


@pytest.mark.e2e
def test_sigkill_of_the_ground_station_still_finalises_the_log(tmp_path):
    path = tmp_path / "f.mcap"
    with killed_after(path) as (proc, writer_pid):
        reached = read_progress(proc, 150)
    wait_for(lambda: process_gone(writer_pid), 10.0, "the writer to finish after the ground station died")
    info = inspect_flight_log(path)
    assert info.finalised, info.problem
    assert info.end["reason"] == "ground station vanished (pipe EOF without close)"
    ks = ticks_in(path)
    assert ks == list(range(len(ks))) and ks[-1] >= reached  # everything that entered the pipe


@pytest.mark.e2e
def test_sigkill_of_both_processes_reads_back_up_to_the_last_flush(tmp_path):
    path = tmp_path / "f.mcap"
    with killed_after(path) as (proc, writer_pid):
        flushed = read_progress(proc, 150)
        time.sleep(0.3)  # > flush interval (0.05 s): tick `flushed` is in the file by now
        os.kill(writer_pid, signal.SIGKILL)
    wait_for(lambda: process_gone(writer_pid), 5.0, "the writer to die")
    reader = FlightLogReader(path)
    ks = [r.data["k"] for r in reader.records(("tick",))]
    assert not reader.finalised and reader.problem
    assert ks == list(range(len(ks))) and ks[-1] >= flushed
    assert read_metadata(path)["flight"] == "crash test"


@pytest.mark.e2e
def test_normal_exit_without_close_finalises_through_atexit(tmp_path):
    path = tmp_path / "f.mcap"
    proc, _ = start_ground_station(path, ticks=60)
    assert proc.wait(timeout=30) == 0
    info = inspect_flight_log(path)
    assert info.finalised and info.end["reason"] == "closed"
    assert ticks_in(path) == list(range(60))
