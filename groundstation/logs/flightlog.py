"""Crash-safe streaming flight log: MCAP written by a child process, fed over a pipe by the control loop.

The control loop must never block on file I/O, so the log is split in two (docs/flightlog.md):

- `FlightLog.write(channel, t, data)` runs in the ground-station process: it pickles the record, stamps it with
  the hand-over time and writes it to a non-blocking pipe (enlarged to 1 MiB). When the pipe is full, the rest
  waits in a bounded in-memory backlog that later writes (or the asyncio loop, when the pipe drains) push on;
  beyond the bound records are dropped and counted. It never raises into the caller.
- A writer process (groundstation.logs.shared_writer: the log's own, or one shared by a fleet's logs), started
  with multiprocessing *spawn* (a forked copy of a process with an open Zenoh session hangs), turns records into
  MCAP messages (JSON with a JSON schema per channel, readable by Foxglove; beside them
  Foxglove's well-known schemas built from the tick records, groundstation.logs.foxglove_schemas, for its 3-D panel) in
  chunks that it closes and flushes to the file at least every `flush_interval_s`. It ignores SIGINT and
  finalises the file when the pipe reaches EOF: after `close()`, or when the ground station died (SIGKILL closes
  the pipe too). On SIGTERM it takes what is in the pipe and finalises. In every one of these cases the file gets
  its summary and footer. If the writer itself is killed, the file still reads back up to its last flush (a shared
  writer's death is that of every log it serves).

Reading a log back is groundstation.logs.reader; the file's profile, channels and record tuple are in
groundstation.logs.format. Times: `t` is the record's own time in `time.monotonic()` seconds; the MCAP log_time is t in ns and the
publish_time the monotonic ns at which the record was handed to `write()`.
"""

from __future__ import annotations

import atexit
import dataclasses
import logging
import os
import pickle
import select
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, NoReturn

from groundstation.logs.format import FORMAT_NAME, FORMAT_VERSION, METADATA_CHANNEL, FlightLogError
from groundstation.logs.mcap_sink import CLOSE_CHANNEL, FRAME
from groundstation.records import FlightMetadata, LogRecordBase

if TYPE_CHECKING:
    from groundstation.config import LogSettings
    from groundstation.logs.shared_writer import SharedWriter

DEFAULT_PIPE_BYTES = 1 << 20
_log = logging.getLogger(__name__)


class _Typed(NamedTuple):
    """A typed record on its way into the pipe: only its field values travel (see LogRecordBase.field_values)."""

    values: tuple[Any, ...]


# ================================================================================================ metadata
def flight_metadata(config: Any, *, controller: str, trajectory: str, rate_hz: float, **known: Any) -> FlightMetadata:
    """The metadata record of a flight: effective config (a SystemConfig or a plain dict), versions, start time,
    controller, trajectory, rate, plus any other FlightMetadata field given by name (source, same_clock, ...)."""
    import platform
    import sys
    from importlib import metadata as package_metadata

    from firmware_bridge.shared.typed_config import to_plain
    from groundstation import __version__
    from groundstation.logs.numerics import cpu_model, numerics_fingerprint

    versions: dict[str, str | None] = {"groundstation": __version__, "python": sys.version.split()[0], "platform": platform.platform(),
                                       "cpu": cpu_model(), "numerics": numerics_fingerprint()}  # exact replay: same numerics
    for package in ("numpy", "mcap", "osqp", "eclipse-zenoh"):
        try:
            versions[package] = package_metadata.version(package)
        except package_metadata.PackageNotFoundError:
            versions[package] = None
    now = time.time()
    if "endpoints" in known:
        known["endpoints"] = tuple(known["endpoints"])
    return FlightMetadata(
        format=FORMAT_NAME, format_version=FORMAT_VERSION, start_time_unix=now,
        start_time_utc=datetime.fromtimestamp(now, UTC).isoformat(),
        start_monotonic=time.monotonic(),  # pairs the monotonic clock of every record with the wall clock at the start
        host=platform.node(), controller=str(controller), trajectory=str(trajectory), rate_hz=float(rate_hz),
        versions=versions, config=dict(config) if isinstance(config, Mapping) else to_plain(config), **known,
    )


