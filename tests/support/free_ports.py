"""Free loopback ports for tests that bind real sockets: the kernel picks one, the socket is closed, the number
is handed on (another process may take it meanwhile; the tests that need certainty bind port 0 themselves)."""

from __future__ import annotations

import socket


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that was free just now (UDP by default: NatNet's)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free just now (a Zenoh endpoint nobody listens on yet)."""
    return free_port(socket.SOCK_STREAM)
