"""Latency histograms for the control tick: HdrHistogram layout and V2 "histoblob" encoding, with a fast record path.

Values are integer microseconds (1 us resolution up to 2 ms, 3 significant digits above, up to 60 s).
Storage, merging and the V2 base64 encoding are `hdrhistogram` (`hdrh.histogram.HdrHistogram`), so a flight log
stores blobs any HdrHistogram implementation (Java, C, Rust, Python) decodes. Two things are done here instead:

* `record` computes the bucket index inline and increments the counts array directly: 0.3 us instead of
  `HdrHistogram.record_value`'s 1.5 us (three method calls and a pure-Python count-leading-zeros), which matters
  with four or five records per control tick.
* percentiles come from a zero-copy numpy view of the same counts (cumulative sum + search, ~30 us) instead of
  `get_value_at_percentile`'s Python scan over 17 000 buckets (~2 ms per percentile), so a telemetry snapshot at
  20 Hz costs nothing noticeable on the control loop's thread.

Both produce exactly what hdrhistogram itself would (tests/unit/test_loop.py checks the indices, the percentiles and
the round trip against the library).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from functools import lru_cache

import numpy as np
from hdrh.histogram import HdrHistogram

LOWEST_US = 1
HIGHEST_US = 60_000_000
SIGNIFICANT_FIGURES = 3

REPORT_PERCENTILES = (50.0, 90.0, 99.0, 99.9)


@lru_cache(maxsize=8)
def _bucket_values(counts_len: int, unit_magnitude: int, half_count_magnitude: int) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) equivalent value of every counts index, as HdrHistogram defines them (vectorised)."""
    half_count = 1 << half_count_magnitude
    index = np.arange(counts_len, dtype=np.int64)
    bucket = (index >> half_count_magnitude) - 1
    sub_bucket = (index & (half_count - 1)) + half_count
    first = bucket < 0
    sub_bucket[first] -= half_count
    bucket[first] = 0
    lowest = sub_bucket << (bucket + unit_magnitude)
    highest = lowest + (np.int64(1) << (bucket + unit_magnitude)) - 1
    lowest.setflags(write=False)
    highest.setflags(write=False)
    return lowest, highest


