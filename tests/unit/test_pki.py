"""`groundstation pki`: the lab CA, the role certificates (their shape), per-blimp secrets, private files 0600,
link.yaml as an overlay both programs accept, add-blimp / renew / show, and the ephemeral PKI of an emulated flight."""

from __future__ import annotations

import datetime as dt
import stat

import pytest
import yaml
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from firmware_bridge.config import load_bridge_config
from firmware_bridge.shared.security import TlsFiles, check_certificate, read_command_secret, tls_files
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from groundstation.cli import main
from groundstation.config import load_config
from groundstation.security.pki import LabPki, PkiError, ephemeral_pki, make_leaf


def load(path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_init_writes_every_role_and_blimp_with_private_files_0600(tmp_path):
    pki = LabPki(tmp_path / "lab")
    written = pki.init(["01", "02", "07"])
    names = sorted(p.name for p in written)
    assert names == sorted(["ca.pem", "ca.key", "groundstation.pem", "groundstation.key", "dashboard.pem", "dashboard.key",
                            "operator-lab.pem", "operator-lab.key", "router.pem", "router.key", "bridge-01.pem",
                            "bridge-01.key", "bridge-02.pem", "bridge-02.key", "bridge-07.pem", "bridge-07.key",
                            "blimp-01.secret", "blimp-02.secret", "blimp-07.secret", "link.yaml"])
    assert mode(pki.directory) == 0o700
    for p in written:
        assert mode(p) == (0o600 if p.suffix in (".key", ".secret") else 0o644), p
    secrets = {read_command_secret(pki_link(pki), b) for b in ("01", "02", "07")}
    assert len(secrets) == 3 and all(len(s) == 32 for s in secrets)  # one secret per blimp


def pki_link(pki: LabPki):
    return load_bridge_config([pki.overlay]).link


def test_certificates_have_the_shape_mutual_tls_needs(tmp_path):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    ca = load(pki.path("ca", ".pem"))
    bc = ca.extensions.get_extension_for_class(x509.BasicConstraints)
    assert bc.critical and bc.value.ca
    ku = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    assert ku.key_cert_sign and ku.crl_sign
    for role in ("groundstation", "dashboard", "router", "bridge-01"):
        cert = load(pki.path(role, ".pem"))
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role  # the role is the name
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert cert.extensions.get_extension_for_class(x509.KeyUsage).value.digital_signature
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.SERVER_AUTH in eku and ExtendedKeyUsageOID.CLIENT_AUTH in eku
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        cert.verify_directly_issued_by(ca)
        assert cert.not_valid_before_utc < dt.datetime.now(dt.UTC) < cert.not_valid_after_utc
        # the stdlib check every process makes at start agrees (no cryptography needed on the Pi)
        assert check_certificate(tls_files(pki_link(pki), role)).common_name == role


def test_link_overlay_is_accepted_by_both_programs_and_names_each_roles_files(tmp_path):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01", "02"])
    station = load_config([pki.overlay])
    bridge = load_bridge_config([pki.overlay])
    assert station.link == bridge.link and station.link.security == "tls"
    assert all(e.startswith("quic/") for e in (*station.link.groundstation.listen, *station.link.groundstation.connect,
                                               *station.link.bridge.listen, *station.link.router.listen))
    for role in ("groundstation", "dashboard", "bridge-02"):
        files = tls_files(station.link, role)
        assert files == TlsFiles(role, pki.path("ca", ".pem"), pki.path(role, ".pem"), pki.path(role, ".key"))
    text = pki.overlay.read_text()
    assert "{role}" in text and "{id}" in text  # one overlay for every process and blimp
    data = yaml.safe_load(text)
    assert set(data) == {"link"}


def test_add_blimp_renew_and_refusals(tmp_path):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    with pytest.raises(PkiError, match="already holds a lab PKI"):
        pki.init(["01"])
    written = pki.add_blimp("03")
    assert {p.name for p in written} == {"bridge-03.pem", "bridge-03.key", "blimp-03.secret"}
    assert pki.blimps() == ["01", "03"]
    with pytest.raises(PkiError, match="already has keys"):
        pki.add_blimp("03")
    with pytest.raises(PkiError, match="key-safe id"):
        pki.add_blimp("0/1")
    old_key, old_secret = pki.path("bridge-01", ".key").read_bytes(), pki.secret_path("01").read_bytes()
    old_serial = load(pki.path("bridge-01", ".pem")).serial_number
    pki.renew("bridge-01", secret=True)
    assert pki.path("bridge-01", ".key").read_bytes() != old_key and pki.secret_path("01").read_bytes() != old_secret
    assert load(pki.path("bridge-01", ".pem")).serial_number != old_serial
    assert mode(pki.path("bridge-01", ".key")) == 0o600 and mode(pki.secret_path("01")) == 0o600
    with pytest.raises(PkiError, match="not a role"):
        pki.renew("intruder")
    with pytest.raises(PkiError, match="only a bridge"):
        pki.renew("dashboard", secret=True)


def test_router_certificate_add_router_and_its_hosts(tmp_path, capsys):
    """pki init makes the router's certificate; an older directory gets it with add-router (with the router's
    addresses in its SAN for link.tls.verify_name), renew replaces it; the overlay names the router's endpoints."""
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    assert check_certificate(tls_files(pki_link(pki), "router")).common_name == "router"
    with pytest.raises(PkiError, match="pki renew router"):
        pki.add_router()
    for suffix in (".pem", ".key"):
        pki.path("router", suffix).unlink()  # a directory made before routers
    assert main(["pki", "add-router", "--dir", str(pki.directory), "--host", "10.77.0.1", "--host", "router.lab"]) == 0
    assert "router.key  (0600)" in capsys.readouterr().out
    san = load(pki.path("router", ".pem")).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router.lab" in san.get_values_for_type(x509.DNSName)
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.77.0.1"]
    assert mode(pki.path("router", ".key")) == 0o600
    serial = load(pki.path("router", ".pem")).serial_number
    assert main(["pki", "renew", "router", "--dir", str(pki.directory)]) == 0
    assert load(pki.path("router", ".pem")).serial_number != serial
    link = yaml.safe_load(pki.overlay.read_text())["link"]
    assert link["router"] == {"listen": ["quic/0.0.0.0:7447"]} and link["topology"] == "direct"


def test_the_overlay_keeps_tls_endpoints_as_the_fallback_and_secures_plain_ones_as_quic(tmp_path):
    """A lab whose network blocks UDP names tls/ endpoints: pki init keeps them; a plain tcp/ one becomes quic/."""
    pki = LabPki(tmp_path / "lab")
    link = build(LinkSettings, {"security": "insecure", "bridge": {"listen": ["tcp/0.0.0.0:7447"]},
                                "groundstation": {"listen": ["tls/127.0.0.1:7448"], "connect": ["tls/10.0.0.5:7447"]},
                                "router": {"listen": ["quic/0.0.0.0:7447", "tls/0.0.0.0:7447"]}})
    pki.init(["01"], link=link)
    data = yaml.safe_load(pki.overlay.read_text())["link"]
    assert data["groundstation"] == {"listen": ["tls/127.0.0.1:7448"], "connect": ["tls/10.0.0.5:7447"]}
    assert data["bridge"]["listen"] == ["quic/0.0.0.0:7447"]
    assert data["router"]["listen"] == ["quic/0.0.0.0:7447", "tls/0.0.0.0:7447"]
    assert load_config([pki.overlay]).link.groundstation.connect == ("tls/10.0.0.5:7447",)  # accepted as it is


def test_operators_init_add_operator_files_modes_and_the_overlay(tmp_path, capsys):
    """pki init makes one certificate per operator (operator-lab by default) and names them in link.yaml's
    link.operators; add-operator adds one (0600 key, CN operator-<name>) and its name to the overlay, keeping the rest
    of it; a bad or repeated name is refused; renew takes operator-<name>."""
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"], operators=["alice"])
    assert pki.operators() == ["alice"] and load_config([pki.overlay]).link.operators == ("alice",)
    before = yaml.safe_load(pki.overlay.read_text())["link"]
    assert main(["pki", "add-operator", "bob", "--dir", str(pki.directory)]) == 0
    out = capsys.readouterr().out
    assert "operator-bob.key  (0600)" in out and "--operator bob" in out
    assert mode(pki.path("operator-bob", ".key")) == 0o600 and mode(pki.path("operator-bob", ".pem")) == 0o644
    cert = load(pki.path("operator-bob", ".pem"))
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "operator-bob"
    cert.verify_directly_issued_by(load(pki.path("ca", ".pem")))
    after = yaml.safe_load(pki.overlay.read_text())["link"]
    assert after == {**before, "operators": ["alice", "bob"]}  # the rest of the overlay as it was
    link = load_config([pki.overlay]).link
    assert link.operators == ("alice", "bob") and load_bridge_config([pki.overlay]).link == link  # the Pi reads it too
    assert check_certificate(tls_files(link, "operator-bob")).common_name == "operator-bob"
    assert main(["pki", "add-operator", "bob", "--dir", str(pki.directory)]) == 1
    assert "pki renew operator-bob" in capsys.readouterr().err
    for bad in ("Bob", "bo b", "-x", "a/b", "a*"):
        with pytest.raises(PkiError, match="operator name"):
            pki.add_operator(bad)
    serial = cert.serial_number
    pki.renew("operator-bob")
    assert load(pki.path("operator-bob", ".pem")).serial_number != serial
    assert main(["pki", "init", str(tmp_path / "two"), "--operators", "carol,dave"]) == 0
    assert LabPki(tmp_path / "two").operators() == ["carol", "dave"]
    assert main(["pki", "init", str(tmp_path / "three"), "--operators", "carol,carol"]) == 1


def test_show_reports_expiry_and_problems(tmp_path, capsys):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    assert main(["pki", "show", "--dir", str(pki.directory)]) == 0
    out = capsys.readouterr().out
    for name in ("ca", "groundstation", "dashboard", "bridge-01", "blimp-01.secret"):
        assert name in out
    # an expired certificate in the directory: shown, and the exit status says so
    ca_key, ca = pki._load_ca()
    now = dt.datetime.now(dt.UTC)
    _key, cert = make_leaf("groundstation", ca_key, ca, not_before=now - dt.timedelta(days=10), not_after=now - dt.timedelta(days=1))
    from cryptography.hazmat.primitives import serialization

    pki.path("groundstation", ".pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    assert main(["pki", "show", "--config", str(pki.overlay)]) == 1  # the directory found from link.tls.ca
    assert "EXPIRED" in capsys.readouterr().out


def test_pki_command_line(tmp_path, capsys):
    d = tmp_path / "lab"
    assert main(["pki", "init", str(d), "--blimps", "01,02"]) == 0
    assert "link.yaml" in capsys.readouterr().out
    assert main(["pki", "add-blimp", "04", "--dir", str(d)]) == 0
    assert main(["pki", "renew", "dashboard", "--dir", str(d)]) == 0
    assert main(["pki", "init", str(d)]) == 1
    assert main(["pki", "init", str(tmp_path / "x"), "--blimps", "01,01"]) == 1
    assert "given twice" in capsys.readouterr().err


def test_ephemeral_pki_is_complete_has_no_ca_key_and_is_removed(tmp_path):
    with ephemeral_pki(["01"]) as pki:
        root = pki.directory.parent
        assert pki.path("emulator", ".pem").exists() and pki.secret_path("01").exists()
        assert pki.operators() == ["local"]  # the person at fly's terminal
        assert not pki.path("ca", ".key").exists()  # nothing can ever be signed with it again
        assert mode(root) == 0o700
        cert = load(pki.path("bridge-01", ".pem"))
        assert cert.not_valid_after_utc - cert.not_valid_before_utc < dt.timedelta(days=2)
    assert not root.exists()
    with pytest.raises(RuntimeError), ephemeral_pki(["01"]) as pki:
        root = pki.directory.parent
        raise RuntimeError("the flight failed")
    assert not root.exists()
