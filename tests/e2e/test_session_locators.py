"""`own_locators` on a session that holds a big fleet's declarations (real Zenoh sessions on 127.0.0.1).

The station reads its own listening endpoints from the Zenoh admin space once its links are declared. Asked for
`@/<zid>/**`, the admin space answers one reply per subscriber and token as well, and more than 256 of them (a
station of 32 blimps: 8 subscribers and a token each) never came back: `fly --blimps 32` hung there, printing
nothing. It asks for `@/<zid>/*` (the session's own entry) now.
"""

from __future__ import annotations

import time

import pytest
import zenoh

from firmware_bridge.shared.session import open_session, own_locators

pytestmark = pytest.mark.e2e


@pytest.mark.timeout(20, method="thread")  # a hang in Zenoh's native get: the thread method still ends it
def test_the_locators_of_a_session_with_a_32_blimp_fleets_declarations(insecure_link):
    session = open_session(listen=["tcp/127.0.0.1:0"], link=insecure_link, admin=True)
    try:
        declared = [session.declare_subscriber(f"blimp/{i:02d}/k{j}", zenoh.handlers.RingChannel(4))
                    for i in range(32) for j in range(8)]
        declared += [session.liveliness().declare_token(f"blimp/{i:02d}/alive") for i in range(32)]
        t0 = time.monotonic()
        locators = own_locators(session)
        assert time.monotonic() - t0 < 2.0
        assert len(locators) == 1 and locators[0].startswith("tcp/127.0.0.1:") and not locators[0].endswith(":0")
    finally:
        session.close()
