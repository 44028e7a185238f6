"""Opening Zenoh sessions the same way in every process: no multicast scouting, explicit endpoints, mutual TLS and
access control by role (docs/security.md); peer to peer, or every process a client of the lab's router.

Rules this module encodes (see ../shared/reference/zenoh.md and ../shared/reference/zenoh-security.md):
- multicast scouting and gossip off: nothing on the LAN is touched that the config does not name;
- `link.topology: direct` (the default): peer mode, the station connects to each bridge, dashboards to the station.
  `link.topology: router`: every process but the router is a Zenoh *client* of the router at its connect endpoints.
  Zenoh 1.9 removed the router's brokering between peers (`routing/router/peers_failover_brokering`), so peers
  connected to one router, with gossip off, never hear of each other: only clients are routed. A client session
  opens only once the router answers (zenoh.open raises, or with `connect/timeout_ms: -1` blocks where no signal
  reaches Python), so `open_zenoh` tries for a second at a time, says once what it is waiting for, and gives up when
  asked to stop; once open, the client reconnects by itself after the router restarts;
- with `link.security: tls` (the default) every endpoint is tls/ (or quic/), every peer presents a certificate of
  the lab CA and verifies the other's (`enable_mtls` on both sides: each process listens and connects), the process's
  own certificate is checked before Zenoh sees it (`firmware_bridge.shared.security.check_certificate`), and the
  bridge, the ground station, the router, the emulator and every viewer apply an ACL by certificate common name
  (`firmware_bridge.shared.acl`: what each role may put, declare and receive). With `link.security: insecure` none
  of this: plain tcp/, flagged;
- the lease is set on every side so a frozen peer is noticed after about `lease_ms`;
- connect retries quickly, so a late listener is found within a few hundred milliseconds;
- callers close the session on every path (`with open_session(...) as s:`): an unclosed session with a callback
  subscriber hangs the interpreter at exit;
- a process that opened a session never forks; children are started with `spawn`.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TextIO

import zenoh

from firmware_bridge.shared.acl import ALL_AUTHENTICATED, bridge_acl, emulator_acl, router_acl, station_acl, viewer_acl
from firmware_bridge.shared.security import (
    BRIDGE_PREFIX,
    DASHBOARD,
    EMULATOR,
    GROUNDSTATION,
    ROUTER,
    CertificateInfo,
    SecurityError,
    TlsFiles,
    check_certificate,
    check_endpoints,
    operator_of,
    tls_files,
)
from firmware_bridge.shared.settings import LinkSettings

__all__ = [
    "ALL_AUTHENTICATED", "SessionSecurity", "bridge_acl", "config_entries", "link_role", "link_roles", "nested_config",
    "open_session", "open_zenoh", "own_locators", "role_acl",
    "route_zenoh_log", "router_acl", "session_config", "session_mode", "session_security", "station_acl", "tls_block",
    "viewer_acl", "wait_matching",
]

log = logging.getLogger("firmware_bridge.session")

Mode = Literal["peer", "client", "router"]
CLIENT_ATTEMPT_MS = 1000  # one try of a client to reach its router: how long a stop request may wait

# Zenoh's Rust log: warnings (a refused TLS handshake is one WARN line of zenoh_link_tls per attempt), minus the
# start-up notices every session prints (no gossip, scouting delay, name verification off by configuration).
ZENOH_LOG_DEFAULT = ("warn,zenoh::net::routing::hat=error,zenoh::net::runtime::orchestrator=error,"
                     "zenoh_link_tls::utils=error")


@dataclass(frozen=True)
class SessionSecurity:
    """What one process brings to a secured session: its role, its checked files and the ACL it applies."""

    role: str
    files: TlsFiles
    certificate: CertificateInfo
    acl: dict[str, Any] | None = None


def session_security(link: LinkSettings, role: str | None, endpoints: Sequence[str] = (),
                     blimps: Sequence[str] = (), neighbours: Sequence[str] = ()) -> SessionSecurity | None:
    """Check the link's security for a process of `role` and return what its session needs (None: no TLS).

    Raises `SecurityError` (naming the file and what to do) for a plain endpoint on a secured link, a missing or
    unreadable file, or a certificate that is expired, not yet valid, of another CA or of another role. A session
    with no endpoints at all (everything in one process) needs no keys. `blimps`: the blimps whose keys the ACL
    covers (the bridge's own; the ground station's flights; the router's fleet; the emulator's; a viewer's, where
    none means every blimp). `neighbours`: a station's, the blimps of the fleet other stations fly (their states).
    """
    check_endpoints(link, endpoints)
    if link.security == "insecure" or not endpoints:
        return None
    if not role:
        raise SecurityError("a process on a secured link needs a role (groundstation, dashboard, operator-<name>, "
                            "emulator, router or bridge-<id>)")
    files = tls_files(link, role)
    info = check_certificate(files)
    return SessionSecurity(role, files, info, role_acl(link, role, blimps, neighbours))


def role_acl(link: LinkSettings, role: str, blimps: Sequence[str] = (),
             neighbours: Sequence[str] = ()) -> dict[str, Any] | None:
    """The ACL a process of `role` applies (None: none, for a role that is none of ours). `blimps`: the bridge's own,
    the station's flights, the router's fleet, the emulator's blimps; a viewer's (empty: every blimp)."""
    if role.startswith(BRIDGE_PREFIX):
        return bridge_acl(link, role[len(BRIDGE_PREFIX):])
    if role == GROUNDSTATION:
        return station_acl(link, blimps, neighbours)
    if role in (ROUTER, EMULATOR) and not blimps:
        raise SecurityError(f"the {role} needs the blimps it serves (--blimps, fleet.blimps or blimp.id): its ACL "
                            "names each one's keys")
    if role == ROUTER:
        return router_acl(link, blimps)
    if role == EMULATOR:
        return emulator_acl(link, blimps)
    name = operator_of(role)
    if name is not None and name not in link.operators:
        raise SecurityError(f"{role}: {name!r} is not one of link.operators ({', '.join(link.operators) or 'none'}), so "
                            f"the station would drop its requests and its telemetry would never come: `groundstation pki "
                            f"add-operator {name}` adds it to the lab's link.yaml")
    if role == DASHBOARD or name is not None:
        return viewer_acl(link, role, blimps)
    return None


def session_mode(link: LinkSettings) -> Mode:
    """The Zenoh mode of our processes other than the router: peer (topology direct) or client (topology router)."""
    return "client" if link.topology == "router" else "peer"


def tls_block(files: TlsFiles, link: LinkSettings) -> dict[str, Any]:
    """transport.link.tls of a process that listens and connects with its one certificate."""
    return {
        "root_ca_certificate": str(files.ca),
        "enable_mtls": True,  # needed on the connecting side too, or it presents no certificate
        "listen_certificate": str(files.certificate),
        "listen_private_key": str(files.private_key),
        "connect_certificate": str(files.certificate),
        "connect_private_key": str(files.private_key),
        "verify_name_on_connect": link.tls.verify_name,
        "close_link_on_expiration": link.tls.close_link_on_expiration,
    }


def config_entries(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    link: LinkSettings | None = None,
    admin: bool = False,
    security: SessionSecurity | None = None,
    mode: Mode | None = None,
) -> list[tuple[str, Any]]:
    """What `session_config` sets, as (Zenoh config path, value) pairs: also the JSON5 of a zenohd that does what
    `groundstation router` does (`zenohd_config`)."""
    link = link or LinkSettings()
    mode = mode or session_mode(link)
    entries: list[tuple[str, Any]] = [
        ("mode", mode),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
        ("scouting/delay", 0),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", list(connect)),
        ("connect/retry", {"period_init_ms": link.retry_init_ms, "period_max_ms": link.retry_max_ms,
                           "period_increase_factor": 2}),
    ]
    if mode == "client" and connect:
        # A client's open waits for its router: a bounded try that raises, retried by open_zenoh (an unbounded one
        # would block where no signal reaches Python).
        entries += [("connect/timeout_ms", CLIENT_ATTEMPT_MS), ("connect/exit_on_failure", True)]
    entries += [("transport/link/tx/lease", int(link.lease_ms)), ("transport/link/tx/keep_alive", 4),
                # Zenoh's default, 10 s, is how long close() blocks when the peer of a QUIC connect endpoint was
                # killed: nothing resets a UDP flow, so the reconnect's handshake runs to this timeout first.
                ("transport/unicast/open_timeout", int(link.open_timeout_ms))]
    if mode != "router":
        # A drop put on a full queue waits this long first, in the thread that puts (the station's tick). Not the
        # router's: it forwards on Zenoh's own threads, where no tick waits, and at 100 us it dropped about one bridge
        # status in fifty on a moment's full queue (two in a row abort the flight: docs/link.md).
        entries.append(("transport/link/tx/queue/congestion_control/drop/wait_before_drop", int(link.drop_wait_us)))
    if admin:
        entries.append(("adminspace/enabled", True))
    if security is not None:
        entries.append(("transport/link/tls", tls_block(security.files, link)))
        if security.acl is not None:
            entries.append(("access_control", security.acl))
    return entries


def session_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    link: LinkSettings | None = None,
    admin: bool = False,
    security: SessionSecurity | None = None,
    mode: Mode | None = None,
) -> zenoh.Config:
    """A Zenoh config for one of our processes (listen/connect endpoints, lease and retry from `link`; TLS and the
    ACL from `security`; `mode` defaults to `session_mode(link)`)."""
    conf = zenoh.Config()
    for path, value in config_entries(listen, connect, link, admin, security, mode):
        conf.insert_json5(path, json.dumps(value))
    return conf


def nested_config(entries: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    """(path, value) pairs -> the nested mapping of a Zenoh JSON5 config file."""
    out: dict[str, Any] = {}
    for path, value in entries:
        node = out
        *parents, last = path.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def open_zenoh(make_config: Callable[[], zenoh.Config], mode: Mode, connect: Sequence[str] = (),
               should_stop: Callable[[], bool] | None = None, wait_s: float | None = None) -> zenoh.Session | None:
    """`zenoh.open` of a config from `make_config`; a client waits for its router (see the module docstring).

    Returns None only when `should_stop()` became true while a client waited; raises `TimeoutError` when no router
    answered within `wait_s` (None: wait as long as it takes). Ctrl-C interrupts the wait between two tries. A peer
    or a router opens at once (its connections are retried in the background).
    """
    if mode != "client" or not connect:
        return zenoh.open(make_config())
    t0 = time.monotonic()
    said = False
    while True:
        try:
            return zenoh.open(make_config())
        except zenoh.ZError as exc:
            if "Unable to connect" not in str(exc):
                raise
        if should_stop is not None and should_stop():
            return None
        if wait_s is not None and time.monotonic() - t0 >= wait_s:
            raise TimeoutError(f"no router answered at {', '.join(connect)} within {wait_s:g} s (not up, unreachable, "
                               "or it refused this certificate: see the router's log)")
        if not said and time.monotonic() - t0 > 2 * CLIENT_ATTEMPT_MS / 1000:
            log.warning("waiting for the router at %s (not up yet, unreachable, or it refused this certificate: see the "
                        "router's log)", ", ".join(connect))
            said = True


def open_session(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    link: LinkSettings | None = None,
    admin: bool = False,
    *,
    role: str | None = None,
    blimps: Sequence[str] = (),
    wait_s: float | None = None,
    neighbours: Sequence[str] = (),
) -> zenoh.Session:
    """Open a session as `role` (use it as a context manager, or close it in `finally`).

    Raises `SecurityError` before anything is opened when the link's security is not in order (see
    `session_security`). In peer mode Zenoh never raises for a peer that refuses the TLS handshake: the session
    opens and simply has no link (the listener logs the reason, in Rust, at warning level). Through a router
    (`link.topology: router`) the call returns once the router has accepted this process, or raises `TimeoutError`
    after `wait_s` (None: it waits as long as it takes).
    """
    link = link or LinkSettings()
    security = session_security(link, role, [*listen, *connect], blimps, neighbours)
    session = open_zenoh(lambda: session_config(listen, connect, link, admin, security), session_mode(link), connect,
                         wait_s=wait_s)
    assert session is not None  # no should_stop: a session, or an exception
    return session


def route_zenoh_log() -> TextIO:
    """Zenoh's Rust logger writes to fd 1: point fd 1 at stderr, start that log (`RUST_LOG`, else
    ZENOH_LOG_DEFAULT) and return a stream on the real stdout, kept for the process's LOCATORS / READY / STATS lines.
    Colour codes off (a log file or the journal). Call it once, before the first session opens."""
    stdout = os.fdopen(os.dup(sys.stdout.fileno()), "w", buffering=1)
    sys.stdout.flush()
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    os.environ.setdefault("NO_COLOR", "1")
    zenoh.init_log_from_env_or(ZENOH_LOG_DEFAULT)
    return stdout


def link_role(link: Any) -> str | None:
    """The certificate common name of the peer on one of a session's links (None on a plain link)."""
    cn = link.auth_identifier
    return str(cn) if cn not in (None, "", "None") else None


