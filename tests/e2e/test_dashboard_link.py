"""The dashboard's link with real Zenoh sessions (a connected loopback pair): what one blimp's link and the fleet's
hear, and where their e-stops and requests go. The rest of the dashboard: tests/unit/test_dashboard.py."""

from __future__ import annotations

import pytest
from log_waits import wait_for

from firmware_bridge.shared.wire import EStopSource, decode_estop
from groundstation.dashboard.link import DashboardLink
from groundstation.records import OperatorAction, OperatorRequest, Telemetry

pytestmark = pytest.mark.e2e  # sockets on 127.0.0.1: not a unit test


def test_the_link_of_one_blimp_hears_only_it_and_the_fleets_every_blimp(zenoh_pair, insecure_link):
    """Real Zenoh sessions: a station publishes telemetry of blimps 01 and 02; a one-blimp link gets 01's only
    (the newest), a fleet link both; the one-blimp link's e-stop and request reach blimp 01's keys, numbered apart."""
    station, dashboard = zenoh_pair
    estops, requests = [], []
    keep = [station.declare_subscriber("blimp/01/estop", lambda s: estops.append(s.payload.to_bytes())),
            station.declare_subscriber("blimp/01/operator/*", lambda s: requests.append(s.payload.to_bytes()))]
    one = DashboardLink(dashboard, insecure_link, "01", operator="alice")  # an operator's: its requests on its key
    fleet = DashboardLink(dashboard, insecure_link)
    assert (one.telemetry_key, fleet.telemetry_key) == ("blimp/01/telemetry", "blimp/*/telemetry")
    publishers = {b: station.declare_publisher(f"blimp/{b}/telemetry") for b in ("01", "02")}
    wait_for(lambda: all(p.matching_status.matching for p in publishers.values()))
    seen_one: list[tuple[str, bytes]] = []
    seen_fleet: list[tuple[str, bytes]] = []
    for seq in range(1, 4):
        for blimp_id, publisher in publishers.items():
            publisher.put(Telemetry(seq=seq, t=float(seq), blimp=blimp_id).to_wire())
    wait_for(lambda: seen_fleet.extend(fleet.payloads()) or len(seen_fleet) >= 6)
    seen_one.extend(one.payloads())
    assert {b for b, _ in seen_fleet} == {"01", "02"} and len(seen_fleet) == 6
    assert [b for b, _ in seen_one] == ["01"] and Telemetry.from_wire(seen_one[0][1]).seq == 3  # a ring of one

    def both_heard() -> bool:
        estop, arm = one.estop("01"), one.request("01", "arm")  # one of each per try: their numbers stay level
        return estop.matched and arm.matched

    wait_for(both_heard)
    first, second, arm = one.estop("01"), one.estop("01"), one.request("01", "arm")
    assert first.key == "blimp/01/estop" and arm.key == "blimp/01/operator/alice"
    assert second.seq == first.seq + 1 and arm.seq == first.seq  # each kind numbered on its own
    wait_for(lambda: estops and decode_estop(estops[-1]).seq == second.seq)
    wait_for(lambda: requests and OperatorRequest.from_wire(requests[-1]).seq == arm.seq)
    assert decode_estop(estops[-1]).source == EStopSource.DASHBOARD
    assert OperatorRequest.from_wire(requests[-1]).action == OperatorAction.ARM
    keep.clear()
