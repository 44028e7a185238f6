"""What every process checks before it opens Zenoh (stdlib only), and the access control by role as the ACLs are built
(what each role's subject grants). The same ACLs on real mutual TLS sessions: tests/e2e/test_acl_sessions.py."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json

import pytest

from firmware_bridge.shared.acl import emulator_acl
from firmware_bridge.shared.security import (
    SecurityError,
    TlsFiles,
    check_certificate,
    check_endpoints,
    read_command_secret,
    role_kind,
    tls_files,
)
from firmware_bridge.shared.session import (
    bridge_acl,
    router_acl,
    session_security,
    station_acl,
    viewer_acl,
)
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build, to_plain
from groundstation.security.pki import LabPki, _cert_pem, _key_pem, make_ca, make_leaf


def _write(tmp_path, name, key, cert):
    (tmp_path / f"{name}.pem").write_bytes(_cert_pem(cert))
    (tmp_path / f"{name}.key").write_bytes(_key_pem(key))
    (tmp_path / f"{name}.key").chmod(0o600)
    return tmp_path / f"{name}.pem", tmp_path / f"{name}.key"


def test_own_certificate_check_names_what_is_wrong(tmp_path, lab_pki):
    ca_key, ca = lab_pki._load_ca()
    ca_pem = lab_pki.path("ca", ".pem")
    now = dt.datetime.now(dt.UTC)
    assert check_certificate(tls_files(lab_pki.link, "bridge-01")).seconds_left > 300 * 86400
    cases = {
        "certificate has expired": make_leaf("groundstation", ca_key, ca, not_before=now - dt.timedelta(days=9),
                                             not_after=now - dt.timedelta(days=1)),
        "not yet valid": make_leaf("groundstation", ca_key, ca, not_before=now + dt.timedelta(days=1)),
        "unable to get local issuer certificate": make_leaf("groundstation", *make_ca("another lab")),
    }
    for says, (key, cert) in cases.items():
        pem, k = _write(tmp_path, says.replace(" ", "-"), key, cert)
        with pytest.raises(SecurityError, match=says):
            check_certificate(TlsFiles("groundstation", ca_pem, pem, k))
    with pytest.raises(SecurityError, match='certificate of "dashboard", not of groundstation'):
        check_certificate(TlsFiles("groundstation", ca_pem, lab_pki.path("dashboard", ".pem"), lab_pki.path("dashboard", ".key")))
    with pytest.raises(SecurityError, match="does not match the private key"):
        check_certificate(TlsFiles("dashboard", ca_pem, lab_pki.path("dashboard", ".pem"), lab_pki.path("groundstation", ".key")))


def test_expired_message_says_how_to_renew(tmp_path, lab_pki):
    ca_key, ca = lab_pki._load_ca()
    now = dt.datetime.now(dt.UTC)
    pem, key = _write(tmp_path, "old", *make_leaf("bridge-01", ca_key, ca, not_before=now - dt.timedelta(days=9),
                                                  not_after=now - dt.timedelta(hours=1)))
    with pytest.raises(SecurityError) as err:
        check_certificate(TlsFiles("bridge-01", lab_pki.path("ca", ".pem"), pem, key))
    assert "groundstation pki renew bridge-01" in str(err.value) and str(pem) in str(err.value)


def test_endpoints_and_missing_keys_are_refused_with_the_fix(tmp_path, lab_pki):
    default = LinkSettings()
    with pytest.raises(SecurityError, match=r"set link\.security: insecure explicitly"):
        check_endpoints(default, ["tcp/0.0.0.0:7447"])
    check_endpoints(default, ["tls/0.0.0.0:7447", "quic/127.0.0.1:7447"])
    insecure = build(LinkSettings, {"security": "insecure"})
    check_endpoints(insecure, ["tcp/127.0.0.1:0"])
    with pytest.raises(SecurityError, match=r"link\.security is insecure"):
        check_endpoints(insecure, ["tls/127.0.0.1:0"])
    with pytest.raises(SecurityError, match="groundstation pki init"):  # the default config: no keys yet
        session_security(default, "bridge-01", ["tls/0.0.0.0:7447"])
    assert session_security(default, "bridge-01", []) is None  # a session with no endpoints needs none
    assert session_security(insecure, "bridge-01", ["tcp/127.0.0.1:0"]) is None
    with pytest.raises(SecurityError, match="needs a role"):
        session_security(lab_pki.link, None, ["tls/127.0.0.1:0"])
    missing = build(LinkSettings, {**to_plain(lab_pki.link), "tls": {**to_plain(lab_pki.link.tls), "ca": str(tmp_path / "no.pem")}})
    with pytest.raises(SecurityError, match=r"no\.pem: no such file"):
        session_security(missing, "groundstation", ["tls/127.0.0.1:0"])
    with pytest.raises(SecurityError, match=r"blimp-09\.secret: no such file"):
        read_command_secret(lab_pki.link, "09")
    sec = session_security(lab_pki.link, "bridge-01", ["tls/127.0.0.1:0"], ["01"])
    assert sec is not None and sec.acl is not None and sec.certificate.common_name == "bridge-01"


def test_a_readable_private_key_or_secret_refuses_to_start_unless_the_setting_allows_it(tmp_path, caplog):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    link = build(LinkSettings, json.loads(json.dumps(pki.overlay_data()["link"])))
    allowed = dataclasses.replace(link, tls=dataclasses.replace(link.tls, allow_readable_keys=True))
    for path, check in ((pki.path("groundstation", ".key"), lambda lk: tls_files(lk, "groundstation")),
                        (pki.secret_path("01"), lambda lk: read_command_secret(lk, "01"))):
        check(link)  # 0600: fine
        for mode in (0o644, 0o640, 0o604):
            path.chmod(mode)
            with pytest.raises(SecurityError, match=rf"{path.name}: readable by other users \(mode {mode:o}\).*"
                                                    r"link\.tls\.allow_readable_keys: true"):
                check(link)
        caplog.clear()
        with caplog.at_level("WARNING"):
            check(allowed)  # the explicit setting starts, and still says so
        assert "readable by other users" in caplog.text and "allowed by link.tls.allow_readable_keys" in caplog.text
        path.chmod(0o600)


def test_roles_and_link_config_placeholders():
    assert [role_kind(n) for n in ("groundstation", "dashboard", "emulator", "router", "bridge-07", "bridge-", "admin",
                                   None)] == ["groundstation", "dashboard", "emulator", "router", "bridge", None, None, None]
    from firmware_bridge.shared.typed_config import ConfigError

    with pytest.raises(ConfigError, match=r"only \{role\} and \{id\}"):
        build(LinkSettings, {"tls": {"certificate": "/keys/{name}.pem"}})


def test_acls_use_exact_keys_only():
    """A wildcard in a put or token rule silently covers blimp/<id>/cmd too: those rules name every key. The
    wildcards are subscriptions (a declaration needs a rule that includes it): the fleet dashboard's
    blimp/*/telemetry and the station's blimp/<id>/operator/*."""
    subscriptions = {"blimp/*/telemetry", "blimp/01/operator/*", "blimp/02/operator/*"}
    for link in (LinkSettings(operators=("alice",)), LinkSettings(topology="router", operators=("alice", "bob"))):
        for acl in (bridge_acl(link, "01"), station_acl(link, ["01", "02"]), router_acl(link, ["01", "02"]),
                    viewer_acl(link, "dashboard", ["01"]), viewer_acl(link, "operator-alice", ["01", "02"])):
            for rule in acl["rules"]:
                wild = [k for k in rule["key_exprs"] if "*" in k or "$" in k]
                assert not wild or (rule["messages"] == ["declare_subscriber"] and set(wild) <= subscriptions), rule
            assert acl["rules"] and acl["default_permission"] == "deny"
        # The fleet view (every blimp) takes telemetry from the station's (or the router's) subject only, and puts
        # nothing but e-stops (and, for an operator, its own requests).
        for role in ("dashboard", "operator-alice"):
            for rule in viewer_acl(link, role)["rules"]:
                if rule["messages"] == ["put"]:
                    allowed = {"ingress": {"blimp/*/telemetry", "blimp/*/fleet/state"},
                               "egress": {"blimp/*/estop", "blimp/*/operator/alice"}}
                    assert set(rule["key_exprs"]) <= allowed[rule["flows"][0]], rule
                    assert rule["flows"] == ["egress"] or rule["id"] in ("gs_in_put", "router_in_put"), rule
    cmd_rules = [r["id"] for r in bridge_acl(LinkSettings(), "01")["rules"]
                 if "blimp/01/cmd" in r["key_exprs"] and "ingress" in r["flows"] and r["messages"] == ["put"]]
    assert cmd_rules == ["gs_in_put"]  # only the ground station's subject may put a command
    # through a router: the router's subject too (it forwards only what its own ACL let the station send)
    cmd_rules = [r["id"] for r in bridge_acl(LinkSettings(topology="router"), "01")["rules"]
                 if "blimp/01/cmd" in r["key_exprs"] and "ingress" in r["flows"] and r["messages"] == ["put"]]
    assert cmd_rules == ["gs_in_put", "router_in_put"]
    cmd_rules = [r["id"] for r in router_acl(LinkSettings(topology="router"), ["01"])["rules"]
                 if "blimp/01/cmd" in r["key_exprs"] and "ingress" in r["flows"] and r["messages"] == ["put"]]
    assert cmd_rules == ["gs_in_put"]  # at the router, only the station's certificate


def test_the_emulator_takes_nothing_and_sends_only_each_blimps_truth():
    """The lab emulator's ACL: no ingress put or token from anyone; egress puts of its blimps' truth only, to the
    station (and through a router, to the router)."""
    for link in (LinkSettings(operators=("alice",)), LinkSettings(topology="router", operators=("alice",))):
        acl = emulator_acl(link, ["01", "02"])
        data = {(r["id"].split("_")[0], r["flows"][0], k) for r in acl["rules"]
                if r["messages"][0] in ("put", "liveliness_token") for k in r["key_exprs"]}
        subjects = ["gs", "router"] if link.topology == "router" else ["gs"]
        assert data == {(sid, "egress", f"blimp/{b}/emulator/truth") for sid in subjects for b in ("01", "02")}


def test_the_router_subject_is_the_union_of_what_the_others_send_and_receive():
    """An endpoint behind a router sees one peer, the router: its subject gets exactly what every other subject
    may do with that endpoint, and only with link.topology: router (else a router certificate is just a lab one)."""
    def grants(acl, subjects):
        rules = {r["id"]: r for r in acl["rules"]}
        out = set()
        for p in acl["policies"]:
            if set(p["subjects"]) & set(subjects):
                for rid in p["rules"]:
                    r = rules[rid]
                    out |= {(r["flows"][0], r["messages"][0], k) for k in r["key_exprs"]}
        return out

    direct, routed = LinkSettings(), LinkSettings(topology="router")
    for make in (lambda link: bridge_acl(link, "01"), lambda link: station_acl(link, ["01", "02"])):
        acl = make(routed)
        others = [s["id"] for s in acl["subjects"] if s["id"] != "router"]
        assert grants(acl, ["router"]) == grants(acl, others)
        assert "router" not in {s["id"] for s in make(direct)["subjects"]}
        assert grants(make(direct), others) == grants(acl, others)  # the other subjects are unchanged


def test_only_a_station_puts_a_blimps_shared_state_and_a_station_reads_only_its_neighbours():
    """blimp/<id>/fleet/state (several stations, one fleet): a station puts its own blimps' states and receives
    those of `neighbours` (the blimps other stations fly), from the station's certificate or, behind a router, the
    router's; at the router only the station's certificate may put one, and stations and viewers receive them."""
    def puts(acl, flow):
        rules = {r["id"]: r for r in acl["rules"]}
        subjects = {s["id"]: s for s in acl["subjects"]}
        return {(sid, k) for p in acl["policies"] for sid in p["subjects"] for rid in p["rules"]
                if rules[rid]["messages"] == ["put"] and rules[rid]["flows"] == [flow]
                for k in rules[rid]["key_exprs"] if k.endswith("/fleet/state") and sid in subjects}

    for link, via in ((LinkSettings(), ["gs"]), (LinkSettings(topology="router"), ["gs", "router"])):
        acl = station_acl(link, ["01", "02"], neighbours=["03"])
        assert puts(acl, "egress") == {(s, f"blimp/{b}/fleet/state") for s in [*via, "dash"] for b in ("01", "02")}
        assert puts(acl, "ingress") == {(s, "blimp/03/fleet/state") for s in via}
        alone = station_acl(link, ["01", "02"])
        assert puts(alone, "ingress") == set()  # no neighbours: no state comes in
    router = router_acl(LinkSettings(topology="router"), ["01", "03"])
    assert puts(router, "ingress") == {("gs", "blimp/01/fleet/state"), ("gs", "blimp/03/fleet/state")}
    assert {s for s, _ in puts(router, "egress")} == {"gs", "dash"}
    assert not [r for r in bridge_acl(LinkSettings(topology="router"), "01")["rules"]
                if any(k.endswith("/fleet/state") for k in r["key_exprs"])]  # the bridge has nothing to do with it
