"""Is a QUIC server listening at host:port? A UDP port cannot be probed by a connect, so the doctor asks QUIC itself.

It sends one 1200-byte datagram (the least a client's first datagram may be) holding a long-header packet of a
version no server speaks (0x1a2a3a4a: of the form 0x?a?a?a?a that RFC 9000 section 15 reserves to force version
negotiation). A QUIC server (Zenoh's quinn) answers with a Version Negotiation packet (version 0, our connection ids
swapped back, the versions it speaks: RFC 9000 section 17.2.1) and opens no connection, no TLS, no Zenoh session;
a host with nothing on that port answers with an ICMP port unreachable (ConnectionRefusedError here); silence is a
host that is off, a wrong address, or a network that drops UDP (then tls/ endpoints are the fallback).
"""

from __future__ import annotations

import os
import socket
import time

FORCE_NEGOTIATION = bytes.fromhex("1a2a3a4a")
MIN_INITIAL_DATAGRAM = 1200
LONG_HEADER = 0xC0  # header form 1 and the fixed bit


class NotQuic(OSError):
    """Something answered on the UDP port, but not with a Version Negotiation packet."""


def probe_quic(host: str, port: int, timeout_s: float) -> float:
    """Milliseconds until the server at host:port answered with a Version Negotiation packet. Raises
    ConnectionRefusedError (nothing listens there), TimeoutError (no answer), NotQuic, or another OSError."""
    dcid, scid = os.urandom(8), os.urandom(8)
    packet = bytes([LONG_HEADER]) + FORCE_NEGOTIATION + bytes([len(dcid)]) + dcid + bytes([len(scid)]) + scid
    packet += bytes(MIN_INITIAL_DATAGRAM - len(packet))
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.connect((host, port))
        t0 = time.monotonic()
        sock.send(packet)
        reply = sock.recv(2048)
        elapsed_ms = (time.monotonic() - t0) * 1e3
    # Version Negotiation: long header, version 0, then our source id as its destination id.
    if len(reply) < 7 or not reply[0] & 0x80 or reply[1:5] != bytes(4) or reply[6:6 + reply[5]] != scid:
        raise NotQuic(f"a {len(reply)}-byte reply that is not a QUIC version negotiation")
    return elapsed_ms
