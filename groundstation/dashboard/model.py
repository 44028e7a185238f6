"""What the dashboard knows between two frames: the latest telemetry, how fresh it is, and what the operator did.

Pure (no Zenoh, no rich, no clock of its own): every method takes `now` (the dashboard's monotonic seconds), so
the tests drive it with made-up times. Freshness is measured on the dashboard's own clock (when a message
arrived), never by comparing with the telemetry's `t`, which is the ground station's monotonic clock and may live
on another machine; the telemetry rate, though, is the sender's (seq and `t` differences), so samples the view
skipped (it polls a ring that keeps only the newest) do not lower it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from groundstation.records import Telemetry

RATE_WINDOW_S = 2.0  # sender time span over which the telemetry rate is estimated
NOTICE_S = 6.0  # how long a confirmation ("E-STOP sent") stays on screen


@dataclass(frozen=True)
class Notice:
    """A confirmation or warning shown in the footer for NOTICE_S seconds."""

    text: str
    level: str  # "info" | "warn" | "alarm"
    at: float


class DashboardState:
    """The latest telemetry and counters about the feed, plus the operator's recent actions."""

    def __init__(self, telemetry_key: str, started: float, stale_after_s: float, endpoints: tuple[str, ...] = (),
                 name: str = "blimp", viewer: bool = False) -> None:
        self.telemetry_key = telemetry_key
        self.name = name  # the blimp's human-readable name (config blimp.name), for titles
        self.endpoints = tuple(endpoints)
        self.started = started
        self.stale_after_s = stale_after_s
        self.latest: Telemetry | None = None
        self.last_rx: float | None = None
        self.received = 0  # good messages the view saw
        self.bad = 0  # payloads that did not decode as telemetry
        self.last_bad_error: str | None = None
        self.skipped = 0  # messages published but never seen here (seq gaps: overwritten in the ring or lost)
        self.keyboard = True  # False when there is no terminal to read keys from
        self.viewer = viewer  # a viewer's dashboard: arm, disarm, reset and land are unavailable (operators only)
        self._window: deque[tuple[int, float]] = deque()  # (seq, sender t) of recent messages
        self._notices: deque[Notice] = deque(maxlen=4)

    # ------------------------------------------------------------------ feed
    def on_telemetry(self, message: Telemetry, now: float) -> None:
        """A decoded telemetry message arrived at `now`."""
        seq, t = message.seq, message.t
        if t is not None and math.isfinite(t):
            if self._window and (seq <= self._window[-1][0] or t < self._window[-1][1]):
                self._window.clear()  # the sender restarted (or reordered): start the estimate again
            if self._window:
                self.skipped += max(0, int(seq) - int(self._window[-1][0]) - 1)
            self._window.append((int(seq), t))
            while len(self._window) > 2 and t - self._window[0][1] > RATE_WINDOW_S:
                self._window.popleft()
        self.latest = message
        self.last_rx = now
        self.received += 1

    def on_bad(self, error: str, now: float) -> None:
        """A payload on the telemetry key that is not telemetry."""
        self.bad += 1
        self.last_bad_error = error

    # ------------------------------------------------------------------ questions for the view
    def rate_hz(self) -> float | None:
        """The sender's telemetry rate over the last RATE_WINDOW_S of its clock, or None with too few messages."""
        if len(self._window) < 2:
            return None
        (s0, t0), (s1, t1) = self._window[0], self._window[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else None

    def age_s(self, now: float) -> float | None:
        """Seconds since the last good message arrived, or None before the first."""
        return None if self.last_rx is None else max(0.0, now - self.last_rx)

    def is_stale(self, now: float) -> bool:
        """True when telemetry did arrive once but not for `stale_after_s`."""
        age = self.age_s(now)
        return age is not None and age > self.stale_after_s

    def waited_s(self, now: float) -> float:
        """Seconds since the dashboard started (shown while waiting for the first message)."""
        return max(0.0, now - self.started)

    # ------------------------------------------------------------------ operator actions
    def note(self, text: str, level: str, now: float) -> None:
        """Show `text` in the footer for a while ("info", "warn" or "alarm")."""
        self._notices.append(Notice(text, level, now))

    def notices(self, now: float) -> list[Notice]:
        """The notices still on screen, newest last."""
        return [n for n in self._notices if now - n.at <= NOTICE_S]
