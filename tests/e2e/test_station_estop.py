"""The station's link takes an e-stop as the bridge does (firmware_bridge/bridge.py `_on_estop`): any put on the
blimp's e-stop key, decodable or not; a DELETE on it is no e-stop. One Zenoh session without sockets: its publishers
reach the link's subscribers, in the order they were sent."""

from __future__ import annotations

import time

import pytest

from firmware_bridge.shared import wire
from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.typed_config import with_updates
from groundstation.config import SystemConfig
from groundstation.flight.link import GroundLink

pytestmark = pytest.mark.e2e


def test_a_put_is_an_e_stop_decodable_or_not_and_a_delete_is_none(zenoh_local):
    config = with_updates(SystemConfig(), {"link": {"security": "insecure"}})
    key = blimp_keys(config.link, config.blimp.id).estop
    with GroundLink(config, session=zenoh_local) as link:
        zenoh_local.delete(key)  # before the two puts: it has arrived (and been judged) once they have
        zenoh_local.put(key, b"\x01garbage")
        zenoh_local.put(key, wire.encode_estop(wire.EStopSource.OPERATOR, 3))
        found: list[str] = []
        deadline = time.monotonic() + 5.0
        while len(found) < 2 and time.monotonic() < deadline:  # Zenoh delivers to the rings on its own threads
            found += link.poll(time.monotonic()).estops
            time.sleep(0.01)
        found += link.poll(time.monotonic()).estops
    assert found == ["undecodable message", "operator"]
    assert link.counters.estops == 2
