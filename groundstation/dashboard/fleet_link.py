"""The fleet dashboard's Zenoh side: every blimp's telemetry in (one wildcard subscriber, polled), e-stops and
operator requests out to one blimp or to all.

As the one-blimp DashboardLink: no callback subscriber (a FIFO of bounded size polled by the render loop) and
BLOCK congestion control on the e-stop (a dropped e-stop is worse than a view that stalls for a moment). The
publishers of a blimp are declared when its telemetry is first seen: "e-stop all" reaches every blimp this
dashboard has seen, which is every blimp flying (each publishes telemetry at 10-20 Hz from its first tick).
"""

from __future__ import annotations

import os

import zenoh
from zenoh.handlers import FifoChannel

from firmware_bridge.shared.keys import blimp_keys, fleet_telemetry
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.wire import EStopSource, encode_estop
from groundstation.dashboard.link import NotAnOperator, Sent, dashboard_role, declare_requests
from groundstation.records import OperatorAction, OperatorRequest

FIFO_DEPTH = 512  # 16 blimps x 20 Hz between two polls of a stalled view, with room


class FleetLink:
    """Subscriber and publishers of a fleet dashboard on an open session (the caller closes the session)."""

    def __init__(self, session: zenoh.Session, link: LinkSettings, operator: str | None = None) -> None:
        """`operator`: the operator's name (dashboard.operator) or None for a viewer (e-stops only)."""
        self.session = session
        self.link = link
        self.operator = operator
        self.prefix = link.key_prefix
        # The ACLs name this very expression (firmware_bridge.shared.acl): Zenoh passes a declaration only under a
        # rule that includes it, so rules naming blimp/01/telemetry, ... alone would drop this subscriber silently.
        self.telemetry_key = fleet_telemetry(link)
        self.source = f"{dashboard_role(operator)}:{os.getpid()}"
        self._telemetry = session.declare_subscriber(self.telemetry_key, FifoChannel(FIFO_DEPTH))
        self._operator: dict[str, zenoh.Publisher] = {}
        self._estop: dict[str, zenoh.Publisher] = {}
        self._seq = 0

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
        """Declare blimp `blimp_id`'s e-stop and (for an operator) request publishers (once)."""
        if blimp_id in self._estop:
            return
        keys = blimp_keys(self.link, blimp_id)
        self._estop[blimp_id] = self.session.declare_publisher(
            keys.estop, priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        if self.operator is not None:
            self._operator[blimp_id] = declare_requests(self.session, keys.operator_request(self.operator))

    @property
    def may_operate(self) -> bool:
        """True for an operator's dashboard; a viewer's sends e-stops only."""
        return self.operator is not None

    def estop(self, blimp_id: str) -> Sent:
        """E-stop one blimp."""
        self.know(blimp_id)
        self._seq += 1
        publisher = self._estop[blimp_id]
        publisher.put(encode_estop(source=EStopSource.DASHBOARD, reason=0, seq=self._seq))
        return Sent(str(publisher.key_expr), self._seq, publisher.matching_status.matching)  # type: ignore[attr-defined]

    def estop_all(self) -> list[Sent]:
        """E-stop every blimp seen (in id order)."""
        return [self.estop(blimp_id) for blimp_id in sorted(self._estop)]

    def request(self, blimp_id: str, action: OperatorAction | str) -> Sent:
        """An operator request (arm, disarm, reset, land) to one blimp; `NotAnOperator` from a viewer's dashboard."""
        if self.operator is None:
            raise NotAnOperator(str(action))
        self.know(blimp_id)
        self._seq += 1
        publisher = self._operator[blimp_id]
        publisher.put(OperatorRequest(OperatorAction(action), self._seq, self.source).to_wire())
        return Sent(str(publisher.key_expr), self._seq, publisher.matching_status.matching)  # type: ignore[attr-defined]
