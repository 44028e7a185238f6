"""Link health, measured from what the station sends and what the bridge already reports (docs/link.md).

Fed by the pilot after each command is out (`Pilot.finish_tick`: nothing here is on the datagram -> command path),
from the tick's link inputs: every armed command sent (its seq and time), the bridge's timing message for every
command it applied (`blimp/<id>/bridge/timing`), the IMU samples and status messages, and the mocap rate. It gives:

- **delivery ratio**: armed commands the bridge applied / armed commands sent, judged `grace_s` after sending (a
  command the bridge has not applied by then never will be: it refuses one `bridge.max_command_delay_s` late);
- **one-way delay** p50 / p99: the bridge's receive time, mapped onto our clock by the IMU stream's minimum one-way
  offset (`OneWayClock`, as the estimator's IMU times are), minus the command's send time. The two machines' clocks
  need not agree; the estimate is high by the bridge -> station minimum transit (~0.1 ms here, ~1 ms on Wi-Fi);
- **longest gap** between two commands applied at the bridge (its own clock: no offset), and the gap now;
- **receive rates** of IMU samples and status messages against the bridge's configured rates, and the mocap rate.

`LinkHealth.figures(now)` is the window's view (the telemetry's and the log's `link_health` record, with the
warnings past `link_health.*`), `summary()` the whole flight's (`fly --json`).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

from groundstation.config import LinkHealthSettings
from groundstation.flight.interfaces import LinkInputs
from groundstation.flight.link import OneWayClock
from groundstation.records import LinkHealthRecord

LinkFigures = LinkHealthRecord
"""The link over the last `window_s` (None: nothing to judge yet): what the log's `link_health` record holds."""


@dataclass(frozen=True, slots=True)
class LinkSummary:
    """The whole flight's link (from the first armed command to the last)."""

    commands_sent: int = 0
    commands_applied: int = 0
    delivery_ratio: float | None = None
    delay_p50_ms: float | None = None
    delay_p99_ms: float | None = None
    longest_gap_ms: float | None = None
    warnings: int = 0  # figures() calls that warned


def _quantile(sorted_values: list[float], q: float) -> float | None:
    if not sorted_values:
        return None
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


