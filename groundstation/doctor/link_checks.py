"""The doctor's link checks: the blimp's bridge (alive, motor port, IMU), the Zenoh endpoints, the certificates.

One small class per check with one method. BridgeCheck reads a `ZenohEvidence` (doctor/probes.py); EndpointsCheck
and CertificatesCheck look at the configuration and the host themselves (a TCP connect, or for quic/ a QUIC
version-negotiation probe, with a short timeout to the endpoints the configuration names, and nothing else).
"""

from __future__ import annotations

import errno
import itertools
import socket
import time
from collections.abc import Sequence
from typing import Any

from groundstation.doctor.probes import ZenohEvidence
from groundstation.doctor.result import CheckResult, fail, ok, skip, warn

CONNECT_TIMEOUT_S = 0.5
CERT_WARN_DAYS = 30


class BridgeCheck:
    """The blimp's bridge is alive (its liveliness token) and its status says the motor port is open and the IMU ok."""

    name = "bridge.status"

    def __init__(self, imu_required: bool = True) -> None:
        self.imu_required = imu_required

    def run(self, ev: ZenohEvidence, blimp_id: str = "01") -> CheckResult:
        where = ", ".join(ev.connect) or "no endpoint (link.groundstation.connect is empty)"
        if ev.open_error:
            return fail(self.name, f"cannot open a Zenoh session: {ev.open_error}",
                        "fix link.groundstation.connect (endpoints look like quic/192.168.1.50:7447)")
        st = ev.status
        if st is None:
            if ev.bridge_alive:
                return fail(self.name, f"bridge {blimp_id} is alive but published no status in {ev.waited_s:.1f} s",
                            "check bridge.status_rate_hz and the bridge's log (journalctl -u firmware-bridge)")
            return fail(self.name, f"no bridge for blimp {blimp_id} at {where} within {ev.waited_s:.1f} s",
                        "is firmware-bridge running on the Pi (systemctl status firmware-bridge)? is blimp.id the same "
                        "on both ends, and link.groundstation.connect the Pi's address (see link.endpoints)?")
        state = st.state.name.lower()
        detail = (f"bridge {blimp_id} {state}, motor port {'open' if st.motor_open else 'CLOSED'}, "
                  f"IMU {'ok' if st.imu_ok else 'NOT ok'}, up {st.uptime_ms / 1e3:.0f} s, "
                  f"{st.serial_errors} serial errors, {st.imu_errors} IMU errors")
        if not st.motor_open:
            return fail(self.name, detail, "the motor board's UART does not open: check bridge.motor_port on the Pi "
                                           "(ls -l /dev/serial*, the udev symlink), the cable and that the unit has "
                                           "SupplementaryGroups=dialout (docs/bridge.md)")
        if not st.imu_ok:
            fix = ("the BNO055 does not answer: check bridge.imu_port, its wiring (PS1 high for UART mode), the reset "
                   "line bridge.imu_reset_gpio, and that the serial console is off on that UART (docs/bridge.md)")
            return fail(self.name, detail, fix) if self.imu_required else warn(self.name, detail, fix)
        if st.estop_latched:
            return warn(self.name, detail + ", e-stop latched", "the next disarmed command releases it (docs/bridge.md)")
        if not ev.bridge_alive:
            return warn(self.name, detail + ", but its liveliness token did not answer",
                        "the flight aborts when the token is missing (safety.bridge_lost_s): check both ends' versions")
        return ok(self.name, detail)


