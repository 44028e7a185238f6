"""The station's own files at start (issue 17 item 6, the station's side): a private key or a command secret that
others may read refuses to start unless `link.tls.allow_readable_keys` says so; every blimp of a fleet is checked,
not just the first. (The bridge's side: tests/e2e/test_bridge_security.py and the bridge's e2e tests.)"""

from __future__ import annotations

import logging

import pytest

from firmware_bridge.shared.security import SecurityError
from firmware_bridge.shared.typed_config import to_plain
from groundstation.config import load_config
from groundstation.flight.link import GroundLink
from groundstation.security.pki import LabPki


def station_config(pki: LabPki, **tls):
    link = to_plain(load_config([pki.overlay]).link)
    link["tls"].update(tls)
    return load_config([], {"link": link})


@pytest.fixture
def pki(tmp_path):
    pki = LabPki(tmp_path / "lab")
    pki.init(["01", "02"])
    return pki


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644])
def test_a_readable_station_key_refuses_to_start_and_names_the_setting(pki, mode):
    pki.path("groundstation", ".key").chmod(mode)
    with pytest.raises(SecurityError) as err:
        GroundLink.check(station_config(pki))
    assert str(pki.path("groundstation", ".key")) in str(err.value)
    assert "link.tls.allow_readable_keys" in str(err.value) and f"{mode:o}" in str(err.value)


def test_every_blimps_secret_is_checked_and_the_setting_allows_it_with_a_warning(pki, caplog):
    pki.secret_path("02").chmod(0o644)
    GroundLink.check(station_config(pki))  # blimp 01 alone: its files are private
    with pytest.raises(SecurityError, match=r"blimp-02\.secret: readable by other users"):
        GroundLink.check(station_config(pki), blimps=["01", "02"])
    with caplog.at_level(logging.WARNING):
        GroundLink.check(station_config(pki, allow_readable_keys=True), blimps=["01", "02"])
    assert "blimp-02.secret" in caplog.text and "allowed by link.tls.allow_readable_keys" in caplog.text
