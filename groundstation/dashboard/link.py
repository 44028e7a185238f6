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

A dashboard is a viewer (the `dashboard` certificate: telemetry and e-stop) unless `dashboard.operator` names an
operator: then its session is `operator-<name>` and its requests go on blimp/<id>/operator/<name>, the one key the
ACLs let that certificate put, so the station knows who asked. A viewer declares no request publisher at all: its
arm, disarm, reset and land keys say "operators only" (`NotAnOperator`) and nothing is sent.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import zenoh
from zenoh.handlers import FifoChannel, RingChannel

from firmware_bridge.shared.keys import blimp_keys, fleet_telemetry
from firmware_bridge.shared.security import DASHBOARD, operator_role
from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.wire import EStopSource, encode_estop
from groundstation.records import OperatorAction, OperatorRequest

FIFO_DEPTH = 512  # 16 blimps x 20 Hz between two polls of a stalled view, with room


class NotAnOperator(PermissionError):
    """An operator request from a viewer's dashboard: refused here, nothing is sent."""

    def __init__(self, action: str) -> None:
        super().__init__(f"{action} is for operators; this dashboard is a viewer (telemetry and e-stop). An operator "
                         "runs it with --operator NAME (the certificate operator-NAME, `groundstation pki add-operator`)")


def dashboard_role(operator: str | None) -> str:
    """The role a dashboard's session opens as: operator-<name>, or the viewer `dashboard`."""
    return DASHBOARD if operator is None else operator_role(operator)


def open_dashboard_session(config: Any, endpoints: Sequence[str], blimps: Sequence[str] = ()) -> zenoh.Session:
    """A dashboard's session as `dashboard_role(config.dashboard.operator)`, with the viewer's ACL for `blimps`
    (empty: every blimp); the caller closes it."""
    return open_session(connect=list(endpoints), link=config.link, role=dashboard_role(config.dashboard.operator),
                        blimps=blimps)


@dataclass(frozen=True)
class Sent:
    """What one key press put on the wire."""

    key: str
    seq: int
    matched: bool  # a subscriber was known for the key when it was sent (False: probably nobody heard it)


@dataclass(frozen=True)
class _Publishers:
    estop: zenoh.Publisher
    operator: zenoh.Publisher | None  # None: a viewer's


class DashboardLink:
    """Subscriber and publishers of a dashboard on an open session (the caller owns and closes the session)."""

    def __init__(self, session: zenoh.Session, link: LinkSettings, blimp_id: str | None = None,
                 operator: str | None = None) -> None:
        """`operator`: the operator's name (dashboard.operator), or None for a viewer."""
        self.session = session
        self.link = link
        self.operator = operator
        # The ACLs name these very expressions (firmware_bridge.shared.acl): Zenoh passes a declaration only under
        # a rule that includes it, so rules naming blimp/01/telemetry, ... alone would drop the wildcard silently.
        self.telemetry_key = fleet_telemetry(link) if blimp_id is None else blimp_keys(link, blimp_id).telemetry
        # The pid tells two dashboards (or a restarted one, whose seq starts again at 1) apart at the receiver; who
        # asked is what the key says (the ACL checked the certificate): this is only a hint.
        self.source = f"{dashboard_role(operator)}:{os.getpid()}"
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

    @property
    def may_operate(self) -> bool:
        """True for an operator's dashboard; a viewer's sends e-stops only."""
        return self.operator is not None

    def know(self, blimp_id: str) -> None:
        """Declare blimp `blimp_id`'s e-stop and (an operator's) request publishers (once)."""
        if blimp_id in self._publishers:
            return
        keys = blimp_keys(self.link, blimp_id)
        requests = None
        if self.operator is not None:
            requests = self.session.declare_publisher(keys.operator_request(self.operator),
                                                      priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
        self._publishers[blimp_id] = _Publishers(
            estop=self.session.declare_publisher(keys.estop, priority=zenoh.Priority.REAL_TIME, express=True,
                                                 congestion_control=zenoh.CongestionControl.BLOCK),
            operator=requests)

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
        """An operator request (arm, disarm, reset, land) to one blimp, with the next sequence number;
        `NotAnOperator` from a viewer's dashboard (nothing is sent)."""
        self.know(blimp_id)
        publisher = self._publishers[blimp_id].operator
        if publisher is None:
            raise NotAnOperator(str(action))
        self._operator_seq += 1
        publisher.put(OperatorRequest(OperatorAction(action), self._operator_seq, self.source).to_wire())
        return Sent(str(publisher.key_expr), self._operator_seq, _matching(publisher))


def _matching(publisher: zenoh.Publisher) -> bool:
    # zenoh's stub types matching_status as bool; at run time it is a MatchingStatus whose `.matching` is the bool
    # (the object itself is always truthy).
    return publisher.matching_status.matching  # type: ignore[attr-defined]
