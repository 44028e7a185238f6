"""The log writer process: one process that turns the pipes of one or many flight logs into their MCAP files.

A fleet flown from one station used to pay one writer process per blimp (2-4 % of a core each, 37-39 % for 16 on a
2-vCPU machine the station, the emulator and the bridges share). A `SharedWriter` is one spawned process that serves
every log attached to it (docs/flightlog.md, "One writer for a fleet"):

- Each log keeps its own pipe (and its own status pipe): the ground-station side of `FlightLog` is unchanged (its
  backlog, bound and drop counters are per log), one log's full pipe never holds another's records back, a frame
  never interleaves with another log's, and closing one log is just the EOF of its pipe, as before.
- A log is attached by handing the writer the read end of its pipe and the write end of its status pipe over a
  Unix socket (SCM_RIGHTS), so logs can be opened one by one while the writer runs; the station then closes its
  copies, so that a dead writer shows as EPIPE on the log's next write, and a dead station as EOF in the writer.
- The writer polls every pipe every 20 ms (never `select()`: a blocked reader is woken by every record, and that
  wake-up is paid inside the control loop's write()), flushes each file at least every its `flush_interval_s` and
  finalises a file when its pipe reaches EOF. It ends when its control socket reaches EOF (its owner closed it or
  died) and no log is open. SIGINT is ignored; on SIGTERM it takes what is in every pipe and finalises every file.
- One writer's death is every attached log's: a SIGKILLed shared writer leaves each file readable up to its last
  flush, and the station's later writes to each log fail with EPIPE and are counted as dropped in that log.

A `FlightLog` opened without a writer starts its own `SharedWriter` serving only it (a per-log writer,
`log.writer: per-log`, and one blimp either way): one code path, one set of crash tests. The MCAP encoding of a
log (`McapSink`) and the pipe's framing live in groundstation.logs.mcap_sink.
"""

from __future__ import annotations

import atexit
import logging
import multiprocessing
import os
import pickle
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from groundstation.logs.mcap_sink import McapSink, read_available

_log = logging.getLogger(__name__)

_POLL_S = 0.02  # the writer looks at every pipe this often (docs/flightlog.md: a record in the file within flush + 20 ms)
_CONTROL_MESSAGE_BYTES = 1 << 16


