"""The dashboard's Zenoh side: telemetry in (a ring of one, polled), operator requests and e-stops out.

A dashboard is a viewer (the `dashboard` certificate: telemetry and e-stop) unless `dashboard.operator` names an
operator: then its session is `operator-<name>` and its requests go on blimp/<id>/operator/<name>, the one key the
ACLs let that certificate put, so the station knows who asked. A viewer declares no request publisher at all: its
arm, disarm, reset and land keys say "operators only" (`NotAnOperator`) and nothing is sent.

No callback subscribers: the render loop polls `latest_payload()`, so there is no extra Python thread and nothing
that could keep the interpreter alive at exit. The e-stop publisher uses REAL_TIME priority and BLOCK congestion
control: a dropped e-stop is worse than a view that freezes for a moment while the link drains.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import zenoh
from zenoh.handlers import RingChannel

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import DASHBOARD, operator_role
from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.wire import EStopSource, encode_estop
from groundstation.records import OperatorAction, OperatorRequest


class NotAnOperator(PermissionError):
    """An operator request from a viewer's dashboard: refused here, nothing is sent."""

    def __init__(self, action: str) -> None:
        super().__init__(f"{action} is for operators; this dashboard is a viewer (telemetry and e-stop). An operator "
                         "runs it with --operator NAME (the certificate operator-NAME, `groundstation pki add-operator`)")


def dashboard_role(operator: str | None) -> str:
    """The role a dashboard's session opens as: operator-<name>, or the viewer `dashboard`."""
    return DASHBOARD if operator is None else operator_role(operator)


def open_dashboard_session(config: Any, endpoints: Sequence[str], blimps: Sequence[str] = ()) -> zenoh.Session:
    """A dashboard's (or the Foxglove view's) session as `dashboard_role(config.dashboard.operator)`, with the
    viewer's ACL for `blimps` (empty: every blimp); the caller closes it."""
    return open_session(connect=list(endpoints), link=config.link, role=dashboard_role(config.dashboard.operator),
                        blimps=blimps)


def declare_requests(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """The publisher of an operator's requests on `key`."""
    return session.declare_publisher(key, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                                     congestion_control=zenoh.CongestionControl.BLOCK)


@dataclass(frozen=True)
class Sent:
    """What one key press put on the wire."""

    key: str
    seq: int
    matched: bool  # a subscriber was known for the key when it was sent (False: probably nobody heard it)


class DashboardLink:
    """Subscriber and publishers of one dashboard on an open session (the caller owns and closes the session)."""

    def __init__(self, session: zenoh.Session, link: LinkSettings, blimp_id: str, operator: str | None = None) -> None:
        """`operator`: the operator's name (dashboard.operator) or None for a viewer."""
        keys = blimp_keys(link, blimp_id)
        self.operator = operator
        self.telemetry_key, self.estop_key = keys.telemetry, keys.estop
        self.operator_key = None if operator is None else keys.operator_request(operator)
        # The pid tells two dashboards (or a restarted one, whose seq starts again at 1) apart at the receiver; who
        # asked is what the key says (the ACL checked the certificate), this is only a hint.
        self.source = f"{dashboard_role(operator)}:{os.getpid()}"
        self._telemetry = session.declare_subscriber(self.telemetry_key, RingChannel(1))
        self._operator = None if self.operator_key is None else declare_requests(session, self.operator_key)
        self._estop = session.declare_publisher(
            self.estop_key, priority=zenoh.Priority.REAL_TIME, express=True,
            congestion_control=zenoh.CongestionControl.BLOCK)
        self._operator_seq = 0
        self._estop_seq = 0

    def latest_payload(self) -> bytes | None:
        """The newest telemetry payload since the last call, or None (older ones were overwritten in the ring)."""
        sample = self._telemetry.try_recv()
        return None if sample is None else sample.payload.to_bytes()

    @property
    def may_operate(self) -> bool:
        """True for an operator's dashboard; a viewer's sends e-stops only."""
        return self._operator is not None

    def request(self, action: OperatorAction | str) -> Sent:
        """Publish an operator request (arm, disarm, reset, land) with the next sequence number; `NotAnOperator`
        from a viewer's dashboard (nothing is sent)."""
        if self._operator is None or self.operator_key is None:
            raise NotAnOperator(str(action))
        self._operator_seq += 1
        self._operator.put(OperatorRequest(OperatorAction(action), self._operator_seq, self.source).to_wire())
        # zenoh's stub types matching_status as bool; at run time it is a MatchingStatus whose `.matching` is the bool
        # (the object itself is always truthy).
        matching = self._operator.matching_status.matching  # type: ignore[attr-defined]
        return Sent(self.operator_key, self._operator_seq, matching)

    def estop(self) -> Sent:
        """Publish an e-stop (the ground station latches an abort; the bridge cuts the fans on its own)."""
        self._estop_seq += 1
        self._estop.put(encode_estop(source=EStopSource.DASHBOARD, reason=0, seq=self._estop_seq))
        matching = self._estop.matching_status.matching  # type: ignore[attr-defined]  # stub says bool: see request()
        return Sent(self.estop_key, self._estop_seq, matching)
