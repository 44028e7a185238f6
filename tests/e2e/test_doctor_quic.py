"""The doctor's endpoint check against a real Zenoh QUIC listener (mutual TLS, the lab PKI) on 127.0.0.1: the
bridge's quic/ endpoint answers the version-negotiation probe (and no session is opened by it), our listen port held
by it is seen as in use, and once the session is closed the same endpoint is refused."""

from __future__ import annotations

import pytest

from firmware_bridge.shared.session import open_session, own_locators
from groundstation.doctor.link_checks import EndpointsCheck
from groundstation.doctor.result import Level

pytestmark = pytest.mark.e2e


def test_a_zenoh_quic_listener_answers_the_doctors_probe(lab_pki):
    bridge = open_session(listen=["quic/127.0.0.1:0"], link=lab_pki.link, admin=True, role="bridge-01", blimps=["01"])
    try:
        (endpoint,) = [e for e in own_locators(bridge) if e.startswith("quic/")]
        r = EndpointsCheck([endpoint]).run()
        assert r.level == Level.OK and "answers (QUIC version negotiation" in r.detail, r.detail
        assert not bridge.info.peers_zid()  # the probe opened no session
        r = EndpointsCheck([endpoint], [endpoint]).run()
        assert r.level == Level.FAIL and f"listen {endpoint}: already in use" in r.detail
    finally:
        bridge.close()
    r = EndpointsCheck([endpoint]).run()
    assert r.level == Level.FAIL and "connection refused" in r.detail
