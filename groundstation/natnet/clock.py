"""Server-clock synchronisation from NAT_ECHOREQUEST / NAT_ECHORESPONSE (Cristian's algorithm, reference
natnet.md section 10), so that HPC ticks in frames become local `time.monotonic()` seconds.

Each exchange: the client sends its own `time.monotonic_ns()` as the echo stamp (t0), the server answers
with its HPC ticks at receipt, the answer arrives at t2. The server's reading happened somewhere in
[t0, t2]; taking the midpoint gives an offset sample `offset = (t0 + t2) / 2 - ticks / f` whose error is
at most rtt / 2, and is small when the rtt is small. So:

* keep the samples of the last `window_s` seconds;
* use only those within `tolerance_s` of the window's minimum rtt (queueing only ever adds delay);
* with at least `min_span_s` between the first and last of them, fit offset(t) = a + skew * t by least
  squares (the Motive PC's clock drifts against ours by tens of ppm: 50 ppm is 15 ms over five minutes,
  so a constant offset would not do); otherwise use their mean offset;
* converged once `min_samples` exchanges were kept.

`local_time(ticks)` is then `ticks / f + offset(t)`. The client sends echoes quickly (every 20 ms) until
converged and then every `NatNetSettings.echo_interval_s`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

MAX_SKEW = 500e-6  # a crystal is within ~100 ppm; larger fitted skews are noise and get clipped


@dataclass(frozen=True, slots=True)
class EchoSample:
    """One echo exchange on the local clock: send and receive times, the server's clock in seconds."""

    t_sent: float
    t_received: float
    server_seconds: float

    @property
    def rtt(self) -> float:
        return self.t_received - self.t_sent

    @property
    def offset(self) -> float:
        """local - server, assuming the server read its clock half-way through the round trip."""
        return 0.5 * (self.t_sent + self.t_received) - self.server_seconds


class ClockSync:
    """Maps server HPC ticks to local monotonic seconds; see the module docstring for the method."""

    def __init__(self, hpc_frequency: float | None = None, *, window_s: float = 30.0, tolerance_s: float = 100e-6,
                 min_samples: int = 8, min_span_s: float = 5.0, max_rtt_s: float = 0.5) -> None:
        self.hpc_frequency = float(hpc_frequency) if hpc_frequency else None
        self.window_s = window_s
        self.tolerance_s = tolerance_s
        self.min_samples = min_samples
        self.min_span_s = min_span_s
        self.max_rtt_s = max_rtt_s
        self._samples: deque[EchoSample] = deque(maxlen=4096)
        self._pending: dict[int, float] = {}
        self.accepted = 0
        self.rejected = 0
        self.offset = 0.0  # local - server at t_ref (seconds)
        self.skew = 0.0  # d(offset)/dt
        self.t_ref = 0.0
        self.rtt_min = math.inf
        self.rtt_last = math.nan
        self.converged = False

    def set_frequency(self, hpc_frequency: float) -> None:
        """Set (or change) the server's HPC frequency; a change discards all samples."""
        f = float(hpc_frequency)
        if f != self.hpc_frequency:
            self.hpc_frequency = f
            self.reset()

    def reset(self) -> None:
        """Forget every sample (the server changed or restarted)."""
        self._samples.clear()
        self._pending.clear()
        self.offset = self.skew = self.t_ref = 0.0
        self.rtt_min = math.inf
        self.converged = False

    def request_stamp(self, now_ns: int) -> int:
        """Register an echo request sent at local `now_ns` (monotonic ns); returns the stamp to send."""
        self._pending[now_ns] = now_ns * 1e-9
        if len(self._pending) > 64:  # answers that never came
            for stamp in sorted(self._pending)[:-32]:
                del self._pending[stamp]
        return now_ns

    def on_response(self, request_stamp: int, server_ticks: int, t_received: float) -> bool:
        """Feed an echo response received at local `t_received`; False if it was not usable."""
        t_sent = self._pending.pop(request_stamp, None)
        if t_sent is None or not self.hpc_frequency:
            self.rejected += 1  # not ours, a duplicate, or no frequency yet
            return False
        sample = EchoSample(t_sent, t_received, server_ticks / self.hpc_frequency)
        if not 0.0 <= sample.rtt <= self.max_rtt_s:
            self.rejected += 1
            return False
        self.add_sample(sample)
        return True

    def add_sample(self, sample: EchoSample) -> None:
        """Add one exchange and refit (also the entry point for tests and offline replays)."""
        self.accepted += 1
        self.rtt_last = sample.rtt
        samples = self._samples
        samples.append(sample)
        horizon = sample.t_received - self.window_s
        while samples and samples[0].t_received < horizon:
            samples.popleft()
        self._fit()

    def _fit(self) -> None:
        samples = self._samples
        rtt_min = min(s.rtt for s in samples)
        self.rtt_min = rtt_min
        best = [s for s in samples if s.rtt <= rtt_min + self.tolerance_s]
        ts = [0.5 * (s.t_sent + s.t_received) for s in best]
        offsets = [s.offset for s in best]
        t_ref = ts[-1]
        mean_t = sum(ts) / len(ts)
        mean_off = sum(offsets) / len(offsets)
        skew = 0.0
        if len(best) >= 3 and ts[-1] - ts[0] >= self.min_span_s:
            var = sum((t - mean_t) ** 2 for t in ts)
            if var > 0:
                skew = sum((t - mean_t) * (o - mean_off) for t, o in zip(ts, offsets)) / var
                skew = max(-MAX_SKEW, min(MAX_SKEW, skew))
        self.skew = skew
        self.t_ref = t_ref
        self.offset = mean_off + skew * (t_ref - mean_t)
        self.converged = len(samples) >= self.min_samples

    def offset_at(self, t_local: float) -> float:
        """local - server (seconds) at local time t_local."""
        return self.offset + self.skew * (t_local - self.t_ref)

    def local_time(self, ticks: int) -> float:
        """Server HPC ticks to local monotonic seconds (meaningful once `converged`)."""
        server = ticks / self.hpc_frequency if self.hpc_frequency else 0.0
        # Evaluate the offset at the approximate local time; skew is tiny, one step is exact enough.
        return server + self.offset_at(server + self.offset)

    @property
    def samples(self) -> int:
        """Exchanges in the current window."""
        return len(self._samples)
