"""The dashboard's Zenoh side: telemetry in (polled), operator requests and e-stops out, for one blimp or a fleet.

One blimp (`blimp_id` given) or every blimp whose telemetry arrives (`blimp_id=None`: one subscriber on
`blimp/*/telemetry`), behind the same calls: `payloads()` gives (blimp id, payload) pairs, and the publishers
take the blimp they are for. One blimp's telemetry is a ring of one (the view shows only the newest); a fleet's
a FIFO of bounded size, so that no blimp's message overwrites another's.

No callback subscribers: the render loop polls, so there is no extra Python thread and nothing that could keep
the interpreter alive at exit. The e-stop publishers use REAL_TIME priority and BLOCK congestion control: a
dropped e-stop is worse than a view that freezes for a moment while the link drains. A blimp's publishers are
declared when it is first seen (one blimp's: at once), so "e-stop all" reaches every blimp this dashboard has
seen, which is every blimp flying (each publishes telemetry at 10-20 Hz from its first tick).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import zenoh
from zenoh.handlers import FifoChannel, RingChannel

from firmware_bridge.shared.keys import blimp_keys, fleet_telemetry
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.wire import EStopSource, encode_estop
from groundstation.records import OperatorAction, OperatorRequest

FIFO_DEPTH = 512  # 16 blimps x 20 Hz between two polls of a stalled view, with room


@dataclass(frozen=True)
class Sent:
    """What one key press put on the wire."""

    key: str
    seq: int
    matched: bool  # a subscriber was known for the key when it was sent (False: probably nobody heard it)


@dataclass(frozen=True)
class _Publishers:
    estop: zenoh.Publisher
    operator: zenoh.Publisher


class DashboardLink:
    """Subscriber and publishers of a dashboard on an open session (the caller owns and closes the session)."""

    def __init__(self, session: zenoh.Session, link: LinkSettings, blimp_id: str | None = None) -> None:
        self.session = session
        self.link = link
        # The ACLs name these very expressions (firmware_bridge.shared.acl): Zenoh passes a declaration only under
        # a rule that includes it, so rules naming blimp/01/telemetry, ... alone would drop the wildcard silently.
        self.telemetry_key = fleet_telemetry(link) if blimp_id is None else blimp_keys(link, blimp_id).telemetry
        # The pid tells two dashboards (or a restarted one, whose seq starts again at 1) apart at the receiver.
        self.source = f"dashboard:{os.getpid()}"
        if blimp_id is None:
            self._telemetry = session.declare_subscriber(self.telemetry_key, FifoChannel(FIFO_DEPTH))
        else:
            self._telemetry = session.declare_subscriber(self.telemetry_key, RingChannel(1))
        self._publishers: dict[str, _Publishers] = {}
        self._operator_seq = 0
        self._estop_seq = 0
        if blimp_id is not None:
            self.know(blimp_id)

    def payloads(self, limit: int = FIFO_DEPTH) -> list[tuple[str, bytes]]:
        """Every (blimp id, telemetry payload) waiting, oldest first (at most `limit`)."""
        out = []
        for _ in range(limit):
            sample = self._telemetry.try_recv()
            if sample is None:
                break
            parts = str(sample.key_expr).split("/")
            if len(parts) >= 3:
                out.append((parts[-2], sample.payload.to_bytes()))
        return out

    def know(self, blimp_id: str) -> None:
        """Declare blimp `blimp_id`'s e-stop and operator publishers (once)."""
        if blimp_id in self._publishers:
            return
        keys = blimp_keys(self.link, blimp_id)
        self._publishers[blimp_id] = _Publishers(
            estop=self.session.declare_publisher(keys.estop, priority=zenoh.Priority.REAL_TIME, express=True,
                                                 congestion_control=zenoh.CongestionControl.BLOCK),
            operator=self.session.declare_publisher(keys.operator, priority=zenoh.Priority.INTERACTIVE_HIGH,
                                                    express=True, congestion_control=zenoh.CongestionControl.BLOCK))

    def estop(self, blimp_id: str) -> Sent:
        """E-stop one blimp (its station latches an abort; its bridge cuts the fans on its own)."""
        self.know(blimp_id)
        self._estop_seq += 1
        publisher = self._publishers[blimp_id].estop
        publisher.put(encode_estop(source=EStopSource.DASHBOARD, reason=0, seq=self._estop_seq))
        return Sent(str(publisher.key_expr), self._estop_seq, _matching(publisher))

    def estop_all(self) -> list[Sent]:
        """E-stop every blimp seen (in id order)."""
        return [self.estop(blimp_id) for blimp_id in sorted(self._publishers)]

    def request(self, blimp_id: str, action: OperatorAction | str) -> Sent:
        """An operator request (arm, disarm, reset, land) to one blimp, with the next sequence number."""
        self.know(blimp_id)
        self._operator_seq += 1
        publisher = self._publishers[blimp_id].operator
        publisher.put(OperatorRequest(OperatorAction(action), self._operator_seq, self.source).to_wire())
        return Sent(str(publisher.key_expr), self._operator_seq, _matching(publisher))


def _matching(publisher: zenoh.Publisher) -> bool:
    # zenoh's stub types matching_status as bool; at run time it is a MatchingStatus whose `.matching` is the bool
    # (the object itself is always truthy).
    return publisher.matching_status.matching  # type: ignore[attr-defined]
