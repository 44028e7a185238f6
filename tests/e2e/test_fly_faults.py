"""Fault injection against `groundstation fly --emulator`: each fault ends in the safe outcome, with its reason logged."""

from __future__ import annotations

import os
import signal
import time

import pytest
from flight_harness import fly, short_line, start_flight

from groundstation.records import BridgeStatusRecord, LogEnd, MocapRecord, RatesSource, SafetyState

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

SHORT_LINE = ["--trajectory", "line", "--speed", "4", "--rate", "100"]
BASE = short_line()


def with_faults(*faults, **sections):
    overlay = {**short_line(), "emulator": {"faults": list(faults)}}
    overlay.update(sections)
    return overlay


def abort_reason(run) -> str:
    aborts = [e for e in run.transitions() if e.state == SafetyState.ABORTED]
    assert aborts, f"no abort; events: {run.events()}"
    return aborts[0].reason


def test_tracking_lost_for_half_a_second_is_ridden_through(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=with_faults({"kind": "tracking_lost", "start_s": 3.0, "duration_s": 0.5}))
    assert run.returncode == 0, run.stdout[-3000:]
    assert not [e for e in run.events() if e.state == SafetyState.ABORTED]
    coasting = [t for t in run.ticks() if t.safety == SafetyState.FLYING and t.coasting]
    assert 30 <= len(coasting) <= 70  # ~0.5 s at 100 Hz: the estimator carried the state through
    assert sum(1 for r in run.records(MocapRecord) if not r.tracking_valid) > 40


def test_tracking_lost_for_three_seconds_aborts(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=with_faults({"kind": "tracking_lost", "start_s": 3.0, "duration_s": 3.0}))
    assert run.returncode == 3
    assert "tracking lost" in abort_reason(run)
    assert run.motor_packets()[-1][1]  # the fans were told zero


def test_frozen_mocap_stream_aborts(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=with_faults({"kind": "freeze", "start_s": 3.0, "duration_s": 3.0}))
    assert run.returncode == 3
    assert "mocap stale" in abort_reason(run)


def test_silent_imu_falls_back_to_mocap_rates_then_aborts(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=with_faults({"kind": "imu_silent", "start_s": 3.0, "duration_s": 3.0}))
    assert run.returncode == 3
    assert "IMU stale" in abort_reason(run)
    assert any(t.rates_source == RatesSource.MOCAP and t.safety == SafetyState.FLYING for t in run.ticks())  # said so


def test_garbage_on_the_natnet_port_is_counted_and_flown_through(tmp_path):
    run = fly(tmp_path, *SHORT_LINE, overlay=with_faults({"kind": "garbage", "start_s": 2.0, "duration_s": 4.0}))
    assert run.returncode == 0, run.stdout[-3000:]
    assert run.deadline().natnet["malformed"] > 50


def test_estop_message_mid_flight_cuts_the_fans_and_latches(tmp_path):
    """A dashboard's e-stop (the flight's own dashboard certificate, over the secured link) aborts the flight; the
    flight was secured end to end (mutual TLS, authenticated commands) and its throw-away PKI is gone after it."""
    import yaml

    from firmware_bridge.shared.security import DASHBOARD
    from firmware_bridge.shared.session import open_session
    from firmware_bridge.shared.settings import LinkSettings
    from firmware_bridge.shared.typed_config import build
    from firmware_bridge.shared.wire import STATUS_FLAG_INSECURE, EStopSource, RejectReason, encode_estop

    run = start_flight(tmp_path, *SHORT_LINE, overlay=BASE)
    try:
        run.wait_state(SafetyState.FLYING)
        time.sleep(1.0)
        info = run.run_info()
        assert info.link_security == "tls" and info.endpoints[0].startswith("quic/") and info.pki is not None  # the default
        pki = info.pki
        link = build(LinkSettings, yaml.safe_load((pki / "link.yaml").read_text())["link"])
        with open_session(connect=info.endpoints, link=link, role=DASHBOARD) as s:
            pub = s.declare_publisher("blimp/01/estop")
            time.sleep(0.3)
            t_sent = time.monotonic()
            pub.put(encode_estop(EStopSource.OPERATOR, 7))
            time.sleep(0.3)
        run.finish()
    finally:
        run.kill_leftovers()
    assert run.returncode == 3
    assert "e-stop" in abort_reason(run)
    fans_off = run.fans_off_after(t_sent)
    assert fans_off and fans_off[0] - t_sent < 0.3
    assert not pki.parent.exists()  # the flight's keys were removed with it
    status = run.records(BridgeStatusRecord)
    assert status and not any(st.flags & STATUS_FLAG_INSECURE for st in status)
    assert status[-1].accepted > 100 and status[-1].links[0] == 1
    auth = [int(r) for r in (RejectReason.BAD_MAC, RejectReason.BAD_NONCE, RejectReason.EPOCH_REUSED, RejectReason.EPOCH_BUSY)]
    assert sum(status[-1].rejected[i] for i in auth) == 0  # the station's every command was authenticated