class LinkProbeCheck:
    """A short probe of the live link, downlink only (the doctor never commands): the bridge's IMU samples and status
    messages over `listen_s`, their rates against the bridge's and the longest silence, judged by link_health.*."""

    name = "link.health"

    def __init__(self, imu_rate_hz: float, status_rate_hz: float, min_ratio: float, max_gap_ms: float) -> None:
        self.imu_rate_hz, self.status_rate_hz = imu_rate_hz, status_rate_hz
        self.min_ratio, self.max_gap_ms = min_ratio, max_gap_ms

    def run(self, ev: ZenohEvidence) -> CheckResult:
        t = ev.imu_arrivals
        if len(t) < 10:
            return skip(self.name, f"{len(t)} IMU samples heard: too few to judge the link")
        span = t[-1] - t[0]
        rate = (len(t) - 1) / span if span > 0 else 0.0
        gap_ms = max(b - a for a, b in itertools.pairwise(t)) * 1e3
        s = ev.status_arrivals
        status_rate = (len(s) - 1) / (s[-1] - s[0]) if len(s) > 1 and s[-1] > s[0] else None
        detail = (f"IMU {rate:.0f} Hz of {self.imu_rate_hz:g}, longest silence {gap_ms:.0f} ms over {span:.1f} s"
                  + (f", status {status_rate:.1f} Hz of {self.status_rate_hz:g}" if status_rate is not None else ""))
        low = rate < self.min_ratio * self.imu_rate_hz or (
            status_rate is not None and status_rate < self.min_ratio * self.status_rate_hz)
        if low or gap_ms > self.max_gap_ms:
            return warn(self.name, detail, "a lossy or busy link (Wi-Fi): move the access point closer, use a 5 GHz "
                                           "channel of its own; the flight shows the link's health live (docs/link.md)")
        return ok(self.name, detail)


