"""Closing a session whose QUIC peer was killed (real Zenoh sessions with the lab's mutual TLS, on 127.0.0.1).

Nothing resets a UDP flow, so a killed peer leaves the connect endpoint's reconnect in its opening handshake, and
`close()` waits for that to time out: with Zenoh's default (10 s) the emulator hung 10.9 s after the station was
killed mid-flight (every process that connects to a vanished peer does: a station whose bridge died, a dashboard).
`link.open_timeout_ms` bounds it (docs/link.md).
"""

from __future__ import annotations

import dataclasses
import signal
import socket
import subprocess
import sys
import time

import pytest
import yaml

from firmware_bridge.shared.security import EMULATOR, GROUNDSTATION
from firmware_bridge.shared.session import open_session

pytestmark = pytest.mark.e2e

LISTENER = """
import sys, time, yaml
from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
link = build(LinkSettings, yaml.safe_load(sys.stdin.read()))
s = open_session(listen=[sys.argv[1]], link=link, role=sys.argv[2], blimps=["01"])
print("up", flush=True)
time.sleep(120)
"""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(60, method="thread")
def test_a_session_whose_quic_peer_was_killed_closes_within_the_open_timeout(lab_pki):
    link = dataclasses.replace(lab_pki.link, open_timeout_ms=500)
    endpoint = f"quic/127.0.0.1:{free_udp_port()}"
    overlay = yaml.safe_load(lab_pki.overlay.read_text())["link"]
    overlay["open_timeout_ms"] = link.open_timeout_ms
    station = subprocess.Popen([sys.executable, "-c", LISTENER, endpoint, GROUNDSTATION], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    try:
        station.stdin.write(yaml.safe_dump(overlay))
        station.stdin.close()
        assert station.stdout.readline().strip() == "up"
        session = open_session(connect=[endpoint], link=link, role=EMULATOR, blimps=["01"])
        try:
            deadline = time.monotonic() + 10
            while not list(session.info.peers_zid()) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert list(session.info.peers_zid()), "never connected"
            station.send_signal(signal.SIGKILL)
            station.wait()
            time.sleep(1.0)  # the lease (1 s) ends the link; the reconnect is now in its handshake
        finally:
            t0 = time.monotonic()
            session.close()
            took = time.monotonic() - t0
        assert took < 0.5 + 1.5, took  # measured 0.26 s (with the 10 s default: 7.8-9.8 s)
    finally:
        station.kill()
        station.wait()
