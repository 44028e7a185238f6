"""The lab's PKI: a lab CA, one certificate per role, a command secret per blimp, and the link overlay.

    DIR/ca.pem, ca.key                       the lab CA (EC P-256; keep ca.key off the lab network once the lab is set up)
    DIR/groundstation.pem, .key              role certificates: the role is the common name
    DIR/dashboard.pem, .key                  the viewers' certificate (telemetry and e-stop; every lab laptop may have it)
    DIR/operator-<name>.pem, .key            one per person who may arm, disarm, land and reset (`pki add-operator`)
    DIR/router.pem, .key                     the lab's Zenoh router (link.topology: router; `pki add-router` for an
                                             older directory)
    DIR/bridge-<id>.pem, .key                one per blimp
    DIR/emulator.pem, .key                   only with `emulator=True` (fly --emulator's ephemeral PKI)
    DIR/blimp-<id>.secret                    32 random bytes (hex) that authenticate blimp <id>'s commands
    DIR/link.yaml                            the config overlay: link.security tls, the files, quic/ endpoints, the
                                             operators' names (link.operators)

Every private file (keys, secrets) is created with mode 0600 (opened with O_EXCL and that mode, never chmod-ed
after the fact) and the directory with 0700. The certificate shapes are the ones that mutual TLS in Zenoh 1.10
(rustls) accepts in peer mode, where every process both listens and connects: leaves EC P-256, BasicConstraints
CA:false, KeyUsage digitalSignature, ExtendedKeyUsage serverAuth + clientAuth, subjectAltName DNS:localhost and
IP:127.0.0.1; the CA BasicConstraints CA:true (critical, path length 0) and KeyUsage keyCertSign + cRLSign.

Made with `cryptography` (no shell-out to openssl). Only the ground station needs it: the Pi gets the files.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import ipaddress
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from firmware_bridge.shared.security import (
    BRIDGE_PREFIX,
    COMMAND_SECRET_BYTES,
    DASHBOARD,
    EMULATOR,
    GROUNDSTATION,
    OPERATOR_PREFIX,
    ROUTER,
    bridge_role,
    operator_role,
    role_kind,
)
from firmware_bridge.shared.settings import BlimpSettings, LinkSettings, operator_name_problem
from firmware_bridge.shared.typed_config import ConfigError, build

CA_NAME = "ca"
LINK_OVERLAY = "link.yaml"
ORGANISATION = "GT-MAB lab"
LEAF_DAYS = 397
CA_DAYS = 3650
BACKDATE = dt.timedelta(hours=1)  # a clock a little behind (a Pi before NTP) still accepts a fresh certificate
DEFAULT_OPERATOR = "lab"  # the operator `pki init` makes when none is named (operator-lab)
LOCAL_OPERATOR = "local"  # the operator of a throw-away PKI: the person at the terminal of `fly --emulator`


class PkiError(RuntimeError):
    """The directory is not (or already is) a lab PKI, a name is not valid, a file cannot be written."""


@dataclass(frozen=True)
class CertificateSummary:
    """One certificate of the directory, as `pki show` prints it."""

    name: str  # the file's stem: ca, groundstation, bridge-01, ...
    common_name: str
    not_before: dt.datetime
    not_after: dt.datetime
    issued_by_ca: bool  # signed by DIR/ca.pem
    key_private: bool | None  # the key file is 0600 (None: no key file)

    def days_left(self, now: dt.datetime | None = None) -> float:
        now = now or dt.datetime.now(dt.UTC)
        return (self.not_after - now).total_seconds() / 86400.0

    def problem(self, now: dt.datetime | None = None) -> str | None:
        now = now or dt.datetime.now(dt.UTC)
        if now >= self.not_after:
            return "EXPIRED"
        if now < self.not_before:
            return "NOT YET VALID"
        if not self.issued_by_ca:
            return "NOT SIGNED BY ca.pem"
        if self.key_private is False:
            return "KEY READABLE BY OTHERS"
        return None


# ============================================================================================== building blocks
def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, data: bytes) -> None:
    """Create `path` with mode 0600 (refusing to follow or reuse an existing file) and write `data`."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_public(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _replace_private(path: Path, data: bytes) -> None:
    """Write a new private file next to `path` (0600), then move it over the old one."""
    tmp = path.with_name(path.name + ".new")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    _write_private(tmp, data)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _key_usage(*, digital_signature: bool = False, key_cert_sign: bool = False, crl_sign: bool = False) -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=digital_signature, content_commitment=False, key_encipherment=False,
                         data_encipherment=False, key_agreement=False, key_cert_sign=key_cert_sign, crl_sign=crl_sign,
                         encipher_only=False, decipher_only=False)


