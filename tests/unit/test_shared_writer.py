"""One writer process for many flight logs (groundstation/logs/shared_writer.py): each log its own file, records and
counters; logs opened and closed one by one; the writer's signals and death seen by every log. What survives a crash
of the ground station's process with a shared writer: tests/e2e/test_shared_writer_crashes.py.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import pytest
from log_waits import process_gone, ticks_in, wait_for

from groundstation.config import LogSettings
from groundstation.logs.flightlog import FlightLog
from groundstation.logs.reader import FlightLogReader, inspect_flight_log, read_metadata
from groundstation.logs.shared_writer import SharedWriter


def tick(k: int, blimp: int) -> dict:
    return {"k": k, "blimp": blimp, "state": [0.1 * blimp] * 12, "u": [0.01 * k] * 4}


@pytest.fixture
def writer() -> Iterator[SharedWriter]:
    w = SharedWriter.start()
    try:
        yield w
    finally:
        if w.alive:
            os.kill(w.pid, signal.SIGCONT)
        w.close(10.0)


def test_every_log_keeps_its_own_records_in_order_from_one_process(tmp_path, writer):
    logs = [FlightLog(tmp_path / f"b{i}.mcap", {"blimp": i}, flush_interval_s=0.05, writer=writer) for i in range(4)]
    assert {log.writer_pid for log in logs} == {writer.pid} and writer.logs_attached == 4

    def fly(i: int) -> None:  # the logs are written concurrently, as a fleet's are
        for k in range(400):
            logs[i].write("tick", time.monotonic(), tick(k, i))

    threads = [threading.Thread(target=fly, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    closed = [log.close() for log in logs]
    assert writer.close() == 0
    for i, c in enumerate(closed):
        path = tmp_path / f"b{i}.mcap"
        assert c.stats.records_dropped == 0 and c.writer["reason"] == "closed"
        assert c.writer["ground_station"]["records_queued"] == 401  # its own counters, not the fleet's
        assert read_metadata(path)["blimp"] == i
        reader = FlightLogReader(path)
        records = list(reader.records(("tick",)))
        assert [r.data["k"] for r in records] == list(range(400)) and {r.data["blimp"] for r in records} == {i}
        assert reader.finalised


def test_a_log_closed_early_is_finalised_while_the_writer_serves_the_others(tmp_path, writer):
    first = FlightLog(tmp_path / "first.mcap", {"m": 1}, writer=writer)
    second = FlightLog(tmp_path / "second.mcap", {"m": 2}, writer=writer)
    for k in range(50):
        first.write("tick", time.monotonic(), tick(k, 1))
        second.write("tick", time.monotonic(), tick(k, 2))
    closed = first.close()
    assert closed.writer["reason"] == "closed" and inspect_flight_log(tmp_path / "first.mcap").finalised
    assert closed.writer_exitcode is None and writer.alive  # the fleet's writer goes on
    third = FlightLog(tmp_path / "third.mcap", {"m": 3}, writer=writer)  # and takes a log opened later
    for k in range(50, 100):
        second.write("tick", time.monotonic(), tick(k, 2))
        third.write("tick", time.monotonic(), tick(k, 3))
    second.close()
    third.close()
    assert writer.close() == 0
    assert ticks_in(tmp_path / "first.mcap") == list(range(50))
    assert ticks_in(tmp_path / "second.mcap") == list(range(100))
    assert ticks_in(tmp_path / "third.mcap") == list(range(50, 100))


def test_records_of_every_log_reach_its_file_within_the_flush_interval(tmp_path, writer):
    paths = [tmp_path / f"b{i}.mcap" for i in range(3)]
    logs = [FlightLog(p, {"m": 1}, flush_interval_s=0.1, writer=writer) for p in paths]
    try:
        for k in range(3):
            written = time.monotonic()
            for i, log in enumerate(logs):
                log.write("tick", written, tick(k, i))
            for p in paths:
                wait_for(lambda p=p, k=k: k in ticks_in(p), 2.0, f"tick {k} in {p.name}")
            assert time.monotonic() - written < 0.5  # 0.1 s interval, three files, scheduling slack
    finally:
        for log in logs:
            log.close()


def test_the_backlog_bound_and_drop_counters_are_per_log(tmp_path, writer):
    busy = FlightLog(tmp_path / "busy.mcap", {"m": 1}, pipe_buffer_bytes=4096, max_backlog_bytes=20_000, writer=writer)
    quiet = FlightLog(tmp_path / "quiet.mcap", {"m": 2}, pipe_buffer_bytes=4096, writer=writer)
    os.kill(writer.pid, signal.SIGSTOP)  # a writer that cannot keep up, deterministically
    try:
        accepted = [k for k in range(300) if busy.write("tick", time.monotonic(), tick(k, 1))]
        assert all(quiet.write("tick", time.monotonic(), tick(k, 2)) for k in range(20))
    finally:
        os.kill(writer.pid, signal.SIGCONT)
    assert busy.stats.records_dropped == 300 - len(accepted) > 0
    assert quiet.stats.records_dropped == 0
    busy.close()
    quiet.close()
    assert ticks_in(tmp_path / "busy.mcap") == accepted and ticks_in(tmp_path / "quiet.mcap") == list(range(20))


def test_sigterm_of_the_shared_writer_finalises_every_log(tmp_path, writer):
    logs = [FlightLog(tmp_path / f"b{i}.mcap", {"m": i}, writer=writer) for i in range(3)]
    for k in range(60):
        for i, log in enumerate(logs):
            log.write("tick", time.monotonic(), tick(k, i))
    os.kill(writer.pid, signal.SIGINT)  # Ctrl-C reaches the writer too: ignored
    time.sleep(0.2)
    assert writer.alive
    os.kill(writer.pid, signal.SIGTERM)
    wait_for(lambda: not writer.alive, 5.0, "the writer to end on SIGTERM")
    for i, log in enumerate(logs):
        wait_for(lambda log=log, i=i: not log.write("tick", time.monotonic(), tick(-1, i)), 2.0, "writes to fail")
        closed = log.close()
        assert closed.stats.records_dropped >= 1  # each log counts its own losses
        info = inspect_flight_log(tmp_path / f"b{i}.mcap")
        assert info.finalised and info.end["reason"] == "writer terminated (SIGTERM)"
        assert ticks_in(tmp_path / f"b{i}.mcap") == list(range(60))


def test_a_killed_shared_writer_leaves_every_log_readable_to_its_last_flush(tmp_path, writer):
    logs = [FlightLog(tmp_path / f"b{i}.mcap", {"m": i}, flush_interval_s=0.05, writer=writer) for i in range(3)]
    for k in range(100):
        for i, log in enumerate(logs):
            log.write("tick", time.monotonic(), tick(k, i))
    time.sleep(0.3)  # > flush interval: every tick so far is in every file
    os.kill(writer.pid, signal.SIGKILL)
    wait_for(lambda: process_gone(writer.pid), 5.0, "the writer to die")
    for i, log in enumerate(logs):
        wait_for(lambda log=log, i=i: not log.write("tick", time.monotonic(), tick(-1, i)), 2.0, "writes to fail")
        closed = log.close(timeout_s=2.0)
        assert closed.writer == {} and closed.stats.records_dropped >= 1
        reader = FlightLogReader(tmp_path / f"b{i}.mcap")
        assert [r.data["k"] for r in reader.records(("tick",))] == list(range(100))
        assert not reader.finalised and reader.problem


def test_a_log_on_a_closed_writer_fails_before_the_flight(tmp_path):
    from groundstation.logs.format import FlightLogError

    w = SharedWriter.start()
    assert w.close() == 0
    with pytest.raises(FlightLogError, match="cannot take it"):
        FlightLog(tmp_path / "late.mcap", {"m": 1}, writer=w)
    assert not (tmp_path / "late.mcap").exists()


def test_a_log_the_writer_cannot_open_fails_alone(tmp_path, writer):
    from groundstation.logs.format import FlightLogError

    good = FlightLog(tmp_path / "good.mcap", {"m": 1}, writer=writer)
    with pytest.raises(FlightLogError, match="failed to open it: ValueError: compression"):
        FlightLog(tmp_path / "bad.mcap", {"m": 2}, compression="bogus", writer=writer)
    assert not (tmp_path / "bad.mcap").exists() and writer.alive
    good.write("tick", time.monotonic(), tick(0, 1))
    assert good.close().writer["reason"] == "closed" and ticks_in(tmp_path / "good.mcap") == [0]


def test_a_fleet_shares_its_writer_and_one_blimp_has_its_own():
    assert LogSettings().writer == "shared"
    assert not LogSettings().shares_writer(1) and LogSettings().shares_writer(2)
    assert not LogSettings(writer="per-log").shares_writer(16)
