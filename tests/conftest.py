"""Shared fixtures: Zenoh sessions that always close, paths to the reference fixtures, the repo root.

Every Zenoh fixture closes its sessions in `finally`: a session with a callback subscriber that is never
closed hangs the interpreter (and pytest) at exit.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# Fakes, harnesses and stand-in processes live in tests/support/; tests import them by module name.
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))
SHARED_FIXTURES = REPO.parent / "shared" / "fixtures"
TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture
def repo_root() -> Path:
    return REPO


@pytest.fixture
def natnet_fixtures() -> Path:
    """The real Motive packets (copied into tests/data/natnet so the suite does not depend on ../shared)."""
    return TEST_DATA / "natnet"


@pytest.fixture
def flightlog_fixtures() -> Path:
    """The real GT-MAB flight logs (copied into tests/data/flightlogs)."""
    return TEST_DATA / "flightlogs"


@pytest.fixture(scope="session")
def lab_pki(tmp_path_factory):
    """A lab PKI for blimps 01 and 02 (with the emulator's role) and operators alice and bob, made once per test
    session: `groundstation pki init`'s files and link.yaml; `.link` is the LinkSettings of its overlay."""
    import yaml

    from firmware_bridge.shared.settings import LinkSettings
    from firmware_bridge.shared.typed_config import build
    from groundstation.security.pki import LabPki

    pki = LabPki(tmp_path_factory.mktemp("lab") / "pki")
    pki.init(["01", "02"], emulator=True, operators=["alice", "bob"])
    pki.link = build(LinkSettings, yaml.safe_load(pki.overlay.read_text())["link"])  # type: ignore[attr-defined]
    return pki


@pytest.fixture
def insecure_link():
    """LinkSettings of a plain-TCP link (`link.security: insecure`), for tests that are not about security."""
    from firmware_bridge.shared.settings import LinkSettings
    from firmware_bridge.shared.typed_config import build

    return build(LinkSettings, {"security": "insecure"})


@pytest.fixture
def zenoh_pair(insecure_link):
    """Two connected peer sessions over a kernel-chosen loopback TCP port: (listener, connector)."""
    from firmware_bridge.shared.session import open_session, own_locators

    listener = open_session(listen=["tcp/127.0.0.1:0"], link=insecure_link, admin=True)
    try:
        connector = open_session(connect=own_locators(listener), link=insecure_link)
        try:
            yield listener, connector
        finally:
            connector.close()
    finally:
        listener.close()


@pytest.fixture
def zenoh_local():
    """One session with no sockets: its publishers reach its own subscribers."""
    from firmware_bridge.shared.session import open_session

    session = open_session()
    try:
        yield session
    finally:
        session.close()


@pytest.fixture(autouse=True)
def _no_fork_start_method():
    """Children are started with spawn everywhere (a forked child of a Zenoh process hangs)."""
    import multiprocessing

    multiprocessing.set_start_method("spawn", force=True)
    yield


def pytest_configure(config):
    os.environ.setdefault("PYTHONHASHSEED", "0")