def link_roles(session: zenoh.Session) -> list[str | None]:
    """The certificate common name of the peer on each of the session's links (None on a plain link)."""
    return [link_role(lk) for lk in session.info.links()]


def own_locators(session: zenoh.Session, timeout_s: float = 2.0) -> list[str]:
    """The endpoints this session really listens on (resolves a `tcp/127.0.0.1:0` listener to its port).

    Needs a session opened with `admin=True`. A client of a router may listen nowhere: its list is then empty
    (whoever wants to reach it goes through the router).
    """
    zid = str(session.zid())
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.get(f"@/{zid}/*", timeout=0.5):
            ok = reply.ok
            if ok is not None and str(ok.key_expr).endswith(("/peer", "/router", "/client")):
                locators = json.loads(ok.payload.to_bytes()).get("locators", [])
                if locators or str(ok.key_expr).endswith("/client"):
                    return list(locators)
        time.sleep(0.01)
    raise RuntimeError("could not read this session's locators: was it opened with admin=True and a listen endpoint?")


def wait_matching(publisher: zenoh.Publisher, timeout_s: float = 5.0) -> bool:
    """Wait until `publisher` has a matching subscriber; False on timeout.

    `matching_status` returns an object that is always truthy: its `.matching` is the answer.
    """
    deadline = time.monotonic() + timeout_s
    # zenoh's stub types matching_status as bool; at run time it is a MatchingStatus whose `.matching` is the bool.
    while not publisher.matching_status.matching:  # type: ignore[attr-defined]
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True
