"""Flight log: round trip, flush cadence, never blocking the loop, the writer's signals, the reader on cut and damaged
files. What survives a crash of the ground station's process: tests/e2e/test_flightlog_crashes.py.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from log_waits import ticks_in, wait_for

from groundstation.logs.flightlog import FlightLog, flight_metadata, new_log_path
from groundstation.logs.format import END_CHANNEL, FlightLogError
from groundstation.logs.reader import FlightLogReader, inspect_flight_log, read_flight_log, read_metadata

REPO = Path(__file__).resolve().parents[2]


def tick(k: int) -> dict:
    """A "tick" record as the flight writes it (about 60 floats)."""
    s = [math.sin(0.01 * k + i) for i in range(12)]
    return {
        "k": k, "t_release": 1.0 + k, "t_start": 1.0 + k, "t_publish": 1.001 + k, "t_flight": 0.01 * k,
        "state": s, "u": s[:4], "u_nominal": s[4:8], "ref": s[8:12], "ref_dot": s[:4], "ref_ddot": s[4:8],
        "error": s[8:12], "compute_s": 0.0012, "cbf_status": "optimal", "cbf_active": ["roll"],
        "safety": "armed", "controller": "fbl-cbf", "dt": 0.01,
    }


# ------------------------------------------------------------------------------------------------ in process
def test_round_trip_keeps_every_record_its_time_and_values(tmp_path):
    path = tmp_path / "f.mcap"
    meta = flight_metadata({"loop": {"rate_hz": 100.0}}, controller="fbl", trajectory="line", rate_hz=100.0, source="rt")
    sent = []
    with FlightLog(path, meta, flush_interval_s=0.05) as log:
        for k in range(300):
            t = time.monotonic()
            log.write("tick", t, tick(k))
            sent.append(("tick", t, tick(k)))
            if k % 10 == 0:
                mocap = {"position": np.array([k, 2.0, -1.0]), "quality": np.float32(0.5), "nan": float("nan")}
                log.write("mocap", t, mocap)
                sent.append(("mocap", t, {"position": [float(k), 2.0, -1.0], "quality": 0.5, "nan": float("nan")}))
        log.write("event", time.monotonic(), {"state": "disarmed", "reason": "trajectory finished"})
    closed = log.close()  # a second close is harmless and returns the same report
    assert closed.writer_exitcode == 0 and closed.stats.records_dropped == 0

    records = list(read_flight_log(path))
    assert records[0].channel == "metadata" and records[0].data["source"] == "rt"
    assert records[-1].channel == END_CHANNEL and records[-1].data["reason"] == "closed"
    body = [r for r in records if r.channel in ("tick", "mocap")]
    assert len(body) == len(sent)
    for got, (channel, t, data) in zip(body, sent):
        assert got.channel == channel and got.t == t  # the float time survives exactly
        for key, value in data.items():
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(got.data[key])
            else:
                assert got.data[key] == value, key
    assert read_metadata(path)["controller"] == "fbl"
    assert read_metadata(path)["versions"]["groundstation"]

    info = inspect_flight_log(path)
    assert info.finalised and info.problem is None
    assert info.channels == {"metadata": 1, "tick": 300, "mocap": 30, "event": 1, END_CHANNEL: 1}
    assert info.end["ground_station"]["records_queued"] == 1 + 300 + 30 + 1
    from mcap.reader import make_reader

    with open(path, "rb") as f:  # a finalised file has the summary other MCAP tools look for
        summary = make_reader(f).get_summary()
    by_topic = {c.topic: summary.statistics.channel_message_counts[i] for i, c in summary.channels.items()}
    assert by_topic == info.channels
    assert 0 < info.duration_s < 60


def test_records_reach_the_file_within_the_flush_interval_while_the_flight_runs(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightLog(path, {"m": 1}, flush_interval_s=0.1) as log:
        wait_for(lambda: path.stat().st_size > 0, 5.0, "the header")
        for k in range(3):
            written = time.monotonic()
            log.write("tick", written, tick(k))
            wait_for(lambda k=k: k in ticks_in(path), 2.0, f"tick {k} in the file")
            latency = time.monotonic() - written
            # 0.1 s interval plus scheduling slack; without periodic flushes nothing appears before close().
            assert latency < 0.35, f"tick {k} took {latency:.3f} s to reach the file"
        reader = FlightLogReader(path)
        list(reader.records())
        assert not reader.finalised  # still being written: read back up to the last flush


def test_write_costs_microseconds(tmp_path):
    with FlightLog(tmp_path / "f.mcap", {"m": 1}) as log:
        records = [tick(k) for k in range(2000)]
        costs = []
        for k, data in enumerate(records):
            start = time.perf_counter()
            log.write("tick", time.monotonic(), data)
            costs.append(time.perf_counter() - start)
            if k % 20 == 0:
                time.sleep(0.001)  # at a flight's pace the writer keeps up and the pipe never fills
    median_us = float(np.median(costs)) * 1e6
    assert median_us < 50.0, f"median write() cost {median_us:.1f} us"
    assert log.stats.records_dropped == 0 and log.stats.backlog_episodes == 0


def test_a_full_pipe_never_blocks_and_the_backlog_loses_nothing(tmp_path):
    path = tmp_path / "f.mcap"
    log = FlightLog(path, {"m": 1}, pipe_buffer_bytes=4096)
    os.kill(log.writer_pid, signal.SIGSTOP)  # a writer that cannot keep up, deterministically
    try:
        slowest = 0.0
        for k in range(500):
            start = time.perf_counter()
            assert log.write("tick", time.monotonic(), tick(k))
            slowest = max(slowest, time.perf_counter() - start)
        assert log.pending_bytes > 100_000 and log.stats.backlog_episodes >= 1
        assert slowest < 0.05, f"a write blocked for {slowest * 1e3:.1f} ms"
    finally:
        os.kill(log.writer_pid, signal.SIGCONT)
    closed = log.close()
    assert closed.stats.records_dropped == 0
    assert ticks_in(path) == list(range(500))


def test_the_backlog_is_bounded_and_drops_are_counted(tmp_path):
    path = tmp_path / "f.mcap"
    log = FlightLog(path, {"m": 1}, pipe_buffer_bytes=4096, max_backlog_bytes=20_000)
    os.kill(log.writer_pid, signal.SIGSTOP)
    try:
        accepted = [k for k in range(300) if log.write("tick", time.monotonic(), tick(k))]
        assert log.stats.records_dropped == 300 - len(accepted) > 0
        assert log.stats.max_backlog_bytes <= 20_000 + 4096  # the bound, plus at most one partly written frame
    finally:
        os.kill(log.writer_pid, signal.SIGCONT)
    closed = log.close()
    assert ticks_in(path) == accepted  # exactly the accepted ones, in order
    assert closed.writer["ground_station"]["records_dropped"] == 300 - len(accepted)


def test_the_event_loop_drains_the_backlog_without_further_writes(tmp_path):
    path = tmp_path / "f.mcap"
    log = FlightLog(path, {"m": 1}, pipe_buffer_bytes=4096)

    async def flight() -> int:
        os.kill(log.writer_pid, signal.SIGSTOP)
        for k in range(200):
            log.write("tick", time.monotonic(), tick(k))
        backlog = log.pending_bytes
        os.kill(log.writer_pid, signal.SIGCONT)
        for _ in range(200):
            if log.pending_bytes == 0:
                break
            await asyncio.sleep(0.01)
        return backlog

    try:
        backlog = asyncio.run(flight())
    finally:
        os.kill(log.writer_pid, signal.SIGCONT)
    assert backlog > 0 and log.pending_bytes == 0
    log.close()
    assert ticks_in(path) == list(range(200))


def test_concurrent_writers_keep_each_stream_whole_and_in_order(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightLog(path, {"m": 1}) as log:
        def writer(channel: str) -> None:
            for k in range(1500):
                log.write(channel, time.monotonic(), {"k": k, "pad": [float(k)] * 40})

        threads = [threading.Thread(target=writer, args=(c,)) for c in ("imu", "mocap")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    for channel in ("imu", "mocap"):
        assert [r.data["k"] for r in read_flight_log(path, channels=(channel,))] == list(range(1500))


def test_unpicklable_data_is_counted_not_raised(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightLog(path, {"m": 1}) as log:
        assert log.write("event", time.monotonic(), {"callback": lambda: None}) is False
        assert log.write("event", time.monotonic(), {"reason": "ok"})
    assert log.stats.records_rejected == 1
    assert [r.data for r in read_flight_log(path, channels=("event",))] == [{"reason": "ok"}]


def test_sigint_is_ignored_and_sigterm_finalises(tmp_path):
    path = tmp_path / "f.mcap"
    log = FlightLog(path, {"m": 1})
    for k in range(50):
        log.write("tick", time.monotonic(), tick(k))
    os.kill(log.writer_pid, signal.SIGINT)  # Ctrl-C in the terminal reaches the writer too
    for k in range(50, 100):
        log.write("tick", time.monotonic(), tick(k))
    time.sleep(0.3)
    assert log.writer_alive
    os.kill(log.writer_pid, signal.SIGTERM)
    wait_for(lambda: not log.writer_alive, 5.0, "the writer to end on SIGTERM")
    wait_for(lambda: not log.write("tick", time.monotonic(), tick(-1)), 2.0, "writes to fail once the writer is gone")
    closed = log.close()
    assert closed.stats.records_dropped >= 1
    info = inspect_flight_log(path)
    assert info.finalised and info.end["reason"] == "writer terminated (SIGTERM)"
    assert ticks_in(path) == list(range(100))


def test_an_existing_log_is_never_overwritten(tmp_path):
    path = tmp_path / "f.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(FlightLogError, match="already exists"):
        FlightLog(path, {"m": 1})
    assert path.read_bytes() == b"precious"


def test_new_log_path_is_fresh(tmp_path):
    a = new_log_path(tmp_path / "flights", "helix")
    a.write_bytes(b"")
    b = new_log_path(tmp_path / "flights", "helix")
    assert a.parent.is_dir() and a.suffix == ".mcap" and a != b and a.name.startswith("helix-")


# ------------------------------------------------------------------------------------------------ reader
@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("log") / "small.mcap"
    with FlightLog(path, {"m": 1}, flush_interval_s=0.02) as log:
        for k in range(120):
            log.write("tick", time.monotonic(), tick(k))
            if k % 30 == 0:
                time.sleep(0.05)  # several chunks
    return path


def test_every_truncation_reads_back_a_clean_prefix(small_log, tmp_path):
    full = list(read_flight_log(small_log))
    data = small_log.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    lengths = set()
    for cut in range(0, len(data), max(1, len(data) // 300)):
        cut_path.write_bytes(data[:cut])
        reader = FlightLogReader(cut_path)
        got = list(reader.records())
        assert got == full[: len(got)], f"cut at {cut}"
        assert not reader.finalised and reader.problem
        lengths.add(len(got))
    assert len(lengths) > 3  # the cuts did land between chunks with different amounts of data


def test_a_cut_inside_the_closing_magic_is_not_finalised(small_log, tmp_path):
    """The footer record read but the file's last 8 bytes (the closing magic) cut: truncated, not finalised (a cut
    there used to report finalised, whenever the step of the test above happened to land in those bytes)."""
    data = small_log.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    for cut in range(1, 9):
        cut_path.write_bytes(data[:-cut])
        reader = FlightLogReader(cut_path)
        assert list(reader.records()) == list(read_flight_log(small_log))  # every record is still there
        assert not reader.finalised and reader.problem, cut


def test_a_damaged_chunk_stops_reading_without_raising(small_log, tmp_path):
    data = bytearray(small_log.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    reader = FlightLogReader(bad)
    got = list(reader.records())
    assert got == list(read_flight_log(small_log))[: len(got)]
    assert reader.problem


def test_files_that_are_not_flight_logs_say_so(tmp_path, flightlog_fixtures):
    with pytest.raises(FlightLogError, match="not a flight log"):
        list(read_flight_log(flightlog_fixtures / "cbf_helix.csv"))
    from mcap.writer import Writer

    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        w.finish()
    with pytest.raises(FlightLogError, match="profile 'ros2'"):
        read_metadata(other)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert list(read_flight_log(empty)) == []
    with pytest.raises(FlightLogError, match="holds no records"):
        read_metadata(empty)
    with pytest.raises(FlightLogError, match="cannot open"):
        read_metadata(tmp_path / "missing.mcap")