def parse_endpoint(endpoint: str) -> tuple[str, str, int] | None:
    """`tcp/host:port` (also tls/, quic/, udp/, `[v6]:port`, `#...` options) -> (protocol, host, port); None if not IP."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        return None
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return proto, host.strip("[]"), int(port)


class EndpointsCheck:
    """The Zenoh endpoints of the configuration: the bridge's (link.groundstation.connect) answer, and the ground
    station's own listen endpoints (link.groundstation.listen) can be bound (no other station holds them). tcp/ and
    tls/ answer a TCP connect; quic/ (UDP: nothing to connect to) answers a QUIC version-negotiation probe
    (doctor/quic_probe.py: a QUIC server replies with the versions it speaks, nothing is opened), and its listen
    port is checked by binding a UDP socket."""

    name = "link.endpoints"

    def __init__(self, connect: Sequence[str], listen: Sequence[str] = (), check_listen: bool = True) -> None:
        self.connect, self.listen, self.check_listen = list(connect), list(listen), check_listen

    def run(self) -> CheckResult:
        problems: list[tuple[str, str]] = []
        good: list[str] = []
        for endpoint in self.connect:
            answer, problem = probe_endpoint(endpoint)
            if answer is not None:
                good.append(answer)
            if problem is not None:
                problems.append(problem)
        if self.check_listen:
            for endpoint in self.listen:
                answer, problem = check_listen_endpoint(endpoint)
                if answer is not None:
                    good.append(answer)
                if problem is not None:
                    problems.append(problem)
        if not self.connect:
            problems.append(("link.groundstation.connect is empty", "name the bridge's endpoint, e.g. quic/192.168.1.50:7447"))
        if problems:
            return fail(self.name, "; ".join(p for p, _ in problems) + ("; " + "; ".join(good) if good else ""),
                        " / ".join(dict.fromkeys(f for _, f in problems)))
        return ok(self.name, "; ".join(good))


Finding = tuple[str | None, tuple[str, str] | None]  # (what answered, (the problem, its fix)): one of them is set


def probe_endpoint(endpoint: str) -> Finding:
    """One connect endpoint: a TCP connect (tcp/, tls/) or a QUIC probe (quic/); other protocols are not probed."""
    from groundstation.doctor.quic_probe import NotQuic, probe_quic

    parsed = parse_endpoint(endpoint)
    if parsed is None:
        return None, (f"{endpoint}: not a protocol/host:port endpoint", "write it as quic/ADDRESS:PORT")
    proto, host, port = parsed
    if proto not in ("tcp", "tls", "quic"):
        return f"{endpoint} (not probed: {proto})", None
    t0 = time.monotonic()
    try:
        if proto == "quic":
            return f"{endpoint} answers (QUIC version negotiation, {probe_quic(host, port, CONNECT_TIMEOUT_S):.1f} ms)", None
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
            return f"{endpoint} answers ({(time.monotonic() - t0) * 1e3:.1f} ms)", None
    except ConnectionRefusedError:
        return None, (f"{endpoint}: connection refused" + (" (nothing on that UDP port)" if proto == "quic" else ""),
                      "nothing listens there: is firmware-bridge running on the Pi and link.bridge.listen that port "
                      "(and protocol)?")
    except TimeoutError:
        fix = "the Pi is off, not on this network (Wi-Fi?), or the address is wrong"
        if proto == "quic":
            fix += "; or the network drops UDP: then use tls/ endpoints on both ends (docs/link.md)"
        return None, (f"{endpoint}: no answer in {CONNECT_TIMEOUT_S:g} s", fix)
    except NotQuic as exc:
        return None, (f"{endpoint}: {exc}", "something else than a Zenoh QUIC listener holds that UDP port")
    except OSError as exc:
        return None, (f"{endpoint}: {exc.strerror or exc}", "check the address and this host's routes")


def check_listen_endpoint(endpoint: str) -> Finding:
    """One of our own listen endpoints can be bound now (TCP for tcp/ and tls/, UDP for quic/); port 0 is any."""
    parsed = parse_endpoint(endpoint)
    if parsed is None or parsed[0] not in ("tcp", "tls", "quic") or parsed[2] == 0:
        return None, None
    proto, host, port = parsed
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM if proto == "quic" else socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
            return f"listen {endpoint} free", None
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return None, (f"listen {endpoint}: already in use", "another ground station (or a stale one) holds it: "
                                                                    "stop it, or change link.groundstation.listen")
            return None, (f"listen {endpoint}: {exc.strerror or exc}",
                          "link.groundstation.listen must name an address of this host")


class CertificatesCheck:
    """The secured link's files for this station (`link.security: tls`, docs/security.md): the lab CA, the station's
    certificate and key, each blimp's command secret; the certificate checked as the bridge and the station check
    their own at start (valid now, of the lab CA, the role's name, both key usages, matching its key; key and secret
    not readable by others), and how long it has left. Skipped on `link.security: insecure`."""

    name = "link.certificates"

    def __init__(self, link: Any, role: str = "groundstation", blimps: Sequence[str] = ()) -> None:
        self.link, self.role, self.blimps = link, role, list(blimps)

    def run(self) -> CheckResult:
        from firmware_bridge.shared.security import (
            SecurityError,
            check_certificate,
            command_secret_path,
            read_command_secret,
            tls_files,
        )

        if getattr(self.link, "security", "insecure") != "tls":
            return skip(self.name, "link.security is insecure: no certificates (plain tcp/, commands unauthenticated)")
        fix = f"make or renew them with `groundstation pki` (role {self.role}) and pass --config DIR/link.yaml"
        try:
            files = tls_files(self.link, self.role)
            info = check_certificate(files)
            for blimp_id in self.blimps:
                read_command_secret(self.link, blimp_id)
        except SecurityError as exc:
            return fail(self.name, str(exc), fix)
        days = info.seconds_left / 86400.0
        secrets = f", command secrets of {', '.join(self.blimps)}" if self.blimps else ""
        detail = f"{self.role} certificate valid {days:.0f} more days (until {info.not_after}){secrets}"
        # A loose private file refuses to start (above) unless link.tls.allow_readable_keys allows it (a lab share
        # may not keep modes); then the processes only log it, and the doctor, where an operator looks, names each.
        private = [files.private_key, *(command_secret_path(self.link, b) for b in self.blimps)]
        loose = [str(p) for p in private if p.stat().st_mode & 0o077]
        if loose:
            return warn(self.name, f"{detail}; readable by other users: {', '.join(loose)}",
                        "chmod 600 " + " ".join(loose))
        if days < CERT_WARN_DAYS and info.expires_soon:
            return warn(self.name, detail, f"renew soon: `groundstation pki renew {self.role}`")
        return ok(self.name, detail)