class LatencyHistogram:
    """An HdrHistogram of integer microseconds with an inlined `record` and numpy percentiles."""

    __slots__ = (
        "_counts",
        "_half_count",
        "_half_mag",
        "_hdr",
        "_highest",
        "_highest_values",
        "_lowest_values",
        "_mask",
        "_max_raw",
        "_min_raw",
        "_shift",
        "_unit",
        "_view",
        "overflows",
        "total",
        "underflows",
    )

    def __init__(self, highest_us: int = HIGHEST_US, significant_figures: int = SIGNIFICANT_FIGURES,
                 *, _hdr: HdrHistogram | None = None) -> None:
        hdr = _hdr if _hdr is not None else HdrHistogram(LOWEST_US, highest_us, significant_figures)
        self._hdr = hdr
        self._counts = hdr.counts
        # Zero-copy view: the ctypes counts are what hdrh encodes, the view is what numpy sums.
        self._view = np.frombuffer(hdr.counts, dtype=np.uint64)
        self._mask = hdr.sub_bucket_mask
        self._unit = hdr.unit_magnitude
        self._half_mag = hdr.sub_bucket_half_count_magnitude
        self._half_count = hdr.sub_bucket_half_count
        self._shift = hdr.unit_magnitude + hdr.sub_bucket_half_count_magnitude + 1
        self._lowest_values, self._highest_values = _bucket_values(hdr.counts_len, self._unit, self._half_mag)
        # The largest value whose bucket is inside the counts array.
        self._highest = int(self._highest_values[-1])
        self.total = int(hdr.total_count)
        # Exact extremes of what was recorded; reported as their buckets' values, as HdrHistogram does.
        self._max_raw = int(hdr.max_value)
        self._min_raw = int(hdr.min_value) if self.total else sys.maxsize
        self.underflows = 0
        self.overflows = 0

    # ------------------------------------------------------------------ hot path
    def record(self, value_us: int) -> None:
        """Count one value (integer microseconds). Negative values count as 0, values beyond the range as the top."""
        if value_us < 0:
            value_us = 0
            self.underflows += 1
        elif value_us > self._highest:
            value_us = self._highest
            self.overflows += 1
        bucket = (value_us | self._mask).bit_length() - self._shift
        self._counts[((bucket + 1) << self._half_mag) + (value_us >> (bucket + self._unit)) - self._half_count] += 1
        self.total += 1
        if value_us > self._max_raw:
            self._max_raw = value_us
        if value_us < self._min_raw:
            self._min_raw = value_us

    # ------------------------------------------------------------------ queries
    def max(self) -> int:
        """Largest value recorded (the highest value of its bucket, as HdrHistogram reports it); 0 when empty."""
        return int(self._highest_values[self._index_of(self._max_raw)]) if self.total else 0

    def min(self) -> int:
        """Smallest value recorded (the lowest value of its bucket); 0 when empty."""
        return int(self._lowest_values[self._index_of(self._min_raw)]) if self.total else 0

    def counts(self) -> np.ndarray:
        """The counts per bucket (a read-only view; copy it to keep a snapshot)."""
        view = self._view.view()
        view.setflags(write=False)
        return view

    def percentiles(self, percentiles: Iterable[float] = REPORT_PERCENTILES, counts: np.ndarray | None = None) -> dict[float, int]:
        """Value at each percentile (HdrHistogram semantics: the highest value equivalent to the bucket reached).

        `counts` lets the caller ask about a difference of two count arrays (an interval) with the same layout.
        """
        wanted = list(percentiles)
        counts = self._view if counts is None else counts
        top = self._index_of(self._max_raw) + 1 if counts is self._view and self.total else len(counts)
        cumulative = np.cumsum(counts[:top])
        total = int(cumulative[-1]) if len(cumulative) else 0
        if total == 0:
            return dict.fromkeys(wanted, 0)
        # Same target rule as HdrHistogram.get_target_count_at_percentile: round half up, at least 1.
        targets = [max(int(min(p, 100.0) * total / 100 + 0.5), 1) for p in wanted]
        where = np.searchsorted(cumulative, targets, side="left")
        return {p: int(self._highest_values[i] if p > 0 else self._lowest_values[i]) for p, i in zip(wanted, where)}

    def mean(self) -> float:
        """Mean of the recorded values (bucket midpoints), 0 when empty."""
        if not self.total:
            return 0.0
        mid = (self._lowest_values + self._highest_values + 1) / 2.0
        return float(np.dot(self._view.astype(np.float64), mid) / self.total)

    def summary(self) -> dict[str, float | int]:
        """count, min, mean, p50, p90, p99, p99.9 and max, in microseconds."""
        out: dict[str, float | int] = {"count": self.total, "min": self.min(), "mean": round(self.mean(), 1)}
        for p, value in self.percentiles(REPORT_PERCENTILES).items():
            out[_percentile_key(p)] = value
        out["max"] = self.max()
        return out

    def _index_of(self, value_us: int) -> int:
        bucket = (value_us | self._mask).bit_length() - self._shift
        return ((bucket + 1) << self._half_mag) + (value_us >> (bucket + self._unit)) - self._half_count

    # ------------------------------------------------------------------ merge, encode
    def add(self, other: LatencyHistogram) -> None:
        """Add another histogram's counts into this one (same layout required, e.g. two flights' lateness)."""
        if len(other._view) != len(self._view) or other._mask != self._mask or other._unit != self._unit:
            raise ValueError("histograms have different layouts (range or significant figures)")
        np.add(self._view, other._view, out=self._view)
        self.total += other.total
        self._max_raw = max(self._max_raw, other._max_raw)
        self._min_raw = min(self._min_raw, other._min_raw)
        self.underflows += other.underflows
        self.overflows += other.overflows

    def copy(self) -> LatencyHistogram:
        """An independent histogram with the same counts."""
        twin = LatencyHistogram(self._hdr.highest_trackable_value, self._hdr.significant_figures)
        twin.add(self)
        return twin

    def to_hdr(self) -> HdrHistogram:
        """The underlying hdrh histogram, with its totals brought up to date (it shares the counts)."""
        self._hdr.total_count = self.total
        self._hdr.max_value = self._max_raw if self.total else 0
        self._hdr.min_value = self._min_raw
        return self._hdr

    def encode(self) -> str:
        """HdrHistogram V2 compressed, base64 "histoblob" (ASCII), as stored in .hlog interval logs."""
        blob = self.to_hdr().encode()
        return blob.decode("ascii") if isinstance(blob, bytes) else blob

    @classmethod
    def decode(cls, blob: str | bytes) -> LatencyHistogram:
        """A histogram from a V2 histoblob (written by `encode` or any HdrHistogram implementation)."""
        hdr = HdrHistogram.decode(blob.encode("ascii") if isinstance(blob, str) else blob)
        if hdr.lowest_trackable_value != LOWEST_US:
            raise ValueError(f"expected a histogram of microseconds (lowest trackable 1), got {hdr.lowest_trackable_value}")
        return cls(_hdr=hdr)


class IntervalTracker:
    """What a histogram counted since the previous `take()`: HdrHistogram's interval histograms by count differences.

    Keeps a copy of the counts at the last call, so the recorder's hot path stays a single increment.
    """

    __slots__ = ("_baseline", "_baseline_total", "_hist")

    def __init__(self, hist: LatencyHistogram) -> None:
        self._hist = hist
        self._baseline = np.array(hist.counts(), copy=True)
        self._baseline_total = hist.total

    def take(self, percentiles: Iterable[float] = (99.0,)) -> dict[str, int]:
        """count, the requested percentiles (keys "p99", ...) and max over the interval; then start a new interval."""
        hist = self._hist
        wanted = list(percentiles)
        out: dict[str, int] = {"count": hist.total - self._baseline_total}
        if out["count"] == 0:
            out.update({_percentile_key(p): 0 for p in wanted})
            out["max"] = 0
            return out
        top = hist._index_of(hist._max_raw) + 1
        now = hist.counts()[:top]
        diff = now - self._baseline[:top]
        for p, value in hist.percentiles(wanted, counts=diff).items():
            out[_percentile_key(p)] = value
        out["max"] = int(hist._highest_values[np.flatnonzero(diff)[-1]])
        self._baseline[:top] = now
        self._baseline_total = hist.total
        return out


def _percentile_key(p: float) -> str:
    return f"p{p:g}"