class SharedWriter:
    """The station's handle on one writer process. `start()` it, attach logs (`FlightLog(..., writer=w)`), close the
    logs, then `close()` it. Not for the control tick: attaching and closing block (milliseconds)."""

    def __init__(self, start_timeout_s: float = 30.0) -> None:
        ctx = multiprocessing.get_context("spawn")  # a forked copy of a process with an open Zenoh session hangs
        self._control, child_control = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._lock = threading.Lock()
        self._process = ctx.Process(target=_writer_main, name="flightlog-writer", daemon=False, args=(child_control,))
        self._process.start()
        child_control.close()  # only the writer keeps its end: our death is an EOF there
        self.pid: int = self._wait_until_ready(start_timeout_s)
        self.logs_attached = 0
        self._closed = False
        # Registered before its logs' own hooks, so it runs after them (atexit is last in, first out): a station that
        # exits without closing lets every log finalise, then the writer end, before multiprocessing joins it.
        atexit.register(self.close)

    def _wait_until_ready(self, timeout_s: float) -> int:
        """The writer's pid once it runs (its imports done), or OSError saying why it does not."""
        self._control.settimeout(timeout_s)
        try:
            message = self._control.recv(_CONTROL_MESSAGE_BYTES)
        except TimeoutError:
            self._process.kill()
            message, problem = b"", f"did not start within {timeout_s:g} s"
        else:
            problem = "exited before it was ready"
        if not message:
            self._process.join(5.0)
            self._control.close()
            raise OSError(f"the log writer {problem} (exit code {self._process.exitcode})")
        self._control.settimeout(None)
        kind, pid = pickle.loads(message)
        assert kind == "ready", kind
        return int(pid)

    @classmethod
    def start(cls, start_timeout_s: float = 30.0) -> SharedWriter:
        """A running writer process serving no log yet."""
        return cls(start_timeout_s)

    @property
    def alive(self) -> bool:
        """Whether the writer process still runs (a system call: not for the control tick)."""
        return self._process.is_alive()

    @property
    def exitcode(self) -> int | None:
        return self._process.exitcode

    def attach(self, path: str, flush_interval_s: float, compression: str) -> tuple[int, Connection]:
        """Start serving a new log at `path` (an existing empty file): returns the write end of its pipe (a raw
        fd, blocking) and the read end of its status pipe, on which the writer sends ("ready", pid) or ("error",
        why), and ("done", log_end summary) once the pipe reached EOF and the file is finalised."""
        ctx = multiprocessing.get_context("spawn")
        status_read, status_write = ctx.Pipe(duplex=False)
        data_read, data_write = os.pipe()
        request = pickle.dumps(("open", path, float(flush_interval_s), compression))
        try:
            with self._lock:
                if self._closed:
                    raise OSError("the log writer is closed")
                socket.send_fds(self._control, [request], [data_read, status_write.fileno()])
                self.logs_attached += 1
        except OSError:
            os.close(data_write)
            status_read.close()
            raise
        finally:
            os.close(data_read)  # the writer holds its own copies now (or never will): EPIPE/EOF tell each side
            status_write.close()
        return data_write, status_read

    def close(self, timeout_s: float = 30.0) -> int | None:
        """No more logs: the writer ends once every attached log's pipe is at EOF (close the logs first); waits for
        it, terminating it (it finalises what it has) and then killing it past `timeout_s`. Returns its exit code."""
        atexit.unregister(self.close)
        with self._lock:
            if not self._closed:
                self._closed = True
                self._control.close()
        self._process.join(timeout_s)
        if self._process.is_alive():
            _log.error("flight-log writer %d did not finish within %g s; terminating it", self.pid, timeout_s)
            self._process.terminate()
            self._process.join(10.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        return self._process.exitcode


# ================================================================================================ writer process
@dataclass
class _Served:
    """One log the writer serves: its pipe, its file and when it is next flushed."""

    fd: int
    status: Connection
    sink: McapSink
    flush_interval_s: float
    next_flush: float
    pending: bytearray = field(default_factory=bytearray)


def _writer_main(control: socket.socket) -> None:
    """Entry point of the writer process: attach requests on `control`, each log's pipe frames -> its MCAP file."""
    # Ctrl-C reaches the whole process group; the writer ends on EOF, after the ground station, not before it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from firmware_bridge.shared.scheduling import normal_scheduling

    normal_scheduling()  # started by a real-time process: its JSON encoding must not compete with the tick
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    control.send(pickle.dumps(("ready", os.getpid())))
    control.setblocking(False)
    served: list[_Served] = []
    try:
        _serve(control, served, stop)
    except Exception as exc:  # a bug: finalise what we have
        for log in served:
            _finish(log, f"writer error: {type(exc).__name__}: {exc}")
        raise
    finally:
        control.close()


def _serve(control: socket.socket, served: list[_Served], stop: threading.Event) -> None:
    """The writer's loop: take attach requests, read every pipe, flush each log on time, finalise at EOF."""
    accepting = True
    while accepting or served:
        terminated = stop.is_set()
        if accepting:
            accepting = _take_requests(control, served)
        for log in list(served):
            if read_available(log.fd, log.sink, log.pending):
                served.remove(log)
                closed = log.sink.close_info is not None
                _finish(log, "closed" if closed else "ground station vanished (pipe EOF without close)")
        if terminated:
            for log in served:
                _finish(log, "writer terminated (SIGTERM)")
            return
        now = time.monotonic()
        for log in served:
            if now >= log.next_flush:
                log.sink.flush()
                log.next_flush = now + log.flush_interval_s
        next_flush = min((log.next_flush for log in served), default=now + _POLL_S)
        time.sleep(max(0.0, min(_POLL_S, next_flush - time.monotonic())))


def _take_requests(control: socket.socket, served: list[_Served]) -> bool:
    """Attach every log asked for since the last poll; False once the control socket is at EOF (no more will come)."""
    while True:
        try:
            message, fds, _, _ = socket.recv_fds(control, _CONTROL_MESSAGE_BYTES, 2)
        except BlockingIOError:
            return True
        except OSError:
            return False
        if not message:
            return False
        _attach(pickle.loads(message), fds, served)


def _attach(request: tuple[Any, ...], fds: list[int], served: list[_Served]) -> None:
    """Open the sink of one log; its status pipe says ready, or why not (the station then fails that log)."""
    _, path, flush_interval_s, compression = request
    data_fd, status_fd = fds
    status = Connection(status_fd, readable=False)
    try:
        sink = McapSink(path, compression)
    except Exception as exc:
        os.close(data_fd)
        _send(status, ("error", f"{type(exc).__name__}: {exc}"))
        status.close()
        return
    os.set_blocking(data_fd, False)
    served.append(_Served(data_fd, status, sink, flush_interval_s, time.monotonic() + flush_interval_s))
    _send(status, ("ready", os.getpid()))


def _finish(log: _Served, reason: str) -> None:
    """Finalise one log's file (its pipe was read after the cause was seen) and report its summary to the station."""
    summary = log.sink.finish(reason, len(log.pending))
    _send(log.status, ("done", summary))
    log.status.close()
    os.close(log.fd)


def _send(status: Connection, message: tuple[str, Any]) -> None:
    try:
        status.send(message)
    except OSError:
        pass  # the ground station is gone