def make_ca(common_name: str, *, days: int = CA_DAYS,
            not_before: dt.datetime | None = None) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A lab CA: EC P-256, self-signed, BasicConstraints CA:true pathlen 0, keyCertSign + cRLSign."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANISATION),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    start = not_before or _now() - BACKDATE
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(start)
            .not_valid_after(start + BACKDATE + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(_key_usage(digital_signature=True, key_cert_sign=True, crl_sign=True), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(common_name: str, ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, *, days: int = LEAF_DAYS,
              not_before: dt.datetime | None = None, not_after: dt.datetime | None = None,
              hosts: Sequence[str] = ()) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A role certificate signed by the CA (the shape every peer needs: it both listens and connects)."""
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before or _now() - BACKDATE
    end = not_after or start + BACKDATE + dt.timedelta(days=days)
    names: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.IPv4Address("127.0.0.1"))]
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANISATION),
                                     x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(digital_signature=True), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def check_blimp_id(blimp_id: str) -> str:
    """A blimp id as the config accepts it (it becomes a key component and a certificate name)."""
    try:
        build(BlimpSettings, {"id": blimp_id})
    except ConfigError as exc:
        raise PkiError(f"blimp id {blimp_id!r}: {exc.message}") from None
    return blimp_id


def check_operator_name(name: str) -> str:
    """An operator's name as the config accepts it (it becomes a key component and the certificate operator-<name>)."""
    if (problem := operator_name_problem(name)) is not None:
        raise PkiError(f"operator {problem}")
    return name


def parse_operators(text: str) -> list[str]:
    """"alice,bob" -> ["alice", "bob"] (each checked; duplicates refused)."""
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names or len(set(names)) != len(names):
        raise PkiError(f"--operators: expected distinct names, comma-separated, e.g. alice,bob; got {text!r}")
    return [check_operator_name(n) for n in names]


def parse_blimps(text: str) -> list[str]:
    """"01,02" -> ["01", "02"] (each checked; duplicates refused)."""
    ids = [part.strip() for part in text.split(",") if part.strip()]
    if not ids:
        raise PkiError("--blimps: expected at least one blimp id, e.g. 01,02")
    if len(set(ids)) != len(ids):
        raise PkiError(f"--blimps: an id is given twice: {text}")
    return [check_blimp_id(i) for i in ids]


# ============================================================================================== the directory
class LabPki:
    """A lab PKI directory (see the module docstring for its files)."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory).expanduser().absolute()

    def path(self, name: str, suffix: str) -> Path:
        return self.directory / f"{name}{suffix}"

    def secret_path(self, blimp_id: str) -> Path:
        return self.directory / f"blimp-{blimp_id}.secret"

    @property
    def overlay(self) -> Path:
        return self.directory / LINK_OVERLAY

    def exists(self) -> bool:
        return self.path(CA_NAME, ".pem").exists()

    # ------------------------------------------------------------------------------------------ create
    def init(self, blimps: Iterable[str], *, operators: Sequence[str] = (DEFAULT_OPERATOR,),
             link: LinkSettings | None = None, days: int = LEAF_DAYS, ca_days: int = CA_DAYS, emulator: bool = False,
             hosts: Sequence[str] = ()) -> list[Path]:
        """Create the CA, the role certificates, one per operator, one certificate and secret per blimp, and
        link.yaml (naming the operators)."""
        blimps = [check_blimp_id(b) for b in blimps]
        operators = [check_operator_name(n) for n in operators]
        if self.exists():
            raise PkiError(f"{self.directory} already holds a lab PKI ({CA_NAME}.pem); use `pki add-blimp` or `pki renew`, "
                           "or another directory")
        self.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        os.chmod(self.directory, 0o700)
        ca_key, ca_cert = make_ca(f"GT-MAB lab CA {secrets.token_hex(4)}", days=ca_days)
        _write_private(self.path(CA_NAME, ".key"), _key_pem(ca_key))
        _write_public(self.path(CA_NAME, ".pem"), _cert_pem(ca_cert))
        written = [self.path(CA_NAME, ".pem"), self.path(CA_NAME, ".key")]
        roles = [GROUNDSTATION, DASHBOARD, ROUTER, *map(operator_role, operators)] + ([EMULATOR] if emulator else [])
        for role in roles:
            written += self._issue(role, ca_key, ca_cert, days=days, hosts=hosts)
        for blimp_id in blimps:
            written += self._issue(bridge_role(blimp_id), ca_key, ca_cert, days=days, hosts=hosts)
            written.append(self._new_secret(blimp_id))
        written.append(self.write_overlay(link))
        return written

    def add_blimp(self, blimp_id: str, *, days: int = LEAF_DAYS, hosts: Sequence[str] = ()) -> list[Path]:
        """A certificate and a command secret for one more blimp (the overlay covers every id already)."""
        role = bridge_role(check_blimp_id(blimp_id))
        if self.secret_path(blimp_id).exists():
            raise PkiError(f"blimp {blimp_id} already has keys in {self.directory}; `pki renew {role}` replaces them")
        return [*self._add(role, days=days, hosts=hosts), self._new_secret(blimp_id)]

    def add_router(self, *, days: int = LEAF_DAYS, hosts: Sequence[str] = ()) -> list[Path]:
        """The router's certificate, for a directory made before routers (`pki init` issues it now).

        `hosts`: the router's addresses or names, only needed with `link.tls.verify_name` (every process then checks
        that the router's certificate names the host it connected to).
        """
        return self._add(ROUTER, days=days, hosts=hosts)

    def add_operator(self, name: str, *, days: int = LEAF_DAYS, hosts: Sequence[str] = ()) -> list[Path]:
        """A certificate for one more operator (operator-<name>: may arm, disarm, land and reset), and its name in
        link.yaml's `link.operators` (the station's and the router's ACLs are made from that list)."""
        written = self._add(operator_role(check_operator_name(name)), days=days, hosts=hosts)
        return [*written, self._overlay_with_operator(name)]

    def _add(self, role: str, *, days: int, hosts: Sequence[str]) -> list[Path]:
        """Issue the certificate of a role that has none yet in this directory."""
        ca_key, ca_cert = self._load_ca()
        if self.path(role, ".pem").exists():
            raise PkiError(f"{self.path(role, '.pem')} exists; `pki renew {role}` replaces it (--host for its addresses)")
        return self._issue(role, ca_key, ca_cert, days=days, hosts=hosts)

    def renew(self, name: str, *, days: int = LEAF_DAYS, secret: bool = False, hosts: Sequence[str] = ()) -> list[Path]:
        """A new key and certificate for role `name` (same name, same CA); with `secret`, also a new command secret."""
        if role_kind(name) is None:
            raise PkiError(f"{name!r} is not a role: groundstation, dashboard, operator-<name>, emulator, router or "
                           "bridge-<id>")
        ca_key, ca_cert = self._load_ca()
        if not self.path(name, ".pem").exists():
            raise PkiError(f"{self.path(name, '.pem')} does not exist (`pki add-blimp ID` for a new blimp, "
                           "`pki add-operator NAME` for a new operator, `pki add-router` for the router)")
        written = self._issue(name, ca_key, ca_cert, days=days, hosts=hosts, replace=True)
        if secret:
            if not name.startswith(BRIDGE_PREFIX):
                raise PkiError("--secret: only a bridge-<id> has a command secret")
            written.append(self._new_secret(name[len(BRIDGE_PREFIX):], replace=True))
        return written

    def _issue(self, role: str, ca_key, ca_cert, *, days: int, hosts: Sequence[str], replace: bool = False) -> list[Path]:
        key, cert = make_leaf(role, ca_key, ca_cert, days=days, hosts=hosts)
        key_path, cert_path = self.path(role, ".key"), self.path(role, ".pem")
        if replace:
            _replace_private(key_path, _key_pem(key))
        else:
            _write_private(key_path, _key_pem(key))
        _write_public(cert_path, _cert_pem(cert))
        return [cert_path, key_path]

    def _new_secret(self, blimp_id: str, *, replace: bool = False) -> Path:
        path = self.secret_path(blimp_id)
        data = (secrets.token_bytes(COMMAND_SECRET_BYTES).hex() + "\n").encode()
        if replace:
            _replace_private(path, data)
        else:
            _write_private(path, data)
        return path

    def _load_ca(self) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
        if not self.exists():
            raise PkiError(f"{self.directory} holds no lab PKI: create one with `groundstation pki init {self.directory}`")
        try:
            key = serialization.load_pem_private_key(self.path(CA_NAME, ".key").read_bytes(), None)
        except FileNotFoundError:
            raise PkiError(f"{self.path(CA_NAME, '.key')} is missing: new certificates need the CA's key") from None
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise PkiError(f"{self.path(CA_NAME, '.key')}: not an EC key")
        return key, x509.load_pem_x509_certificate(self.path(CA_NAME, ".pem").read_bytes())

    # ------------------------------------------------------------------------------------------ overlay
    def overlay_data(self, link: LinkSettings | None = None) -> dict:
        """The `link` section of link.yaml: tls on, the files by role, and the topology and endpoints of `link`: a
        quic/ or tls/ endpoint as it is (tls/, TLS over TCP, is the fallback for a network that blocks UDP), any
        other (tcp/) as quic/."""
        link = link or LinkSettings()
        d = str(self.directory)

        def secure(endpoints: Iterable[str]) -> list[str]:
            out = []
            for e in endpoints:
                scheme, _, rest = e.partition("/")
                out.append(e if scheme in ("tls", "quic") else f"quic/{rest}")
            return out

        return {"link": {
            "security": "tls",
            "tls": {"ca": f"{d}/{CA_NAME}.pem", "certificate": f"{d}/{{role}}.pem", "private_key": f"{d}/{{role}}.key",
                    "command_secret": f"{d}/blimp-{{id}}.secret"},
            "operators": self.operators(),
            "topology": link.topology,
            "groundstation": {"listen": secure(link.groundstation.listen), "connect": secure(link.groundstation.connect)},
            "bridge": {"listen": secure(link.bridge.listen), "connect": secure(link.bridge.connect)},
            "dashboard": {"connect": secure(link.dashboard.connect)},
            "router": {"listen": secure(link.router.listen)},
        }}

    def write_overlay(self, link: LinkSettings | None = None) -> Path:
        return self._write_overlay_data(self.overlay_data(link))

    def _overlay_with_operator(self, name: str) -> Path:
        """link.yaml with `name` added to link.operators, the rest as it was (made by an older `pki init`, or not
        here at all: made afresh)."""
        data = yaml.safe_load(self.overlay.read_text()) if self.overlay.exists() else None
        if not isinstance(data, dict) or not isinstance(data.get("link"), dict):
            return self.write_overlay()
        names = list(data["link"].get("operators") or [])
        data["link"]["operators"] = names if name in names else [*names, name]
        return self._write_overlay_data(data)

    def _write_overlay_data(self, data: dict) -> Path:
        header = (f"# The lab's link, written by `groundstation pki init {self.directory}`.\n"
                  "# Pass it to every process: groundstation fly/dashboard --config ... --config link.yaml,\n"
                  "# firmware-bridge --config /etc/blimp.yaml --config link.yaml, groundstation router --config link.yaml.\n"
                  "# {role} and {id} are filled in by each process (groundstation, dashboard, operator-<name>, router,\n"
                  "# bridge-<id>); link.operators names who may arm (`pki add-operator NAME` adds one here).\n"
                  "# Copy to a Pi only: ca.pem, bridge-<id>.pem/.key, blimp-<id>.secret and this file (at the same\n"
                  "# paths, or change them below); to the router's machine: ca.pem, router.pem/.key and this file.\n"
                  "# See docs/security.md; several machines through one router: docs/fleet-across-machines.md.\n")
        _write_public(self.overlay, (header + yaml.safe_dump(data, sort_keys=False)).encode())
        return self.overlay

    # ------------------------------------------------------------------------------------------ show
    def certificates(self) -> list[CertificateSummary]:
        """Every certificate in the directory, the CA first."""
        if not self.exists():
            raise PkiError(f"{self.directory} holds no lab PKI: create one with `groundstation pki init {self.directory}`")
        ca = x509.load_pem_x509_certificate(self.path(CA_NAME, ".pem").read_bytes())
        out = []
        paths = sorted(self.directory.glob("*.pem"), key=lambda p: (p.stem != CA_NAME, p.stem))
        for path in paths:
            try:
                cert = x509.load_pem_x509_certificate(path.read_bytes())
            except ValueError:
                continue
            cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
            try:
                cert.verify_directly_issued_by(ca)
                issued = True
            except Exception:  # InvalidSignature, or a key type the check does not take
                issued = False
            key_path = path.with_suffix(".key")
            private = None if not key_path.exists() else not (key_path.stat().st_mode & 0o077)
            out.append(CertificateSummary(path.stem, str(cns[0].value) if cns else "", cert.not_valid_before_utc,
                                          cert.not_valid_after_utc, issued, private))
        return out

    def blimps(self) -> list[str]:
        return sorted(p.stem[len(BRIDGE_PREFIX):] for p in self.directory.glob(f"{BRIDGE_PREFIX}*.pem"))

    def operators(self) -> list[str]:
        """The names of the operators whose certificates are in the directory."""
        return sorted(p.stem[len(OPERATOR_PREFIX):] for p in self.directory.glob(f"{OPERATOR_PREFIX}*.pem"))


# ============================================================================================== for one flight
@contextlib.contextmanager
def ephemeral_pki(blimps: Sequence[str], *, link: LinkSettings | None = None, emulator: bool = True,
                  operators: Sequence[str] = (LOCAL_OPERATOR,)) -> Iterator[LabPki]:
    """A throw-away lab PKI in a private temporary directory (fly --emulator, tests); removed on every exit path.

    Its certificates are valid for a day; the CA's key is deleted as soon as the certificates are made, so nothing
    can ever be signed with it again. Its one operator is `local` (the person at fly's terminal).
    """
    directory = Path(tempfile.mkdtemp(prefix="gt-mab-pki-"))
    try:
        pki = LabPki(directory / "pki")
        pki.init(blimps, operators=operators, link=link, days=1, ca_days=1, emulator=emulator)
        pki.path(CA_NAME, ".key").unlink()
        yield pki
    finally:
        shutil.rmtree(directory, ignore_errors=True)
