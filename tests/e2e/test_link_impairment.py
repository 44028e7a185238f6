"""`fly --emulator` over the emulated Wi-Fi (`emulator.link.impairment`, docs/link.md): the bridge in its own network
namespace behind a veth pair, the kernel dropping packets (nftables), blackouts scheduled from the flight's start.

Each case is one short flight: random loss and jitter are flown through with no command older than the bridge's
delay bound applied; a 200 ms blackout (shorter than the bridge's 0.25 s command timeout) is ridden through; a 1 s
blackout makes the bridge zero the fans on its own (the station cannot reach it) and the station abort saying why;
no flight log loses a record. Without root or nft the flight stops before anything starts, naming what is missing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from flight_harness import FlightRun, fly, short_line

from groundstation.emulator.link_net import missing
from groundstation.logs.reader import read_records
from groundstation.records import (
    BridgeStatusRecord,
    BridgeTimingRecord,
    EventKind,
    EventRecord,
    LinkHealthRecord,
    LogEnd,
    SafetyState,
)

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]
needs_netns = pytest.mark.skipif(bool(missing()), reason="the emulated Wi-Fi needs " + "; ".join(missing()))

SHORT_LINE = ["--trajectory", "line", "--speed", "4", "--rate", "100", "--skip-doctor", "--json"]
MAX_DELAY_S = 0.1  # bridge.max_command_delay_s, the default
TIMEOUT_S = 0.25  # bridge.command_timeout_s
COMMAND_GAP_S = 0.15  # rta.command_gap_s


def overlay(impairment: str, transport: str | None = None, whole_line: bool = False) -> dict:
    """The emulated link's `impairment` over `transport`, on the line's first metre (short_line) or, for a share of
    commands measured under random loss, the whole line: its 10 s at x4 are the sample (on the first metre's 5 s one
    flight at 20 % loss over TLS applied 28 % of its commands, and one at 5 % had no TCP stall at all)."""
    link: dict = {"impairment": impairment}
    if transport is not None:
        link["transport"] = transport
    line = {"trajectories": {"line": {"settle_s": 1.0}}} if whole_line else short_line(settle_s=1.0)
    return {**line, "emulator": {"link": link}}


def outages(run: FlightRun) -> list[tuple[float, float]]:
    """(on, off) of each outage the link process applied (monotonic s, as the log)."""
    lines = (run.directory / f"{run.log.stem}.link.log").read_text().splitlines()
    on = [float(line.split()[2]) for line in lines if line.startswith("outage on")]
    off = [float(line.split()[2]) for line in lines if line.startswith("outage off")]
    return list(zip(on, off))


def assert_log_complete(run: FlightRun) -> None:
    end = run.records(LogEnd)
    assert end, "the log was not finalised"
    assert end[-1].records_rejected == 0
    assert (end[-1].ground_station or {}).get("records_dropped", 0) == 0


def assert_no_late_command_applied(run: FlightRun) -> None:
    """Every command the bridge applied arrived within its delay bound (one clock here: arrival - sent is the delay,
    over the fastest of the flight, ~0.1 ms on the veth), the epoch's first arrivals included: a lossy link that
    delivers them in one late burst (measured once at 20 % loss before the gate's hold: 15 commands, the oldest
    212 ms late, applied within 1 ms) has them refused while the epoch settles (docs/link.md section 3)."""
    timing = sorted(run.records(BridgeTimingRecord), key=lambda r: r.t_received)
    # Not vacuous: commands were applied. Over tls/ at 20 % loss a flight may lose its bridge in its first second
    # (TCP's stalls begin at once: one run of the suite applied 34 commands, 0.3 s, before the bridge was lost).
    assert len(timing) > 20
    fastest = min(r.t_received - r.t_sent for r in timing)
    late = [r for r in timing if r.t_received - r.t_sent - fastest > MAX_DELAY_S + 0.002]
    assert not late, [(r.seq, r.t_received - r.t_sent) for r in late]


@needs_netns
@pytest.mark.parametrize(("impairment", "least_applied", "stalls"),
                         [("loss=5%,delay=5ms,jitter=5ms", 0.8, False), ("loss=20%", 0.3, True)])
def test_random_loss_over_tls_is_measured_warned_of_and_ends_safe(tmp_path, impairment, least_applied, stalls):
    """Random loss over TLS over TCP (`tls/`, the fallback transport for networks that block UDP). A lost segment
    waits for TCP's retransmission timer (200 ms, doubling when the retransmission is lost too), so even 5 % loss
    stalls the stream for 0.4-0.7 s now and then (tools/bench_link.py: results.md), past the bridge's 0.25 s timeout;
    at 20 % it happens every few seconds. Defined: the loss is seen (at 20 % as delivery below one; at 5 % as the
    retransmissions' delay, since a 5 s flight at 5 % may have no stall at all: one in the suite applied 960 of 961;
    a stall past the bridge's timeout that the flight survives is warned of), the flight lands or aborts naming the
    bridge with the fans at zero, no command older than the bridge's bound is applied, the log is whole."""
    run = fly(tmp_path, *SHORT_LINE, overlay=overlay(impairment, "tls", whole_line=True))
    assert run.returncode in (0, 3), run.stdout[-3000:]
    assert_no_late_command_applied(run)
    assert_log_complete(run)
    stopped = (run.directory / f"{run.log.stem}.link.log").read_text()
    assert '"dropped": {"in": ' in stopped  # the kernel dropped packets each way
    link = run.printed_manifest().blimps[0].link
    assert link is not None and link.delivery_ratio is not None and link.delay_p99_ms is not None
    assert least_applied < link.delivery_ratio <= 1.0
    if stalls:
        assert link.delivery_ratio < 1.0
    else:  # 5 +- 5 ms each way tops out at 10 ms; a lost segment's retransmission adds a round trip or more
        assert link.delay_p99_ms > 10.0, link
    health = [(t, r) for t, r in read_records(run.log, [LinkHealthRecord]) if isinstance(r, LinkHealthRecord)]
    aborts = [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    if aborts:
        assert "bridge lost" in aborts[0].reason
        assert run.motor_packets()[-1][1]  # the fans ended at zero
    status = run.records(BridgeStatusRecord)
    timed_out = status[-1].trips[0] > 0 if status else False
    if timed_out and not aborts:  # a stall past the bridge's timeout, flown through: the station warned of it
        assert any("command gap" in w for _, h in health for w in h.warnings)


@needs_netns
def test_random_loss_over_quic_is_recovered_within_a_round_trip(tmp_path):
    """20 % loss over QUIC (the default transport): a lost packet is resent after QUIC's probe timeout, which follows
    the measured round trip (ms on this veth), not TCP's 200 ms floor, so the flight lands with nearly every
    command applied (the bench: 99.3-100 % at 20 %, docs/timing.md), no late command applied, the log whole."""
    run = fly(tmp_path, *SHORT_LINE, overlay=overlay("loss=20%"))
    assert run.returncode == 0, run.stdout[-3000:]
    stopped = (run.directory / f"{run.log.stem}.link.log").read_text()
    assert '"dropped": {"in": ' in stopped
    link = run.printed_manifest().blimps[0].link
    assert link is not None and link.delivery_ratio is not None and link.delivery_ratio > 0.9
    assert_no_late_command_applied(run)
    assert_log_complete(run)


@needs_netns
def test_quic_flies_a_wifi_profile_through_the_datagram_relay(tmp_path):
    """wifi-busy (3 % loss, 5 +- 5 ms each way, 30 ms bursts) over QUIC: the delay and jitter are the link process's
    datagram relay's (this kernel has no netem), one flow for the bridge, both ways; the flight lands, the loss is
    the kernel's, no late command is applied and the log is whole."""
    run = fly(tmp_path, *SHORT_LINE, overlay=overlay("wifi-busy", "quic"))
    assert run.returncode == 0, run.stdout[-3000:]
    stopped = json.loads((run.directory / f"{run.log.stem}.link.log").read_text().split("stopped ", 1)[1])
    relay = stopped["relay"]
    assert relay["kind"] == "datagram" and relay["flows"] >= 1
    assert relay["datagrams_up"] > 500 and relay["datagrams_down"] > 500  # commands one way, IMU and status back
    assert stopped["dropped"]["in"] + stopped["dropped"]["out"] > 0
    timing = run.records(BridgeTimingRecord)
    one_way_ms = sorted((r.t_received - r.t_sent) * 1e3 for r in timing)
    assert one_way_ms[len(one_way_ms) // 2] >= 3.0  # the relay's 5 +- 5 ms (in order) is in every command's transit
    assert "fans stopped on purpose by the station: landed" in (
        run.directory / f"{run.log.stem}.bridge-01.log").read_text()
    assert_no_late_command_applied(run)
    assert_log_complete(run)


@needs_netns
def test_a_200ms_blackout_is_ridden_through(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=overlay("blackout=200ms@3s"))
    assert run.returncode == 0, run.stdout[-3000:]
    (on, off), = outages(run)
    assert 0.19 <= off - on <= 0.22
    assert not [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    status = run.records(BridgeStatusRecord)
    assert status[-1].trips[0] == 0  # no command timeout at the bridge
    assert {st.stop_reason for st in status if st.state == "active"} == {"none"}
    bridge_log = (run.directory / f"{run.log.stem}.bridge-01.log").read_text()
    assert "fans stopped on purpose by the station: landed" in bridge_log  # the end: a deliberate stop, said as one
    assert "failsafe: timeout" not in bridge_log
    assert_no_late_command_applied(run)
    assert_log_complete(run)
    link = run.printed_manifest().blimps[0].link
    assert link is not None and link.longest_gap_ms is not None
    assert 180 <= link.longest_gap_ms < TIMEOUT_S * 1e3  # the blackout, seen at the bridge, under its timeout
    # The runtime assurance hands over to the backup once nothing was applied for rta.command_gap_s (0.15 s), in
    # the blackout, and back to the nominal controller after it (docs/link.md section 3).
    rta = [(t, e.reason) for t, e in read_records(run.log, [EventRecord])
           if isinstance(e, EventRecord) and e.kind == EventKind.RTA]
    engaged = [t for t, why in rta if why.startswith("backup: fault: command link gap of")]
    assert engaged and on + COMMAND_GAP_S - 0.03 <= engaged[0] <= off + 0.05, (on, off, rta)
    assert any(why.startswith("nominal: ") and t > engaged[0] for t, why in rta), rta


@needs_netns
def test_a_1s_blackout_zeroes_the_fans_at_the_bridge_and_the_station_says_why(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=overlay("blackout=1s@3s"))
    assert run.returncode == 3, run.stdout[-3000:]
    (on, _off), = outages(run)  # the flight ends (aborted) before the outage does
    aborts = [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    assert aborts and "bridge lost" in aborts[0].reason
    assert on + 0.25 < aborts[0].t < on + 0.6  # 0.5 s without a status; the last came up to 0.2 s before it
    fans_off = run.fans_off_after(on)
    # Nothing from the station crosses the blackout: the zeros are the bridge's own, at its command timeout.
    assert fans_off and on + TIMEOUT_S - 0.06 <= fans_off[0] <= on + TIMEOUT_S + 0.1
    bridge_log = (run.directory / f"{run.log.stem}.bridge-01.log").read_text()
    assert "failsafe: timeout (fans to zero)" in bridge_log  # the bridge's own words: a lost link, not a stop
    assert "stopped on purpose" not in bridge_log.split("failsafe: timeout")[0]
    assert_no_late_command_applied(run)
    assert_log_complete(run)


def test_without_what_it_needs_the_flight_stops_before_anything_starts_and_says_what(tmp_path):
    """No `ip` and no `nft` on the PATH (as on a machine without iproute2 and nftables): exit 2, the missing pieces
    named, no log made."""
    env = dict(os.environ, PATH=str(Path(sys.executable).parent))
    log = tmp_path / "f.mcap"
    out = subprocess.run([sys.executable, "-m", "groundstation", "fly", "--emulator", "--dashboard", "off", "--log",
                          str(log), "--set", "emulator.link.impairment=wifi-good"], capture_output=True, text=True,
                         timeout=60, env=env)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "emulator.link.impairment needs" in out.stderr
    assert "the `ip` command (iproute2)" in out.stderr and "apt-get install nftables" in out.stderr
    assert not log.exists()
