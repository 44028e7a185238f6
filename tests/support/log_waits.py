"""Waiting on a flight log and its writer: shared by the flight-log unit tests and the crash tests (tests/e2e)."""

from __future__ import annotations

import time
from pathlib import Path

from groundstation.logs.reader import read_flight_log


def wait_for(predicate, timeout_s: float = 10.0, what: str = "the condition"):
    """The first true value of `predicate()` within `timeout_s`; an AssertionError naming `what` after it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def process_gone(pid: int) -> bool:
    """True when pid has exited (a zombie waiting for a reaper counts as exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def ticks_in(path: Path) -> list[int]:
    return [r.data["k"] for r in read_flight_log(path, channels=("tick",))]
