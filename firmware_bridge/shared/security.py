"""Who may talk on the link, and the checks every process makes before it opens Zenoh (standard library only).

The lab's keys are made on the ground station (`groundstation pki init DIR`, `groundstation/security/pki.py`); what
is here runs on the Pi too, so it needs nothing but the standard library:

- **roles**: every certificate names its role in its common name: `groundstation`, `dashboard` (a viewer: telemetry
  and e-stop), `operator-<name>` (one per person: may also arm, disarm, land and reset), `emulator`, `router` (the
  lab's Zenoh router), and `bridge-<id>` for the bridge of blimp <id>. The ACLs (`firmware_bridge.shared.acl`) are
  written per role;
- **files**: `link.tls.certificate` / `private_key` may contain `{role}` and `command_secret` `{id}`, so that one
  overlay (`DIR/link.yaml`) serves every process and every blimp;
- **checks at start**: the endpoints of a secured link are `tls/` or `quic/`; the files exist; the process's own
  certificate is valid now, chains to the lab CA, carries the role's name and both key usages, and matches its key
  (an in-memory TLS handshake of the certificate with itself, with `ssl`); the key and the secret are not readable
  by others (unless `link.tls.allow_readable_keys`, named in the error). Each failure is a `SecurityError` whose
  text names the file and what to do.
"""

from __future__ import annotations

import logging
import os
import ssl
import stat
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from firmware_bridge.shared.settings import LinkSettings, operator_name_problem

log = logging.getLogger("firmware_bridge.security")

GROUNDSTATION = "groundstation"
DASHBOARD = "dashboard"
EMULATOR = "emulator"
ROUTER = "router"  # the lab's Zenoh router (link.topology: router): what endpoints see as the peer of every link
BRIDGE_PREFIX = "bridge-"
OPERATOR_PREFIX = "operator-"
SECURE_SCHEMES = ("tls", "quic")
COMMAND_SECRET_BYTES = 32
PKI_HINT = "create the lab's keys with `groundstation pki init DIR` and pass --config DIR/link.yaml"


class SecurityError(RuntimeError):
    """The link cannot be opened securely: a missing or bad key, an expired certificate, a plain endpoint."""


def bridge_role(blimp_id: str) -> str:
    """The role (certificate common name) of blimp `blimp_id`'s bridge: bridge-<id>."""
    return f"{BRIDGE_PREFIX}{blimp_id}"


def operator_role(name: str) -> str:
    """The role (certificate common name) of operator `name`: operator-<name>."""
    return f"{OPERATOR_PREFIX}{name}"


def operator_of(role: str | None) -> str | None:
    """The operator's name in a role operator-<name> (None for every other role)."""
    if role and role.startswith(OPERATOR_PREFIX) and operator_name_problem(role[len(OPERATOR_PREFIX):]) is None:
        return role[len(OPERATOR_PREFIX):]
    return None


def role_kind(common_name: str | None) -> str | None:
    """"groundstation", "dashboard", "operator", "emulator", "router" or "bridge" for a lab role's common name; None
    for anything else."""
    if common_name in (GROUNDSTATION, DASHBOARD, EMULATOR, ROUTER):
        return common_name
    if common_name and common_name.startswith(BRIDGE_PREFIX) and len(common_name) > len(BRIDGE_PREFIX):
        return "bridge"
    if operator_of(common_name) is not None:
        return "operator"
    return None


def endpoint_scheme(endpoint: str) -> str:
    return endpoint.split("/", 1)[0].lower() if "/" in endpoint else ""


def check_endpoints(link: LinkSettings, endpoints: Sequence[str]) -> None:
    """A secured link (`link.security: tls`) only uses tls/ or quic/ endpoints; an insecure one never does."""
    for endpoint in endpoints:
        scheme = endpoint_scheme(endpoint)
        if link.security == "tls" and scheme not in SECURE_SCHEMES:
            raise SecurityError(
                f"endpoint {endpoint}: {scheme or 'this'}/ is not encrypted or authenticated, and link.security is tls; "
                f"use a quic/ (or tls/) endpoint ({PKI_HINT}), or set link.security: insecure explicitly")
        if link.security == "insecure" and scheme in SECURE_SCHEMES:
            raise SecurityError(f"endpoint {endpoint}: link.security is insecure, but this is a {scheme}/ endpoint; "
                                "use tcp/ endpoints, or link.security: tls with the lab's keys")


