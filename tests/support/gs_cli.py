"""Running `groundstation` as a person would, and a free UDP port on 127.0.0.1 for it (the NatNet CLI tests)."""

from __future__ import annotations

import socket
import subprocess
import sys


def run(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    """`python -m groundstation ARGS`, its output captured as text."""
    return subprocess.run([sys.executable, "-m", "groundstation", *args], capture_output=True, text=True, timeout=timeout)


def free_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds now (bound, read, released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
