"""Several stations, one fleet: this station's blimps' states out to the others, theirs in, as neighbours.

`FleetShare` is the Flight's neighbour source for the blimps other stations fly (fleet.shard):
- **in the tick** only `neighbours()`: each remote blimp's newest state judged against the newest Motive frame this
  station has read (groundstation.control.remote_neighbours: pure arithmetic, no I/O);
- **after the tick** (loop.call_soon, never inside it) `service(...)`: the subscribers' RingChannels drained with
  try_recv (no Python callback thread: nothing of ours competes with the tick for the GIL) and, at
  fleet.sharing.rate_hz, this station's blimps' states put on blimp/<id>/fleet/state.
The keys are ACL-guarded as commands are (firmware_bridge.shared.acl: only the `groundstation` certificate may put
them; viewers may read). A neighbour that becomes lost (or comes back) is reported once through `on_change`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import zenoh
from zenoh.handlers import RingChannel

from firmware_bridge.shared.keys import blimp_keys
from groundstation.config import SystemConfig
from groundstation.control.remote_neighbours import Judged, RemoteState, decode_state, encode_state, judge
from groundstation.control.separation import Neighbour
from groundstation.natnet.samples import MocapSample
from groundstation.realtime.latency_histogram import LatencyHistogram

PlainState = tuple[str, Sequence[float], Sequence[float]]  # (id, position NED, velocity NED): plain_neighbour's


class FleetShare:
    """Publishers for `own` blimps, subscribers for `remote` ones, on the station's session (undeclared by `close`,
    the session stays its owner's). `own[i]` is the blimp of the mocap source's body i."""

    def __init__(self, config: SystemConfig, session: zenoh.Session, own: Sequence[str], remote: Sequence[str]) -> None:
        self.settings = config.fleet.sharing
        self.command_timeout_s = config.bridge.command_timeout_s
        self.own = list(own)
        self._bodies = {b: i for i, b in enumerate(self.own)}  # own blimp -> its mocap body
        self.remote = list(remote)
        self._publishers = {b: session.declare_publisher(blimp_keys(config.link, b).state, priority=zenoh.Priority.DATA,
                                                         congestion_control=zenoh.CongestionControl.DROP)
                            for b in self.own}
        self._subscribers = {b: session.declare_subscriber(blimp_keys(config.link, b).state, RingChannel(8))
                             for b in self.remote}
        self.latest: dict[str, RemoteState] = {}
        self.now_timestamp = -math.inf  # Motive's clock of the newest frame read
        self._frames: dict[int, tuple[float, int]] = {}  # own body -> (timestamp, frame) of its newest sample
        self._lost: dict[str, bool] = {}
        self._next_put = -math.inf
        self.on_change: Callable[[str], None] | None = None  # a neighbour lost or back: why, in words
        self.counts = {"published": 0, "received": 0, "malformed": 0, "lost": 0}  # lost: judged states past stale_s
        self.ages = LatencyHistogram()  # how old each judged state was (us)

    def observe(self, sample: MocapSample) -> None:
        """Every accepted mocap sample: Motive's clock now, and the frame each own blimp's estimate comes from."""
        if sample.timestamp > self.now_timestamp:
            self.now_timestamp = sample.timestamp
        self._frames[sample.body] = (sample.timestamp, sample.frame_number)

    def neighbours(self) -> list[Neighbour]:
        """The remote blimps for this tick's barriers (none until a state has arrived)."""
        out = []
        for state in self.latest.values():
            judged = judge(state, self.now_timestamp, self.settings, self.command_timeout_s)
            self.ages.record(int(judged.age_s * 1e6))
            self.counts["lost"] += judged.lost
            self._note(judged)
            out.append(judged.neighbour)
        return out

    def _note(self, judged: Judged) -> None:
        nid = judged.neighbour.id
        if self._lost.get(nid, False) == judged.lost:
            return
        self._lost[nid] = judged.lost
        if self.on_change is not None:
            if judged.lost:
                self.on_change(f"neighbour {nid} lost: its state is {judged.age_s:.2f} s old (fleet.sharing.stale_s "
                               f"{self.settings.stale_s:g} s); held at NED {_fmt(judged.neighbour.position)} with "
                               f"{judged.neighbour.margin_m:.2f} m margin")
            else:
                self.on_change(f"neighbour {nid} back: its state is {judged.age_s:.2f} s old")

    def service(self, now: float, states: Sequence[PlainState]) -> None:
        """After a tick: take the states that arrived, and put this station's (`states`: this tick's estimates of
        own blimps, as the Flight hands them to its barriers) when fleet.sharing.rate_hz says so."""
        for blimp, sub in self._subscribers.items():
            while (sample := sub.try_recv()) is not None:
                state = decode_state(blimp, bytes(sample.payload))
                if state is None:
                    self.counts["malformed"] += 1
                elif blimp not in self.latest or state.timestamp >= self.latest[blimp].timestamp:
                    self.latest[blimp] = state
                    self.counts["received"] += 1
        if now < self._next_put:
            return
        self._next_put = max(self._next_put + 1.0 / self.settings.rate_hz, now)
        for blimp, p, v in states:
            body = self._bodies.get(blimp)
            if body is None or body not in self._frames:
                continue
            timestamp, frame = self._frames[body]
            self._publishers[blimp].put(encode_state(timestamp, frame, tuple(p), tuple(v)))
            self.counts["published"] += 1

    def summary(self) -> str:
        """One line for the end of a flight: what went out and in, and how old the states were when judged."""
        n = self.ages.total
        ages = "no states judged"
        if n:
            q = self.ages.percentiles((50.0, 99.0))
            ages = f"state age p50 {q[50.0] // 1000} ms, p99 {q[99.0] // 1000} ms, lost {self.counts['lost']} of {n} judged"
        return (f"fleet share: {self.counts['published']} states put, {self.counts['received']} taken "
                f"({self.counts['malformed']} malformed) from {', '.join(self.remote)}; {ages}")

    def close(self) -> None:
        """Undeclare every key (the session may be closed already: nothing is left to undeclare then)."""
        entities: list[Any] = [*self._publishers.values(), *self._subscribers.values()]
        for entity in entities:
            try:
                entity.undeclare()
            except Exception:
                pass
        self._publishers.clear()
        self._subscribers.clear()


def _fmt(v: Sequence[float] | Any) -> str:
    return "[" + ", ".join(f"{float(c):.2f}" for c in v) + "]"
