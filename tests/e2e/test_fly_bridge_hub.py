"""`fly --emulator --blimps 3` with `emulator.bridges: hub`: the three blimps' bridges run in one process, each lands,
and each bridge keeps its own keys and session nonce: a command signed for 01 is refused by 02's bridge (bad MAC),
and one signed for 02 but with 01's nonce too (bad nonce), while 01 and 03 refuse nothing."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml
from flight_harness import FlightRun, fans_off_after, fly, short_line, start_flight
from listening import listening_ports

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import GROUNDSTATION
from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from firmware_bridge.shared.wire import CommandAuth, RejectReason, encode_command
from groundstation.emulator.link_net import missing
from groundstation.records import BridgeStatusRecord, SafetyState

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]
HUB = {"emulator": {"bridges": "hub"}, **short_line()}
BLIMPS = ("01", "02", "03")
FORGED = 20  # of each kind, sent to 02
TIMEOUT_S = 0.25  # bridge.command_timeout_s
needs_netns = pytest.mark.skipif(bool(missing()), reason="the emulated Wi-Fi needs " + "; ".join(missing()))


def bridge_nonces(run: FlightRun, timeout_s: float = 10.0) -> dict[str, int]:
    """Each bridge's session nonce, from the statuses the station logs as it flies (its logs are streamed)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            nonces = {b: run.records(BridgeStatusRecord, member_log(run, b))[-1].session_nonce for b in BLIMPS}
        except Exception:  # no status logged yet, or the writer is mid-chunk: try again
            time.sleep(0.2)
            continue
        return {b: n for b, n in nonces.items() if n is not None}
    raise AssertionError("no bridge status in the logs")


def member_log(run: FlightRun, blimp: str) -> Path:
    return run.log.with_name(f"{run.log.stem}-{blimp}.mcap")


def send_forged_commands(pki: Path, endpoints: list[str], nonces: dict[str, int]) -> None:
    """To blimp 02's key, over a session linked to every bridge of the hub (the station's peer does not forward):
    commands under 01's secret and nonce, and under 02's secret with 01's nonce."""
    link = build(LinkSettings, yaml.safe_load((pki / "link.yaml").read_text())["link"])
    secret = {b: bytes.fromhex((pki / f"blimp-{b}.secret").read_text().strip()) for b in ("01", "02")}
    with open_session(connect=endpoints, link=link, role=GROUNDSTATION, blimps=list(BLIMPS)) as s:
        pub = s.declare_publisher(blimp_keys(link, "02").cmd)
        time.sleep(0.3)
        for seq in range(FORGED):
            pub.put(encode_command(seq + 1, 0.0, 0.0, -0.01, 0.0, epoch=7, nonce=nonces["01"],
                                   auth=CommandAuth(secret["01"], "01")))
            pub.put(encode_command(seq + 1, 0.0, 0.0, -0.01, 0.0, epoch=7, nonce=nonces["01"],
                                   auth=CommandAuth(secret["02"], "02")))
            time.sleep(0.01)
        time.sleep(0.5)


def test_three_bridges_in_one_hub_fly_and_keep_their_own_keys_and_nonces(tmp_path):
    # On tls/, the fallback transport (the blackout below flies the default, quic/): its listeners are TCP ports,
    # which listening_ports finds.
    overlay = {**HUB, "emulator": {"bridges": "hub", "link": {"transport": "tls"}}}
    run = start_flight(tmp_path, "--blimps", "3", "--trajectory", "line", "--speed", "4", "--json", overlay=overlay)
    try:
        first = FlightRun(run.proc, tmp_path, member_log(run, "01"), run.info_path)
        first.wait_state(SafetyState.FLYING, timeout_s=90)
        info = run.run_info()
        assert "bridge-hub" in info.children and not any(name.startswith("bridge-0") for name in info.children)
        assert info.pki is not None
        nonces = bridge_nonces(run)
        assert len(set(nonces.values())) == 3, nonces  # one session each, so one nonce each
        hub = info.children["bridge-hub"]
        assert hub is not None
        ports = listening_ports(hub)
        assert len(ports) == 3, ports  # one listener per bridge: three sessions in the one process
        send_forged_commands(info.pki, [f"tls/127.0.0.1:{p}" for p in sorted(ports)], nonces)
        run.finish(180)
    finally:
        run.kill_leftovers()
    assert run.returncode == 0, run.stdout[-3000:]
    result = run.printed_manifest()
    assert [b.id for b in result.blimps] == list(BLIMPS)
    for b in result.blimps:
        assert b.final_state == SafetyState.DISARMED and b.flown, b
        assert b.deadline_misses is not None and b.releases is not None and b.deadline_misses <= 0.01 * b.releases, b
    for b in result.blimps:
        assert b.log is not None
        status = run.records(BridgeStatusRecord, Path(b.log))
        assert status and {s.session_nonce for s in status} == {nonces[b.id]}, (b.id, nonces)
        last = status[-1]
        bad_mac, bad_nonce = last.rejected[int(RejectReason.BAD_MAC)], last.rejected[int(RejectReason.BAD_NONCE)]
        if b.id == "02":  # every forged command reached 02's bridge alone, and none was taken
            assert bad_mac == FORGED and bad_nonce == FORGED, last.rejected
        else:
            assert bad_mac == 0 and bad_nonce == 0, (b.id, last.rejected)


@needs_netns
def test_the_hub_sits_behind_the_emulated_wifi_and_a_1s_blackout_zeroes_every_blimps_fans(tmp_path):
    """The hub process enters the bridges' namespace: a blackout of the veth cuts every bridge of it from the station,
    and each zeroes its own fans at its command timeout."""
    overlay = {**HUB, "emulator": {"bridges": "hub", "link": {"impairment": "blackout=1s@3s"}}}
    run = fly(tmp_path, "--blimps", "2", "--trajectory", "line", "--speed", "4", "--skip-doctor", "--json",
              overlay=overlay, timeout_s=150)
    assert run.returncode == 3, run.stdout[-3000:]
    assert set(run.run_info().children) >= {"bridge-hub", "link"}
    lines = (run.directory / f"{run.log.stem}.link.log").read_text().splitlines()
    on = next(float(line.split()[2]) for line in lines if line.startswith("outage on"))
    for blimp in ("01", "02"):
        aborts = [e for e in run.transitions(member_log(run, blimp)) if e.state == SafetyState.ABORTED]
        assert aborts and "bridge lost" in aborts[0].reason, blimp
        fans_off = fans_off_after(run.directory / f"{run.log.stem}.motor.csv", blimp, on)
        assert fans_off and on + TIMEOUT_S - 0.06 <= fans_off[0] <= on + TIMEOUT_S + 0.1, (blimp, fans_off[:1], on)
    hub_log = (run.directory / f"{run.log.stem}.bridge-hub.log").read_text()
    assert hub_log.count("failsafe: timeout (fans to zero)") >= 2, hub_log[-2000:]