def new_log_path(directory: str | Path, label: str = "flight") -> Path:
    """A fresh path `directory/label-YYYYmmdd-HHMMSS.mcap` (with -2, -3 ... if taken); the directory is created."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stem = f"{label}-{time.strftime('%Y%m%d-%H%M%S')}"
    path = directory / f"{stem}.mcap"
    n = 2
    while path.exists():
        path = directory / f"{stem}-{n}.mcap"
        n += 1
    return path


# ================================================================================================ ground-station side
@dataclass
class WriteStats:
    """Counters of the ground-station side of the log."""

    records_queued: int = 0  # accepted: in the pipe, or waiting in the backlog
    records_dropped: int = 0  # backlog full, writer gone, or written after close
    records_rejected: int = 0  # could not be pickled
    backlog_bytes: int = 0
    max_backlog_bytes: int = 0
    backlog_episodes: int = 0  # times the pipe was full and the backlog started


@dataclass(frozen=True)
class ClosedLog:
    """What close() reports: the file, both sides' counters and how the writer ended."""

    path: Path
    stats: WriteStats
    writer: dict[str, Any] = field(default_factory=dict)
    writer_exitcode: int | None = None


class FlightLog:
    """A flight log being written. Create it before the flight, `write()` from the loop, `close()` after.

    `write` is safe to call from several threads (e.g. a Zenoh callback and the asyncio loop). `writer`: the
    process that writes the file, a fleet's `SharedWriter`; without one the log starts a writer of its own.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: FlightMetadata | Mapping[str, Any],
        *,
        flush_interval_s: float = 0.1,
        compression: str = "zstd",
        max_backlog_bytes: int = 64 << 20,
        pipe_buffer_bytes: int = DEFAULT_PIPE_BYTES,
        start_timeout_s: float = 30.0,
        writer: SharedWriter | None = None,
    ) -> None:
        self.path = Path(path)
        self.stats = WriteStats()
        self._max_backlog = int(max_backlog_bytes)
        self._lock = threading.Lock()
        self._backlog: deque[bytes | memoryview] = deque()
        self._loop: Any = None  # the asyncio loop whose add_writer drains the backlog, while one is registered
        self._closed = False
        self._writer_gone_reason: str | None = None
        self._rejected_channels: set[str] = set()
        self._closed_log: ClosedLog | None = None
        self._create_file()
        self._own_writer = writer is None  # without one, this log starts a writer serving it alone (per-log)
        self._writer = writer if writer is not None else self._start_writer(start_timeout_s)
        try:
            # Only the writer keeps the read end: if it dies, our writes fail with EPIPE instead of filling the pipe.
            self._fd, self._status = self._writer.attach(str(self.path), flush_interval_s, compression)
        except OSError as exc:
            self._abandon(f"the log writer cannot take it: {exc}")
        self.pipe_buffer_bytes = _enlarge_pipe(self._fd, pipe_buffer_bytes)
        self._wait_until_ready(start_timeout_s)
        os.set_blocking(self._fd, False)
        # A flight that ends without close() (exception, sys.exit) still hands the writer its EOF before
        # multiprocessing's exit handler joins the (non-daemon) writer.
        atexit.register(self.close)
        if isinstance(metadata, FlightMetadata):
            self.write_record(metadata, time.monotonic())
        else:
            self.write(METADATA_CHANNEL, time.monotonic(), dict(metadata))

    @classmethod
    def open(cls, settings: LogSettings, metadata: FlightMetadata | Mapping[str, Any], path: str | Path | None = None,
             label: str = "flight", writer: SharedWriter | None = None) -> FlightLog:
        """A log configured by `LogSettings`, at `path` or at a new path in `settings.directory`; written by
        `writer` (a fleet's shared one, groundstation.logs.shared_writer) or, without one, by a writer of its own."""
        return cls(
            path if path is not None else new_log_path(settings.directory, label),
            metadata,
            flush_interval_s=settings.flush_interval_s,
            compression=settings.compression,
            max_backlog_bytes=int(settings.max_backlog_mib * (1 << 20)),
            writer=writer,
        )

    def _start_writer(self, timeout_s: float) -> SharedWriter:
        from groundstation.logs.shared_writer import SharedWriter

        try:
            return SharedWriter.start(timeout_s)
        except OSError as exc:
            self._remove_if_empty()
            raise FlightLogError(f"{self.path}: {exc}") from exc

    def _abandon(self, problem: str) -> NoReturn:
        """This log cannot be written: its own writer goes, the empty file goes, the caller gets why."""
        if self._own_writer:
            self._writer.close(5.0)
        self._remove_if_empty()
        raise FlightLogError(f"{self.path}: {problem}")

    def _create_file(self) -> None:
        # Created here so that a bad directory or an existing log fails in the caller, before the flight.
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "xb"):
                pass
        except FileExistsError:
            raise FlightLogError(f"{self.path}: already exists (a flight log is never overwritten)") from None
        except OSError as exc:
            raise FlightLogError(f"{self.path}: cannot create the log: {exc.strerror}") from exc

    def _wait_until_ready(self, timeout_s: float) -> None:
        # The writer answers once it has opened the file's sink: a log that cannot be written fails before the flight.
        kind, detail = "error", f"no answer within {timeout_s:g} s"  # detail: the writer's pid, or why not
        try:
            if self._status.poll(timeout_s):
                kind, detail = self._status.recv()
        except (EOFError, OSError):
            kind, detail = "error", f"the writer process exited (code {self._writer.exitcode})"
        if kind != "ready":
            os.close(self._fd)
            self._abandon(f"the log writer failed to open it: {detail}")
        self.writer_pid: int = int(detail)

    def _remove_if_empty(self) -> None:
        try:
            if self.path.stat().st_size == 0:
                self.path.unlink()
        except OSError:
            pass

    # -------------------------------------------------------------------------------------------- hot path
    def write_record(self, record: LogRecordBase, t: float) -> bool:
        """Queue one typed record (groundstation.records) at time `t` without blocking; the writer process turns it
        into its logged form. Returns False when it was dropped (see `stats`); never raises."""
        return self._write(record.CHANNEL, t, _Typed(record.field_values()), bounded=True)

    def write(self, channel: str, t: float, data: Mapping[str, Any]) -> bool:
        """Queue one plain record (a JSON-able mapping) on `channel` without blocking; like `write_record`."""
        return self._write(channel, t, data, bounded=True)

    def _write(self, channel: str, t: float, data: Mapping[str, Any] | _Typed, bounded: bool) -> bool:
        try:
            if isinstance(data, _Typed):  # (channel, t, ns, field values, True): the writer rebuilds the record
                payload = pickle.dumps((channel, t, time.monotonic_ns(), data.values, True), pickle.HIGHEST_PROTOCOL)
            else:
                payload = pickle.dumps((channel, t, time.monotonic_ns(), data), pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an object that cannot be pickled must not stop the control loop
            self._reject(channel, exc)
            return False
        frame = FRAME.pack(len(payload)) + payload
        with self._lock:
            if self._closed or self._writer_gone_reason is not None:
                self.stats.records_dropped += 1
                return False
            if self._backlog:
                self._drain_locked()
                if self._backlog:
                    return self._hold_locked(frame, bounded)
            try:
                written = os.write(self._fd, frame)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                self._writer_gone_locked(exc)
                self.stats.records_dropped += 1
                return False
            self.stats.records_queued += 1
            if written < len(frame):
                # The frame is partly in the pipe: its remainder must follow, whatever the bound.
                self._start_backlog_locked(memoryview(frame)[written:])
            return True

    def _hold_locked(self, frame: bytes, bounded: bool) -> bool:
        if bounded and self.stats.backlog_bytes + len(frame) > self._max_backlog:
            self.stats.records_dropped += 1
            return False
        self._backlog.append(frame)
        self.stats.records_queued += 1
        self._add_backlog_bytes(len(frame))
        return True

    def _start_backlog_locked(self, rest: memoryview) -> None:
        self._backlog.append(rest)
        self._add_backlog_bytes(len(rest))
        self.stats.backlog_episodes += 1
        if self._loop is None:
            import asyncio

            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                return  # not on an event loop: the next write drains
            loop.add_writer(self._fd, self._on_writable)
            self._loop = loop

    def _add_backlog_bytes(self, n: int) -> None:
        self.stats.backlog_bytes += n
        if self.stats.backlog_bytes > self.stats.max_backlog_bytes:
            self.stats.max_backlog_bytes = self.stats.backlog_bytes

    def _drain_locked(self) -> None:
        while self._backlog:
            head = self._backlog[0]
            try:
                written = os.write(self._fd, head)
            except BlockingIOError:
                return
            except OSError as exc:
                self._writer_gone_locked(exc)
                return
            self.stats.backlog_bytes -= written
            if written < len(head):
                self._backlog[0] = memoryview(head)[written:]
                return
            self._backlog.popleft()

    def _on_writable(self) -> None:
        # Called by the asyncio loop (its own thread) when the pipe has room again.
        with self._lock:
            self._drain_locked()
            if not self._backlog and self._loop is not None:
                self._loop.remove_writer(self._fd)
                self._loop = None

    def _writer_gone_locked(self, exc: OSError) -> None:
        self._writer_gone_reason = f"{type(exc).__name__}: {exc}"
        self.stats.records_dropped += len(self._backlog)
        self._backlog.clear()
        self.stats.backlog_bytes = 0
        _log.error("flight log %s: the writer process is gone (%s); further records are dropped", self.path, exc)

    def _reject(self, channel: str, exc: Exception) -> None:
        with self._lock:
            self.stats.records_rejected += 1
            first = channel not in self._rejected_channels
            self._rejected_channels.add(channel)
        if first:
            _log.error("flight log %s: a %r record cannot be serialised (%s); such records are dropped", self.path, channel, exc)

    # -------------------------------------------------------------------------------------------- state, close
    @property
    def pending_bytes(self) -> int:
        """Bytes accepted but not yet in the pipe."""
        return self.stats.backlog_bytes

    @property
    def writer_alive(self) -> bool:
        """Whether the writer process still runs (a system call: not for the control tick)."""
        return self._writer.alive

    def close(self, timeout_s: float = 30.0) -> ClosedLog:
        """Hand everything to the writer, let it finalise the file and wait for it (typically 20-100 ms; from a
        running event loop use `await loop.run_in_executor(None, log.close)`). Safe to call twice."""
        if self._closed_log is not None:
            return self._closed_log
        atexit.unregister(self.close)
        # The writer puts these counters into the log_end record (dropped records are not in the file).
        self._write(CLOSE_CHANNEL, time.monotonic(), dataclasses.asdict(self.stats), bounded=False)
        deadline = time.monotonic() + timeout_s
        with self._lock:
            self._closed = True
            while self._backlog and self._writer_gone_reason is None and time.monotonic() < deadline:
                select.select([], [self._fd], [], max(0.0, deadline - time.monotonic()))
                self._drain_locked()
            if self._backlog:
                self.stats.records_dropped += len(self._backlog)
                _log.error("flight log %s: %d records could not be handed to the writer", self.path, len(self._backlog))
                self._backlog.clear()
            if self._loop is not None:
                try:
                    self._loop.remove_writer(self._fd)
                except Exception:  # the loop may already be closed
                    pass
                self._loop = None
        os.close(self._fd)  # EOF for the writer: it finalises the file
        writer = self._await_done(deadline)
        if self._own_writer:  # it serves only this log: it ends now (terminated past the deadline)
            self._writer.close(max(1.0, deadline - time.monotonic()))
            writer = writer or self._await_done(time.monotonic())
        elif not writer:
            _log.error("flight log %s: the shared writer did not finalise it within %g s", self.path, timeout_s)
        self._status.close()
        self._closed_log = ClosedLog(self.path, dataclasses.replace(self.stats), writer, self._writer.exitcode)
        return self._closed_log

    def _await_done(self, deadline: float) -> dict[str, Any]:
        """The writer's summary of this log once it finalised the file; {} if none came by `deadline`."""
        try:
            while self._status.poll(max(0.0, deadline - time.monotonic())):
                kind, detail = self._status.recv()
                if kind == "done":
                    return dict(detail)
        except (EOFError, OSError):  # the writer is gone
            pass
        return {}

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _enlarge_pipe(fd: int, size: int) -> int:
    """Ask for a pipe buffer of `size` bytes (capped by /proc/sys/fs/pipe-max-size); returns what the pipe has."""
    import fcntl

    set_size = getattr(fcntl, "F_SETPIPE_SZ", None)
    get_size = getattr(fcntl, "F_GETPIPE_SZ", None)
    if set_size is None or get_size is None:  # not Linux: keep the default buffer
        return 0
    try:
        return fcntl.fcntl(fd, set_size, size)
    except OSError:
        try:
            limit = int(Path("/proc/sys/fs/pipe-max-size").read_text())
            return fcntl.fcntl(fd, set_size, min(size, limit))
        except (OSError, ValueError):
            return fcntl.fcntl(fd, get_size)
