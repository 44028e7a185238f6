"""Link health from what the station sends and the bridge reports (groundstation/flight/link_health.py), on a
simulated link: a bridge whose clock is an hour off ours, commands at 100 Hz, IMU at 100 Hz, status at 5 Hz."""

from __future__ import annotations

import re

import pytest

from firmware_bridge.shared import wire
from groundstation.config import LinkHealthSettings
from groundstation.flight.interfaces import ImuSample, LinkInputs
from groundstation.flight.link_health import LinkHealth

BRIDGE_AHEAD_S = 3600.0  # the bridge's clock minus ours: the figures must not depend on it
UP_S = 0.0005  # bridge -> station transit (the one-way clock's bias)


class FakeLink:
    """Drives a LinkHealth as the pilot does: one poll per 10 ms tick, then the command."""

    def __init__(self, settings: LinkHealthSettings | None = None) -> None:
        self.health = LinkHealth(settings or LinkHealthSettings(), imu_rate_hz=100.0, status_rate_hz=5.0)
        self.t = 100.0
        self.seq = 0
        self.in_flight: list[tuple[float, wire.CommandTiming]] = []  # (arrival here, timing)

    def run(self, seconds: float, *, delay_s=lambda seq: 0.002, lost=lambda seq: False, downlink=True,
            armed: bool = True) -> None:
        for _ in range(round(seconds / 0.01)):
            self.t += 0.01
            inputs = LinkInputs()
            if downlink:
                pub = self.t - UP_S + BRIDGE_AHEAD_S
                packet = wire.ImuPacket(self.seq, int(pub * 1e9), int(pub * 1e9), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0))
                inputs.imu.append(ImuSample(self.seq, self.t, self.t, packet))
                if self.seq % 20 == 0:
                    inputs.status, inputs.status_arrival = object(), self.t  # type: ignore[assignment]
                inputs.timing = [tm for at, tm in self.in_flight if at <= self.t]
                self.in_flight = [(at, tm) for at, tm in self.in_flight if at > self.t]
            self.health.observe(inputs)
            self.seq += 1
            self.health.command_sent(self.seq, self.t, armed)
            if armed and not lost(self.seq):
                rx = self.t + delay_s(self.seq)
                timing = wire.CommandTiming(self.seq, int(self.t * 1e9), int((rx + BRIDGE_AHEAD_S) * 1e9), 0)
                self.in_flight.append((rx + UP_S, timing))

    def figures(self):
        return self.health.figures(self.t, 120.0)


def test_a_clean_link_is_all_delivered_with_its_delay_and_no_warning():
    link = FakeLink()
    link.run(3.0)
    f = link.figures()
    assert f.delivery_ratio == pytest.approx(1.0)
    assert f.delay_p50_ms == pytest.approx(2.0 + UP_S * 1e3, abs=0.01)  # high by the uplink's minimum, as documented
    assert f.longest_gap_ms == pytest.approx(10.0, abs=0.1)
    assert f.imu_ratio == pytest.approx(1.0, abs=0.02) and f.status_ratio == pytest.approx(1.0, abs=0.1)
    assert f.warnings == ()


def test_lost_commands_lower_the_delivery_ratio_and_warn():
    link = FakeLink()
    link.run(4.0, lost=lambda seq: seq % 5 == 0)  # 20 %
    f = link.figures()
    assert f.delivery_ratio == pytest.approx(0.8, abs=0.02)
    assert any(w.startswith("commands applied 80%") for w in f.warnings)
    summary = link.health.summary(link.t)
    assert summary.delivery_ratio == pytest.approx(0.8, abs=0.01) and summary.commands_sent > 350


def test_jitter_shows_in_the_p99_and_warns_past_the_threshold():
    link = FakeLink()
    link.run(3.0, delay_s=lambda seq: 0.030 if seq % 10 == 0 else 0.002)
    f = link.figures()
    assert f.delay_p50_ms == pytest.approx(2.5, abs=0.1)
    assert f.delay_p99_ms == pytest.approx(30.5, abs=0.1)
    assert any(re.match(r"command delay p99 3[01] ms > 10 ms", w) for w in f.warnings), f.warnings


def test_a_blackout_is_the_longest_gap_and_an_open_one_counts_while_it_lasts():
    link = FakeLink()
    link.run(1.0)
    link.run(0.4, lost=lambda seq: True, downlink=False)  # nothing either way
    open_gap = link.figures()
    assert open_gap.longest_gap_ms is not None and open_gap.longest_gap_ms > 390
    assert any("command gap" in w for w in open_gap.warnings)
    link.run(1.0)
    after = link.figures()
    assert after.longest_gap_ms == pytest.approx(410.0, abs=11)
    assert link.health.summary(link.t).longest_gap_ms == pytest.approx(410.0, abs=11)


def test_a_silent_downlink_warns_of_the_imu_and_the_status():
    link = FakeLink()
    link.run(2.0)
    link.run(1.5, downlink=False)
    warnings = " / ".join(link.figures().warnings)
    assert "IMU" in warnings and "bridge status" in warnings


def test_disarmed_commands_are_not_judged_and_nothing_warns_before_the_bridge_is_heard():
    link = FakeLink()
    link.run(2.0, armed=False, downlink=False)
    f = link.health.figures(link.t, None)
    assert f.delivery_ratio is None and f.imu_ratio is None and f.warnings == ()


def test_mocap_outside_its_band_warns():
    link = FakeLink()
    link.run(1.0)
    assert any(w.startswith("mocap 60 Hz outside 80-130 Hz") for w in link.health.figures(link.t, 60.0).warnings)


def test_the_command_gap_the_runtime_assurance_hands_over_on():
    """`command_gap_s`: while armed, the time since the bridge last applied a command (on our clock), or since the
    armed spell began; 0 when disarmed, and before the bridge ever echoed one (nothing to judge it by)."""
    link = FakeLink()
    link.run(0.5, armed=False)
    assert link.health.command_gap_s(link.t) == 0.0
    link.run(0.5)
    assert link.health.command_gap_s(link.t) < 0.015  # applied 2 ms after sending, echoed 0.5 ms later
    link.run(0.2, lost=lambda seq: True)  # the uplink loses everything for 0.2 s
    assert link.health.command_gap_s(link.t) == pytest.approx(0.2 - 0.002 - UP_S + 0.002, abs=0.011)
    link.run(0.05)  # through again
    assert link.health.command_gap_s(link.t) < 0.015
    link.run(0.3, armed=False)  # disarmed: no gap, and the next armed spell counts from its own start
    assert link.health.command_gap_s(link.t) == 0.0
    link.run(0.05, lost=lambda seq: True)
    assert link.health.command_gap_s(link.t) == pytest.approx(0.04, abs=0.011)
    silent = LinkHealth(LinkHealthSettings(), imu_rate_hz=100.0, status_rate_hz=5.0)
    silent.command_sent(1, 1.0, True)
    assert silent.command_gap_s(5.0) == 0.0  # no echo ever: not judged