class LinkHealth:
    """One blimp's link health (module docstring). Not thread-safe; cheap per tick (amortised O(1))."""

    def __init__(self, settings: LinkHealthSettings, imu_rate_hz: float, status_rate_hz: float) -> None:
        self.settings = settings
        self.imu_rate_hz = imu_rate_hz
        self.status_rate_hz = status_rate_hz
        self.clock = OneWayClock()
        self._sent: deque[tuple[float, int]] = deque()  # (t_sent, seq) of armed commands not judged yet
        self._applied: set[int] = set()
        self._judged: deque[tuple[float, bool]] = deque()  # (t_sent, applied) within the window
        self._delays: deque[tuple[float, float]] = deque()  # (t_received local, delay s)
        self._gaps: deque[tuple[float, float]] = deque()  # (t_received local, gap before it s)
        self._imu: deque[float] = deque()
        self._status: deque[float] = deque()
        self._first: dict[str, float] = {}  # the first IMU sample's and status's arrival: rates count from there
        self._last_rx_bridge: float | None = None
        self._last_rx_local = math.nan
        self._armed_since = math.nan  # the first armed command of the current armed spell (nan: disarmed)
        self.sent_total = self.applied_total = self.warned = 0
        self._all_delays: list[float] = []
        self.longest_gap_s = 0.0

    # ------------------------------------------------------------------------------------------ feeding
    def command_sent(self, seq: int, t_sent: float, armed: bool) -> None:
        if armed:
            self._sent.append((t_sent, seq))
            if math.isnan(self._armed_since):
                self._armed_since = t_sent
        else:
            self._armed_since = math.nan

    def command_gap_s(self, now: float) -> float:
        """How long, while armed, no command is known applied at the bridge: since the later of the last applied
        one (its receive time on our clock) and the first armed command of this armed spell. 0 when disarmed, and
        until the bridge has echoed an applied command at all (its clock mapped: a bridge, or a test's fake, that
        sends no timing cannot be judged by it)."""
        last = self._last_rx_local
        if math.isnan(self._armed_since) or math.isnan(last):
            return 0.0
        return max(0.0, now - max(last, self._armed_since))

    def observe(self, inputs: LinkInputs) -> None:
        """What one tick's poll brought: IMU (for the clock and its rate), status (its rate), timing (the rest)."""
        for imu in inputs.imu:
            self.clock.observe(imu.packet.t_pub_ns * 1e-9, imu.t_arrival)
            self._imu.append(imu.t_arrival)
            self._first.setdefault("imu", imu.t_arrival)
        if inputs.status is not None:
            self._status.append(inputs.status_arrival)
            self._first.setdefault("status", inputs.status_arrival)
        for timing in inputs.timing:
            self._applied_one(timing.seq, timing.sender_time_ns * 1e-9, timing.received_ns * 1e-9)

    def _applied_one(self, seq: int, t_sent: float, rx_bridge: float) -> None:
        self._applied.add(seq)
        if math.isnan(self.clock.offset):
            return
        rx = self.clock.to_local(rx_bridge)
        delay = max(0.0, rx - t_sent)
        self._delays.append((rx, delay))
        if len(self._all_delays) < 1_000_000:
            self._all_delays.append(delay)
        if self._last_rx_bridge is not None:
            gap = rx_bridge - self._last_rx_bridge
            self._gaps.append((rx, gap))
            self.longest_gap_s = max(self.longest_gap_s, gap)
        self._last_rx_bridge, self._last_rx_local = rx_bridge, rx

    def _judge(self, now: float) -> None:
        """Armed commands sent more than grace_s ago: applied or not, once."""
        horizon = now - self.settings.grace_s
        while self._sent and self._sent[0][0] <= horizon:
            t, seq = self._sent.popleft()
            ok = seq in self._applied
            self._applied.discard(seq)
            self._judged.append((t, ok))
            self.sent_total += 1
            self.applied_total += ok

    # ------------------------------------------------------------------------------------------ reading
    def figures(self, now: float, mocap_rate_hz: float | None) -> LinkFigures:
        """The window's figures and what they warn of (called at the log's and the telemetry's rate, not per tick)."""
        self._judge(now)
        w = self.settings.window_s
        for q in (self._judged, self._delays, self._gaps):
            while q and q[0][0] < now - w - self.settings.grace_s:
                q.popleft()
        for times in (self._imu, self._status):
            while times and times[0] < now - w:
                times.popleft()
        judged = [ok for t, ok in self._judged if t >= now - w - self.settings.grace_s]
        delivery = sum(judged) / len(judged) if judged else None
        delays = sorted(d for _, d in self._delays)
        gaps = [g for _, g in self._gaps]
        if self._sent and not math.isnan(self._last_rx_local):  # commands go out and none has arrived since
            gaps.append(max(0.0, now - self._last_rx_local))
        figures = LinkFigures(
            delivery, _ms(_quantile(delays, 0.5)), _ms(_quantile(delays, 0.99)), _ms(max(gaps) if gaps else None),
            self._ratio("imu", self._imu, self.imu_rate_hz, now), self._ratio("status", self._status, self.status_rate_hz, now),
            mocap_rate_hz)
        warnings = self._warnings(figures)
        self.warned += bool(warnings)
        return dataclasses.replace(figures, warnings=warnings)

    def _ratio(self, name: str, times: deque[float], rate_hz: float, now: float) -> float | None:
        """Arrivals in the window / expected, counted from the first arrival (None before it: nothing came yet,
        which the supervisor's staleness checks say). One period's slack: a window holds a partial count."""
        first = self._first.get(name)
        if first is None:
            return None
        span = min(self.settings.window_s, now - first)
        return min(1.0, (len(times) + 1) / (span * rate_hz + 1))

    def _warnings(self, f: LinkFigures) -> tuple[str, ...]:
        s = self.settings
        out = []
        if f.delay_p99_ms is not None and f.delay_p99_ms > s.max_delay_ms:
            out.append(f"command delay p99 {f.delay_p99_ms:.0f} ms > {s.max_delay_ms:g} ms")
        if f.delivery_ratio is not None and f.delivery_ratio < s.min_delivery_ratio:
            out.append(f"commands applied {f.delivery_ratio:.0%} < {s.min_delivery_ratio:.0%}")
        if f.longest_gap_ms is not None and f.longest_gap_ms > s.max_gap_ms:
            out.append(f"command gap {f.longest_gap_ms:.0f} ms > {s.max_gap_ms:g} ms")
        if f.imu_ratio is not None and f.imu_ratio < s.min_receive_ratio:
            out.append(f"IMU {f.imu_ratio:.0%} of {self.imu_rate_hz:g} Hz")
        if f.status_ratio is not None and f.status_ratio < s.min_receive_ratio:
            out.append(f"bridge status {f.status_ratio:.0%} of {self.status_rate_hz:g} Hz")
        if f.mocap_rate_hz is not None and not s.mocap_min_hz <= f.mocap_rate_hz <= s.mocap_max_hz:
            out.append(f"mocap {f.mocap_rate_hz:.0f} Hz outside {s.mocap_min_hz:g}-{s.mocap_max_hz:g} Hz")
        return tuple(out)

    def summary(self, now: float | None = None) -> LinkSummary:
        """The whole flight's figures; `now`: judge the commands sent until `grace_s` before it first (the flight's
        end; the last `grace_s` of commands are left out: their verdict may still be on its way)."""
        if now is not None:
            self._judge(now)
        delays = sorted(self._all_delays)
        return LinkSummary(self.sent_total, self.applied_total,
                           self.applied_total / self.sent_total if self.sent_total else None,
                           _ms(_quantile(delays, 0.5)), _ms(_quantile(delays, 0.99)),
                           _ms(self.longest_gap_s) if self.applied_total else None, self.warned)


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else seconds * 1e3