def test_bridge_killed_is_noticed_within_1_5_s(tmp_path):
    run = start_flight(tmp_path, *SHORT_LINE, overlay=BASE)
    try:
        run.wait_state(SafetyState.FLYING)
        time.sleep(1.0)
        t_kill = time.monotonic()
        bridge = run.run_info().children["bridge-01"]  # a blimp is a fleet of one: its bridge is named by its id
        assert bridge is not None
        os.kill(bridge, signal.SIGKILL)
        run.finish()
    finally:
        run.kill_leftovers()
    assert run.returncode == 3
    reason = abort_reason(run)
    assert "bridge lost" in reason
    t_abort = next(e.t for e in run.events() if e.state == SafetyState.ABORTED)
    assert t_abort - t_kill < 1.5


def test_ground_station_killed_fans_zero_within_300_ms(tmp_path):
    run = start_flight(tmp_path, *SHORT_LINE, overlay=BASE)
    try:
        run.wait_state(SafetyState.FLYING)
        time.sleep(1.5)
        t_kill = time.monotonic()
        os.kill(run.proc.pid, signal.SIGKILL)
        run.finish()
        emulator = run.run_info().children["emulator"]
        assert emulator is not None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # the emulator lingers, records the bridge's failsafe, then exits
            try:
                os.kill(emulator, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
    finally:
        run.kill_leftovers()
    packets = run.motor_packets()
    before = [off for t, off in packets if t_kill - 0.5 < t < t_kill]
    assert before and not all(before)  # the fans were running when the ground station died
    fans_off = [t for t, off in packets if off and t > t_kill]
    assert fans_off, "the bridge never zeroed the fans"
    assert fans_off[0] - t_kill < 0.3
    assert all(off for t, off in packets if t > fans_off[0])  # and they stayed at zero


def test_ctrl_c_lands_safely(tmp_path):
    run = start_flight(tmp_path, *SHORT_LINE, overlay=BASE)
    try:
        run.wait_state(SafetyState.FLYING)
        time.sleep(1.0)
        t_int = time.monotonic()
        run.proc.send_signal(signal.SIGINT)
        run.finish()
    finally:
        run.kill_leftovers()
    assert run.returncode == 3
    assert "Ctrl-C" in abort_reason(run)
    fans_off = run.fans_off_after(t_int)
    assert fans_off and fans_off[0] - t_int < 0.3
    for pid in run.run_info().children.values():  # every child was stopped
        if pid:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    assert run.records(LogEnd)  # the log was closed properly


def test_an_existing_log_is_refused_before_anything_starts(tmp_path):
    """A flight log is never overwritten: the flight is refused with one line, and no child is started."""
    existing = tmp_path / "flight.mcap"
    existing.write_bytes(b"an earlier flight")
    run = fly(tmp_path, *SHORT_LINE, timeout_s=30.0)
    assert run.returncode == 2
    assert "already exists" in run.stdout and "Traceback" not in run.stdout
    assert existing.read_bytes() == b"an earlier flight"
    assert not (tmp_path / "flight.run.json").exists()  # written only once the children run
    assert not (tmp_path / "flight.motor.csv").exists()