@dataclass(frozen=True)
class TlsFiles:
    """The files of one process's mutual TLS: the lab CA, its certificate and its private key."""

    role: str
    ca: Path
    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class CertificateInfo:
    """What the start-up check learnt about a process's own certificate."""

    common_name: str
    not_after: str  # as OpenSSL prints it, e.g. "Dec 16 07:00:00 2027 GMT"
    seconds_left: float
    lifetime_s: float  # not_after - not_before

    @property
    def expires_soon(self) -> bool:
        """Within 30 days, or a quarter of its life (a throw-away certificate of a day is not "soon")."""
        return self.seconds_left < min(30 * 86400.0, self.lifetime_s / 4)


def _resolve(template: str | None, what: str, *, role: str = "", blimp_id: str = "") -> Path:
    if not template:
        raise SecurityError(f"link.tls.{what} is not set; {PKI_HINT}")
    return Path(os.path.expanduser(template.replace("{role}", role).replace("{id}", blimp_id)))


ALLOW_READABLE_KEYS = "link.tls.allow_readable_keys"


def _check_readable(path: Path, what: str, *, private: bool, allow_readable: bool = False) -> None:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise SecurityError(f"{what} {path}: no such file; {PKI_HINT}") from None
    except OSError as exc:
        raise SecurityError(f"{what} {path}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SecurityError(f"{what} {path}: not a regular file")
    if not os.access(path, os.R_OK):
        raise SecurityError(f"{what} {path}: not readable by this user")
    if private and st.st_mode & 0o077:
        mode = stat.S_IMODE(st.st_mode)
        if not allow_readable:
            raise SecurityError(f"{what} {path}: readable by other users (mode {mode:o}); chmod 600 it (or set "
                                f"{ALLOW_READABLE_KEYS}: true to start anyway, on a throw-away bench)")
        log.warning("%s %s is readable by other users (mode %o), allowed by %s: chmod 600 it", what, path, mode,
                    ALLOW_READABLE_KEYS)


def tls_files(link: LinkSettings, role: str) -> TlsFiles:
    """The files of `role` named by `link.tls` ({role} replaced), each checked to exist and to be readable."""
    t = link.tls
    files = TlsFiles(role, _resolve(t.ca, "ca"), _resolve(t.certificate, "certificate", role=role),
                     _resolve(t.private_key, "private_key", role=role))
    _check_readable(files.ca, "lab CA certificate", private=False)
    _check_readable(files.certificate, f"{role} certificate", private=False)
    _check_readable(files.private_key, f"{role} private key", private=True, allow_readable=t.allow_readable_keys)
    return files


def command_secret_path(link: LinkSettings, blimp_id: str) -> Path:
    return _resolve(link.tls.command_secret, "command_secret", blimp_id=blimp_id)


def read_command_secret(link: LinkSettings, blimp_id: str) -> bytes:
    """Blimp `blimp_id`'s command secret (`link.tls.command_secret`, {id} replaced): 32 bytes, written as hex."""
    path = command_secret_path(link, blimp_id)
    _check_readable(path, f"command secret of blimp {blimp_id}", private=True,
                    allow_readable=link.tls.allow_readable_keys)
    text = path.read_text().strip()
    try:
        secret = bytes.fromhex(text)
    except ValueError:
        raise SecurityError(f"command secret {path}: expected {COMMAND_SECRET_BYTES} bytes as hex on one line") from None
    if len(secret) != COMMAND_SECRET_BYTES:
        raise SecurityError(f"command secret {path}: expected {COMMAND_SECRET_BYTES} bytes, got {len(secret)}")
    return secret


def check_certificate(files: TlsFiles) -> CertificateInfo:
    """Check a process's own certificate with the standard library, before Zenoh sees it.

    An in-memory TLS handshake of the certificate with itself (`ssl.MemoryBIO`: no socket), both ways verified
    against the lab CA: it fails, with OpenSSL's reason, for an expired or not yet valid certificate (or CA), one
    signed by another CA, a key that does not match, or a certificate without the serverAuth and clientAuth usages
    (every peer both listens and connects). The common name must be the role. Zenoh itself would only log these
    (in Rust, at warning level, once per connection attempt), and the link would simply never come up.
    """
    where = f"{files.role} certificate {files.certificate}"
    try:
        server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        server.load_cert_chain(files.certificate, files.private_key)
        server.load_verify_locations(files.ca)
        server.verify_mode = ssl.CERT_REQUIRED
        client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        client.check_hostname = False
        client.load_verify_locations(files.ca)
        client.load_cert_chain(files.certificate, files.private_key)
    except ssl.SSLError as exc:
        reason = exc.reason or str(exc)
        if "KEY_VALUES_MISMATCH" in str(reason):
            reason = f"does not match the private key {files.private_key}"
        raise SecurityError(f"{where}: cannot load it: {reason}") from None
    except OSError as exc:
        raise SecurityError(f"{where}: cannot read it: {exc}") from None
    peer = _self_handshake(server, client, where, files.role)
    cn = next((value for rdn in peer.get("subject", ()) for key, value in rdn if key == "commonName"), "")
    if cn != files.role:
        raise SecurityError(f"{where}: it is the certificate of \"{cn or 'no name'}\", not of {files.role}")
    not_after, not_before = str(peer.get("notAfter", "")), str(peer.get("notBefore", ""))
    end = ssl.cert_time_to_seconds(not_after) if not_after else float("inf")
    start = ssl.cert_time_to_seconds(not_before) if not_before else 0.0
    return CertificateInfo(cn, not_after, end - time.time(), end - start)


def _self_handshake(server_ctx: ssl.SSLContext, client_ctx: ssl.SSLContext, where: str, role: str) -> dict:
    s_in, s_out, c_in, c_out = ssl.MemoryBIO(), ssl.MemoryBIO(), ssl.MemoryBIO(), ssl.MemoryBIO()
    s = server_ctx.wrap_bio(s_in, s_out, server_side=True)
    c = client_ctx.wrap_bio(c_in, c_out, server_side=False, server_hostname=None)
    done = {"server": False, "client": False}
    for _ in range(20):
        for name, obj in (("client", c), ("server", s)):
            if done[name]:
                continue
            try:
                obj.do_handshake()
                done[name] = True
            except ssl.SSLWantReadError:
                pass
            except ssl.SSLCertVerificationError as exc:
                raise SecurityError(f"{where}: {exc.verify_message}{_hint(exc.verify_message, role)}") from None
            except ssl.SSLError as exc:
                raise SecurityError(f"{where}: TLS check failed: {exc.reason or exc}") from None
        if c_out.pending:
            s_in.write(c_out.read())
        if s_out.pending:
            c_in.write(s_out.read())
        if done["server"] and done["client"]:
            # TLS 1.3: the server judges the client's certificate after the client is done; one more round trip
            # lets an alert reach the client, and reading application data flushes it.
            try:
                c.read(1)
            except ssl.SSLWantReadError:
                pass
            except ssl.SSLError as exc:
                raise SecurityError(f"{where}: refused: {exc.reason or exc}") from None
            peer = c.getpeercert()
            return peer or {}
    raise SecurityError(f"{where}: the TLS self-check did not complete")


def _hint(message: str, role: str) -> str:
    if "expired" in message:
        return f" (renew it on the ground station: `groundstation pki renew {role}`, see docs/security.md)"
    if "not yet valid" in message:
        return " (is this machine's clock right? The Pi needs NTP before the bridge starts)"
    if "issuer" in message:
        return " (signed by another CA than link.tls.ca)"
    if "purpose" in message:
        return " (a lab certificate needs both serverAuth and clientAuth)"
    return ""
