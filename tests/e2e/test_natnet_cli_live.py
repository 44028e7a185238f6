"""`groundstation natnet listen` against a running `groundstation emulate mocap`, both as a person would run them
(real processes, UDP on 127.0.0.1, multicast and unicast)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest


def run(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation", *args], capture_output=True, text=True, timeout=timeout)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.e2e
@pytest.mark.parametrize("transport", ["multicast", "unicast"])
def test_emulate_mocap_and_listen(transport):
    port, data_port = free_port(), free_port()
    flags = ["--unicast"] if transport == "unicast" else []
    server = subprocess.Popen([sys.executable, "-m", "groundstation", "emulate", "mocap", "--natnet", "4.2", "--rate", "240",
                               "--command-port", str(port), "--data-port", str(data_port), "--path", "hover",
                               "--duration", "6", *flags], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        banner = server.stdout.readline()
        assert "NatNet 4.2" in banner and f"127.0.0.1:{port}" in banner and "240 Hz" in banner, banner
        out = run("natnet", "listen", "--json", "--duration", "2.2", "--command-port", str(port), "--data-port",
                  str(data_port), *flags)
    finally:
        server.terminate()
        rest, err = server.communicate(timeout=10)
    assert out.returncode == 0, out.stderr
    last = json.loads(out.stdout.splitlines()[-1])
    assert last["version"] == "4.2" and last["server"]["multicast"] == (transport == "multicast")
    assert last["rate_hz"] == pytest.approx(240, rel=0.1)
    assert last["clock"]["converged"] and last["tracking_valid"] and last["counts"]["malformed"] == 0
    assert 3 < last["latency_ms"]["total"] < 30
    (rb,) = last["rigid_bodies"]
    assert rb["name"] == "blimp" and rb["position_ned"] == pytest.approx([0.0, 0.0, -1.0], abs=5e-3)
    assert server.returncode == 0 and "sent" in rest, err
