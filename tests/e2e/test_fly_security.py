"""A real flight (no --emulator) needs the lab's keys: without them, or with an expired station certificate, `fly`
stops before anything starts (no log, no child, no socket) and says what to do."""

from __future__ import annotations

import datetime as dt
import subprocess
import sys

from groundstation.security.pki import LabPki, _cert_pem, make_leaf


def fly(tmp_path, *args: str) -> subprocess.CompletedProcess:
    log = tmp_path / "flight.mcap"
    done = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--dashboard", "off", "--log", str(log),
                           "--run-info", str(tmp_path / "run.json"), *args], capture_output=True, text=True, timeout=60)
    assert not log.exists() and not (tmp_path / "run.json").exists()  # nothing started
    return done


def test_a_flight_without_the_labs_keys_stops_before_anything_starts(tmp_path):
    done = fly(tmp_path)
    assert done.returncode == 2, done.stderr
    assert "groundstation pki init" in done.stderr and "Traceback" not in done.stderr
    plain = fly(tmp_path, "--set", "link.groundstation.connect=[tcp/192.168.1.50:7447]")
    assert plain.returncode == 2 and "set link.security: insecure explicitly" in plain.stderr


def test_a_flight_with_an_expired_station_certificate_stops_with_a_clear_message(tmp_path):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01"])
    ca_key, ca = pki._load_ca()
    now = dt.datetime.now(dt.UTC)
    _key, cert = make_leaf("groundstation", ca_key, ca, not_before=now - dt.timedelta(days=400),
                           not_after=now - dt.timedelta(days=2))
    pki.path("groundstation", ".pem").write_bytes(_cert_pem(cert))  # the old key no longer matches: the check says
    done = fly(tmp_path, "--config", str(pki.overlay))
    assert done.returncode == 2
    assert "groundstation certificate" in done.stderr and "Traceback" not in done.stderr
    # with its own key, the real reason: expired, and how to renew
    from cryptography.hazmat.primitives import serialization

    key, cert = make_leaf("groundstation", ca_key, ca, not_before=now - dt.timedelta(days=400), not_after=now - dt.timedelta(days=2))
    pki.path("groundstation", ".pem").write_bytes(_cert_pem(cert))
    pki.path("groundstation", ".key").write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                                    serialization.NoEncryption()))
    done = fly(tmp_path, "--config", str(pki.overlay))
    assert done.returncode == 2
    assert "certificate has expired" in done.stderr and "groundstation pki renew groundstation" in done.stderr


def test_a_key_or_secret_readable_by_others_refuses_the_flight_before_anything_starts(tmp_path):
    """The station's private key readable by the group, or the command secret of a fleet's second blimp readable by
    everyone: `fly` stops before anything starts, naming the file and the setting that would allow it."""
    pki = LabPki(tmp_path / "lab")
    pki.init(["01", "02"])
    key = pki.path("groundstation", ".key")
    key.chmod(0o640)
    done = fly(tmp_path, "--config", str(pki.overlay))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert str(key) in done.stderr and "link.tls.allow_readable_keys" in done.stderr
    key.chmod(0o600)
    secret = pki.secret_path("02")
    secret.chmod(0o604)
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text("fleet:\n  blimps:\n    - {id: '01'}\n    - {id: '02'}\n")
    done = fly(tmp_path, "--config", str(pki.overlay), "--fleet", str(fleet))
    assert done.returncode == 2 and str(secret) in done.stderr and "link.tls.allow_readable_keys" in done.stderr
