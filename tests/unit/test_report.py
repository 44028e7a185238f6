"""`groundstation report`: every figure checked against a synthetic flight log whose numbers were chosen, a real
log from `groundstation sim --log` (missing channels), truncated and non-log files, --json and the PNG figures.

The synthetic flight (100 Hz, 1000 ticks): 100 ticks armed, 800 flying, 100 landing. While flying the position
is 0.1 m off the reference and the yaw 1 deg; otherwise 0.3 m and 2 deg. One tick (950) has no state. Roll peaks
at 4 deg while flying (4.5 deg armed/landing), pitch is 3 deg with 3 flying ticks at 6 deg (beyond the 5 deg
limit). Stage latencies are fixed per tick (below); tick 300 follows a swallowed release, ticks 500 and 501
publish after the next release: 3 deadline misses, longest streak 2.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from groundstation.analysis.report import FlightReport, ReportError, build_report
from groundstation.analysis.report_latency import BridgeTimes, TickTimes, stage_latencies
from groundstation.analysis.report_plots import write_plots
from groundstation.analysis.report_text import format_report
from groundstation.cli import main
from groundstation.logs.flightlog import FlightLog, flight_metadata
from groundstation.logs.format import FlightLogError
from groundstation.logs.paper_csv import paper_csv_metrics
from groundstation.realtime.loop import DeadlineMonitor

N, RATE, DT, T0 = 1000, 100.0, 0.01, 1000.0
FLYING = range(100, 900)
EMPTY_TICK = 950
SWALLOWED_BEFORE, OVERRUNS = 300, (500, 501)
# exposure -> arrival: 2 ms, 7 ms on 9 ticks, 20 ms on one.
SLOW_ARRIVAL, SLOWEST_ARRIVAL = tuple(range(10, 900, 100)), 555
BRIDGE_RX_S, BRIDGE_SERIAL_S = 0.0015, 0.00025
CONFIG = {"controller": {"cbf": {"phi_limit_deg": 5.0, "theta_limit_deg": 5.0}}, "loop": {"rate_hz": RATE}}


# ------------------------------------------------------------------------------------------------ the synthetic log
def stage_seconds(i: int) -> dict[str, float]:
    """The chosen latencies of tick i."""
    return {
        "lateness": 0.003 if i % 100 == 50 else 0.0002,
        "exposure_to_arrival": 0.020 if i == SLOWEST_ARRIVAL else 0.007 if i in SLOW_ARRIVAL else 0.002,
        "arrival_to_estimate": 0.0005,
        "estimate_to_command": 0.001,
        "command_to_publish": 0.0101 if i in OVERRUNS else 0.0001,
        "compute": 0.001 + (i % 10) * 0.0001,  # 1.0 .. 1.9 ms, 100 ticks each
    }


def phase(i: int) -> str:
    return "armed" if i < FLYING.start else "flying" if i in FLYING else "landing"


def synthetic_ticks() -> list[tuple[float, dict]]:
    ticks = []
    for i in range(N):
        k = i + (1 if i >= SWALLOWED_BEFORE else 0)
        t_release = T0 + k * DT
        t_flight = t_release - (T0 + FLYING.start * DT)
        s = stage_seconds(i)
        t_start = t_release + s["lateness"]
        t_estimate = t_start + 0.0001
        arrival = t_estimate - s["arrival_to_estimate"]
        exposure = arrival - s["exposure_to_arrival"]
        t_control = t_estimate + s["estimate_to_command"]
        t_publish = t_control + s["command_to_publish"]
        flying = phase(i) == "flying"
        ref = [0.5 * math.sin(t_flight), 0.3 * t_flight, -1.0, 0.2]
        offset, yaw_off = (0.1, 1.0) if flying else (0.3, 2.0)
        roll = 4.0 * math.sin(2 * math.pi * t_flight / 4.0) if flying else 4.5
        pitch = 6.0 if i in (400, 401, 402) else 3.0
        state = [0.1, 0.0, 0.0, 0.0, 0.0, 0.05, ref[0] + offset, ref[1], ref[2],
                 math.radians(roll), math.radians(pitch), ref[3] + math.radians(yaw_off)]
        if flying and i % 4 == 0:
            status, active = "solved", ["cbf_theta"]
        elif flying and i % 40 == 1:
            status, active = "infeasible_relaxed", ["cbf_phi", "cbf_theta"]
        else:
            status, active = "inactive", []
        ticks.append((t_release, {
            "k": k, "t_release": t_release, "t_start": t_start, "t_publish": t_publish, "t_flight": t_flight,
            "state": None if i == EMPTY_TICK else state, "u": [0.0] * 4, "u_nominal": [0.0] * 4, "ref": ref,
            "ref_dot": [0.0] * 4, "ref_ddot": [0.0] * 4, "error": [offset, 0.0, 0.0, 0.0], "compute_s": s["compute"],
            "cbf_status": status, "cbf_active": active, "safety": phase(i), "controller": "fbl-cbf", "dt": DT,
            "lateness_s": s["lateness"], "missed": 1 if i == SWALLOWED_BEFORE else 0,
            "mocap_exposure": exposure, "mocap_arrival": arrival, "t_estimate": t_estimate, "t_control": t_control,
        }))
    return ticks


def deadline_record(ticks: list[tuple[float, dict]]) -> dict:
    """What the flight writes at its end: a real DeadlineMonitor fed the ticks' times."""
    monitor = DeadlineMonitor(RATE)
    for _, d in ticks:
        monitor.begin_tick(round(d["t_release"] * 1e9), round(d["t_start"] * 1e9), d["missed"])
        monitor.end_tick(round(d["t_publish"] * 1e9))
    return {"summary": monitor.summary().as_dict(), "histograms": monitor.histoblobs()}


def bridge_status(seq: int, t_sent: float, clock_offset_s: float, trips: list[int], stale: int) -> dict:
    """A decoded BridgeStatus whose echo reports command `seq` (sent at t_sent, ground-station clock)."""
    received_bridge_ns = round((t_sent + BRIDGE_RX_S + clock_offset_s) * 1e9)
    age_us = 1000
    return {"seq": seq, "t_pub_ns": received_bridge_ns + age_us * 1000, "state": 1, "trips": trips,
            "rejected": [0, 0, 0, stale, 0, 0, 0], "last_cmd_seq": seq, "last_cmd_age_us": age_us,
            "last_cmd_latency_us": round(BRIDGE_SERIAL_S * 1e6), "last_cmd_sender_time_ns": round(t_sent * 1e9)}


def write_synthetic(path: Path, *, same_clock: bool = True, bridge_timing: bool = True, deadline: bool = True,
                    missed_key: bool = True, source: str = "lab") -> list[tuple[float, dict]]:
    ticks = synthetic_ticks()
    if not missed_key:
        for _, d in ticks:
            del d["missed"]
    meta = flight_metadata(CONFIG, controller="fbl-cbf", trajectory="helix", rate_hz=RATE, source=source,
                           same_clock=same_clock, speed=1.0)
    start = T0 + FLYING.start * DT
    with FlightLog(path, meta, flush_interval_s=0.05) as log:
        log.write("event", start, {"state": "flying", "reason": "take-off: trajectory started"})
        for i, (t, d) in enumerate(ticks):
            log.write("tick", t, d)
            log.write("truth", t, {"state": truth_state(d)})
            if bridge_timing and phase(i) == "flying":
                log.write("bridge_timing", d["t_publish"] + BRIDGE_RX_S, {
                    "seq": i, "t_sent": d["t_publish"], "t_received": d["t_publish"] + BRIDGE_RX_S,
                    "t_written": d["t_publish"] + BRIDGE_RX_S + BRIDGE_SERIAL_S})
            if i in FLYING and i % 16 == 0:
                # Each command reported twice (statuses outpace nothing here): the report must count it once.
                offset = 0.0 if same_clock else 5.0
                trips, stale = ([0, 0, 0, 0], 0) if i < 500 else ([1, 0, 0, 0], 2)
                for _ in range(2):
                    log.write("bridge_status", t, bridge_status(i, d["t_publish"], offset, trips, stale))
            if i == 600:
                log.write("event", t, {"kind": "fault", "reason": "imu stale for 0.30 s"})
        log.write("event", start + 8.0, {"state": "landing", "reason": "trajectory finished"})
        if deadline:
            log.write("deadline", ticks[-1][0] + DT, deadline_record(ticks))
    return ticks


def truth_state(d: dict) -> list[float]:
    """The estimate plus known errors: vx 0.02 m/s, wz 1 deg/s (the estimate of tick 950 is missing)."""
    state = d["state"] or [0.0] * 12
    return [state[0] + 0.02, *state[1:5], state[5] + math.radians(1.0), *state[6:]]


def nearest_rank(values: list[float], p: float) -> float:
    ordered = sorted(values)
    return ordered[max(math.ceil(p / 100 * len(ordered) - 1e-9), 1) - 1]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> tuple[Path, FlightReport]:
    path = tmp_path_factory.mktemp("report") / "synthetic.mcap"
    write_synthetic(path)
    return path, build_report(path)


def stage(report: FlightReport, name: str):
    return next(s for s in report.latency if s.name == name)


# ------------------------------------------------------------------------------------------------ tracking
def test_tracking_metrics_over_flying_and_all_rows(synthetic):
    _, r = synthetic
    flying, rows = r.tracking.flying, r.tracking.all_rows
    assert flying.samples == 800
    assert flying.mean_position_error_m == pytest.approx(0.1, rel=1e-9)
    assert flying.rms_position_error_m == pytest.approx(0.1, rel=1e-9)
    assert flying.mean_yaw_error_deg == pytest.approx(1.0, rel=1e-9)
    assert flying.peak_roll_deg == pytest.approx(4.0, rel=1e-9)
    assert flying.peak_pitch_deg == pytest.approx(6.0, rel=1e-9)
    others = 199  # armed and landing rows, less the tick without a state
    assert rows.samples == 800 + others and r.tracking.excluded_rows == 1
    assert rows.mean_position_error_m == pytest.approx((800 * 0.1 + others * 0.3) / 999, rel=1e-9)
    assert rows.rms_position_error_m == pytest.approx(math.sqrt((800 * 0.01 + others * 0.09) / 999), rel=1e-9)
    assert rows.mean_yaw_error_deg == pytest.approx((800 * 1.0 + others * 2.0) / 999, rel=1e-9)
    assert rows.peak_roll_deg == pytest.approx(4.5, rel=1e-9)


def test_estimator_error_against_the_truth_channel(synthetic):
    _, r = synthetic
    e = r.tracking.estimator
    assert e.samples == N - 1
    assert e.velocity_rms_mps == pytest.approx(0.02, rel=1e-6)
    assert e.rate_rms_dps == pytest.approx(1.0, rel=1e-6)
    assert e.position_rms_m == pytest.approx(0.0, abs=1e-12)
    assert r.tracking.flying_truth.mean_position_error_m == pytest.approx(0.1, rel=1e-9)


def test_cbf_activity_counts_statuses_and_constraints(synthetic):
    _, r = synthetic
    c = r.cbf
    assert c.ticks == N and c.enforced
    assert c.by_status == {"inactive": 780, "solved": 200, "infeasible_relaxed": 20}
    assert c.engaged == 220 and c.engaged_fraction == pytest.approx(0.22)
    assert c.constraints == {"cbf_phi": 20, "cbf_theta": 220}
    assert (c.phi_limit_deg, c.theta_limit_deg) == (5.0, 5.0)
    assert (c.roll_beyond_limit, c.pitch_beyond_limit) == (0, 3)


def test_safety_events_final_state_and_bridge(synthetic):
    _, r = synthetic
    s = r.safety
    assert [(e.state, e.kind) for e in s.events] == [("flying", "transition"), (None, "fault"), ("landing", "transition")]
    assert s.events[0].t_s == pytest.approx(0.0, abs=1e-9)
    assert s.events[2].t_s == pytest.approx(8.0, abs=1e-9)
    assert s.events[2].reason == "trajectory finished"
    assert s.final_state == "landing"
    assert s.ticks_by_state == {"armed": 100, "flying": 800, "landing": 100}
    assert s.bridge.last_state == "active"
    assert s.bridge.trips == {"timeout": 1} and s.bridge.rejected == {"stale": 2}


# ------------------------------------------------------------------------------------------------ latency
def test_stage_latencies_are_the_chosen_ones(synthetic):
    _, r = synthetic
    e2a = stage(r, "exposure_to_arrival").stats
    assert e2a.count == N
    # 990 x 2 ms, 9 x 7 ms, 1 x 20 ms: p50 = p90 = p99 = 2, p99.9 = 7 (rank 999), max 20.
    for got, want in ((e2a.p50_ms, 2.0), (e2a.p90_ms, 2.0), (e2a.p99_ms, 2.0), (e2a.p999_ms, 7.0), (e2a.max_ms, 20.0)):
        assert got == pytest.approx(want, abs=1e-6)
    assert stage(r, "arrival_to_estimate").stats.max_ms == pytest.approx(0.5, abs=1e-6)
    assert stage(r, "estimate_to_command").stats.p50_ms == pytest.approx(1.0, abs=1e-6)
    c2p = stage(r, "command_to_publish").stats
    assert (c2p.p99_ms, c2p.p999_ms, c2p.max_ms) == pytest.approx((0.1, 10.1, 10.1), abs=1e-6)
    compute = stage(r, "compute").stats
    assert (compute.p50_ms, compute.p90_ms, compute.p99_ms, compute.max_ms) == pytest.approx((1.4, 1.8, 1.9, 1.9), abs=1e-6)
    lateness = stage(r, "release_lateness").stats
    # 10 late ticks of 1000: p99 (rank 990) is still on time, p99.9 (rank 999) is late.
    assert (lateness.p99_ms, lateness.p999_ms, lateness.max_ms) == pytest.approx((0.2, 3.0, 3.0), abs=1e-6)


def test_bridge_and_end_to_end_stages_from_bridge_timing(synthetic):
    _, r = synthetic
    rx, serial, e2e = (stage(r, n) for n in ("publish_to_bridge", "bridge_to_serial", "exposure_to_serial"))
    assert rx.source == "bridge_timing" and rx.stats.count == 800
    assert (rx.stats.p50_ms, rx.stats.max_ms) == pytest.approx((1.5, 1.5), abs=1e-6)
    assert serial.stats.p999_ms == pytest.approx(0.25, abs=1e-6)
    # End to end = exposure -> published + 1.75 ms, over the 800 flying ticks that sent a bridge_timing.
    ground = [sum(stage_seconds(i)[k] for k in ("exposure_to_arrival", "arrival_to_estimate", "estimate_to_command",
                                                  "command_to_publish")) * 1e3 for i in FLYING]
    assert e2e.stats.count == 800
    for p, got in ((50, e2e.stats.p50_ms), (99, e2e.stats.p99_ms), (99.9, e2e.stats.p999_ms)):
        assert got == pytest.approx(nearest_rank(ground, p) + 1.75, abs=1e-6)
    assert e2e.stats.max_ms == pytest.approx(max(ground) + 1.75, abs=1e-6)


def test_without_same_clock_the_cross_clock_stages_wait_for_an_offset(tmp_path):
    path = tmp_path / "two-clocks.mcap"
    write_synthetic(path, same_clock=False, bridge_timing=False)
    r = build_report(path)
    rx, serial = stage(r, "publish_to_bridge"), stage(r, "bridge_to_serial")
    assert rx.stats is None and "same_clock" in rx.note and stage(r, "exposure_to_serial").stats is None
    # From the status echoes, each reported command counted once (50 commands, each status written twice).
    assert serial.source == "bridge_status" and serial.stats.count == 50
    assert serial.stats.max_ms == pytest.approx(0.25, abs=1e-6)
    shifted = build_report(path, bridge_clock_offset_s=5.0)
    rx = stage(shifted, "publish_to_bridge").stats
    assert rx.count == 50 and (rx.p50_ms, rx.max_ms) == pytest.approx((1.5, 1.5), abs=1e-3)
    assert stage(shifted, "exposure_to_serial").stats.count == 50


def test_commands_join_their_tick_by_seq_before_time():
    n = 4
    nan = np.full(n, math.nan)
    published = 100.0 + DT * np.arange(n)
    exposure = published - np.array([0.010, 0.020, 0.030, 0.040])
    ticks = TickTimes(t_release=nan, t_start=nan, t_publish=published, t_estimate=nan, t_control=nan,
                      mocap_exposure=exposure, mocap_arrival=nan, lateness=nan, compute=nan, dt=np.full(n, DT),
                      k=np.arange(n, dtype=float), missed=nan, seq=np.arange(n) + 7.0)
    # Command 8 (tick 1) reported with a send time at tick 2's publish time: its seq decides.
    bridge = BridgeTimes("bridge_timing", seq=np.array([8.0]), t_sent=np.array([published[2]]),
                         t_received=np.array([published[2] + 0.001]), serial_s=np.array([0.0005]))

    def end_to_end(t: TickTimes) -> float:
        stages, _ = stage_latencies(t, bridge, 0.0, simulated=False)
        return next(s for s in stages if s.name == "exposure_to_serial").stats.max_ms

    written = published[2] + 0.0015
    assert end_to_end(ticks) == pytest.approx((written - exposure[1]) * 1e3)
    assert end_to_end(dataclasses.replace(ticks, seq=nan)) == pytest.approx((written - exposure[2]) * 1e3)


# ------------------------------------------------------------------------------------------------ deadlines
def test_deadline_misses_from_the_deadline_record(synthetic):
    _, r = synthetic
    d = r.deadlines
    assert d.source == "from the deadline record"
    assert (d.deadline_misses, d.missed_releases, d.overruns, d.longest_streak) == (3, 1, 2, 2)
    assert (d.ticks, d.releases) == (N, N + 1)
    # The monitor's lateness counts the swallowed release too (coordinated omission): one more sample.
    assert d.monitor["lateness"].count == N + 1 and d.monitor["compute"].count == N


@pytest.mark.parametrize("missed_key", [True, False], ids=["missed-key", "k-gaps"])
def test_deadline_misses_recomputed_from_ticks(tmp_path, missed_key):
    path = tmp_path / "no-deadline.mcap"
    write_synthetic(path, deadline=False, missed_key=missed_key)
    d = build_report(path).deadlines
    assert d.source == "recomputed from the ticks"
    assert (d.deadline_misses, d.missed_releases, d.overruns, d.longest_streak) == (3, 1, 2, 2)
    assert d.releases == N + 1 and d.monitor == {}


# ------------------------------------------------------------------------------------------------ output
def test_terminal_report_fits_100_columns_and_has_every_section(synthetic):
    _, r = synthetic
    text = format_report(r)
    assert max(len(line) for line in text.splitlines()) <= 100
    for heading in ("Tracking", "CBF activity", "Safety (final state: landing)", "Latency per stage", "Deadlines"):
        assert heading in text
    assert "3 misses (swallowed releases 1, overruns 2), longest streak 2" in text
    assert "trajectory finished" in text and "TRUNCATED" not in text


def test_json_output_is_strict_and_carries_the_numbers(synthetic, capsys):
    path, _ = synthetic
    assert main(["report", str(path), "--json"]) == 0

    def refuse(token):
        raise AssertionError(f"non-strict JSON token {token}")

    out = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert out["tracking"]["flying"]["mean_position_error_m"] == pytest.approx(0.1)
    assert out["deadlines"]["deadline_misses"] == 3
    stages = {s["name"]: s for s in out["latency"]}
    assert stages["exposure_to_arrival"]["stats"]["p999_ms"] == pytest.approx(7.0)
    assert out["log"]["same_clock"] is True and out["log"]["same_clock_inferred"] is False


def test_plots_are_written_as_png(synthetic, tmp_path):
    _path, r = synthetic
    written = write_plots(r, tmp_path / "figures")
    assert [p.name for p in written] == ["synthetic-path.png", "synthetic-attitude.png", "synthetic-latency.png"]
    for p in written:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_plots_without_matplotlib_say_how_to_get_it(synthetic, tmp_path, monkeypatch):
    _, r = synthetic
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(ReportError, match="matplotlib"):
        write_plots(r, tmp_path)


# ------------------------------------------------------------------------------------------------ bad and partial logs
def test_a_file_that_is_not_a_log_is_refused_clearly(tmp_path, capsys):
    path = tmp_path / "notes.mcap"
    path.write_text("not a flight log\n")
    with pytest.raises(FlightLogError, match="not a flight log"):
        build_report(path)
    assert main(["report", str(path)]) == 1
    assert "not a flight log" in capsys.readouterr().err


def test_ticks_with_missing_keys_and_an_abort_after_the_last_tick(tmp_path):
    path = tmp_path / "sparse.mcap"
    meta = flight_metadata({}, controller="lqr", trajectory="line", rate_hz=50.0)
    with FlightLog(path, meta) as log:
        for k in range(5):
            log.write("tick", 1.0 + 0.02 * k, {"k": k, "safety": "flying", "state": [math.nan] * 12})
        for k in range(5, 8):  # a placeholder state before the estimator has a pose: not an estimate
            log.write("tick", 1.0 + 0.02 * k, {"k": k, "safety": "flying", "state": [0.0] * 12, "valid": False,
                                               "t_flight": 0.02 * k, "ref": [0.0, 0.0, -1.0, 0.0]})
        log.write("event", 1.5, {"state": "aborted", "reason": "e-stop key"})
        log.write("deadline", 1.6, {"summary": "not a summary"})  # malformed: misses come from the ticks
    r = build_report(path)
    assert r.safety.final_state == "aborted" and r.safety.events[0].reason == "e-stop key"
    assert r.tracking.all_rows is None and r.tracking.flying is None and r.cbf.ticks == 0
    assert r.tracking.excluded_rows == 3
    assert all(s.stats is None for s in r.latency)
    assert r.deadlines.source == "recomputed from the ticks" and r.deadlines.ticks == 8
    assert r.log.same_clock is False and r.log.same_clock_inferred  # no source, no same_clock: not assumed
    json.dumps(r.as_dict(), allow_nan=False)
    assert "no rows" in format_report(r)
    assert write_plots(r, tmp_path / "figures") == []  # nothing to draw


def test_a_truncated_log_reports_what_it_has(tmp_path):
    path = tmp_path / "whole.mcap"
    ticks = synthetic_ticks()
    meta = flight_metadata(CONFIG, controller="fbl-cbf", trajectory="helix", rate_hz=RATE, source="lab")
    with FlightLog(path, meta, flush_interval_s=0.02) as log:
        for t, d in ticks[:400]:
            log.write("tick", t, d)
        # Give the writer time to close and flush the chunk, so the first 400 ticks are complete on disk.
        time.sleep(0.3)
        first_part = path.stat().st_size
        for t, d in ticks[400:]:
            log.write("tick", t, d)
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(path, cut)
    with open(cut, "r+b") as handle:
        handle.truncate(first_part + 100)
    r = build_report(cut)
    assert not r.log.finalised and r.log.problem
    assert 400 <= r.log.ticks < N
    assert r.tracking.all_rows.samples == r.log.ticks
    assert "TRUNCATED" in format_report(r)


# ------------------------------------------------------------------------------------------------ a real simulated log
@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("sim") / "helix.mcap"
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["sim", "--controller", "fbl-cbf", "--trajectory", "sawtooth", "--speed", "8", "--rate", "50",
                     "--realism", "lab", "--duration", "6", "--log", str(path), "--json"]) == 0
    return path, json.loads(out.getvalue())


def test_sim_log_agrees_with_the_simulator_and_the_paper_csv_export(sim_log, tmp_path):
    path, sim = sim_log
    r = build_report(path)
    assert r.log.ticks == sim["ticks"] and r.log.source == "sim" and r.log.same_clock
    truth = r.tracking.flying_truth  # the simulator's metrics are on the true state
    for key in ("mean_position_error_m", "rms_position_error_m", "mean_yaw_error_deg", "peak_roll_deg", "peak_pitch_deg"):
        assert getattr(truth, key) == pytest.approx(sim[key], rel=1e-12)
    assert r.cbf.engaged_fraction == pytest.approx(sim["cbf_active_fraction"], rel=1e-12)
    assert sum(r.cbf.by_status.values()) == sim["ticks"]
    assert main(["log", "export", str(path), "-o", str(tmp_path / "run.csv")]) == 0
    exported = paper_csv_metrics(tmp_path / "run.csv")
    assert r.tracking.all_rows.mean_position_error_m == pytest.approx(exported.mean_position_error_m, rel=1e-12)
    assert r.tracking.all_rows.peak_pitch_deg == pytest.approx(exported.peak_pitch_deg, rel=1e-12)


def test_sim_log_without_mocap_bridge_or_deadline_channels(sim_log, tmp_path):
    path, sim = sim_log
    r = build_report(path)
    for name in ("exposure_to_arrival", "arrival_to_estimate", "publish_to_bridge", "bridge_to_serial", "exposure_to_serial"):
        assert stage(r, name).stats is None
    assert stage(r, "compute").stats.count == sim["ticks"]
    assert stage(r, "compute").stats.p50_ms == pytest.approx(sim["compute_p50_us"] / 1e3, rel=0.05)
    assert r.deadlines.source == "recomputed from the ticks, simulated clock" and r.deadlines.deadline_misses == 0
    assert r.safety.events == [] and r.safety.bridge is None and r.safety.final_state == "flying"
    text = format_report(r)
    assert "no data: exposure -> arrival" in text and max(map(len, text.splitlines())) <= 100
    written = write_plots(path, tmp_path)
    assert len(written) == 3 and all(p.stat().st_size > 10_000 for p in written)
    assert np.isfinite(r.series.position).all()


# ------------------------------------------------------------------------------------------------ runtime assurance
def test_the_rta_section_has_the_simulators_figures(tmp_path, capsys):
    """`sim --log` of the breakout with the room rows off (the monitor alone keeps the blimp in): the report's rta
    section from the log matches the simulator's own figures; `report --json` carries it, the text a line."""
    from groundstation.analysis.sim import LockstepSimulator, SimOptions
    from groundstation.commands.sim_cmd import write_sim_log
    from groundstation.config import load_config

    config = load_config(overrides={"room": {"barriers": False}})
    sim = LockstepSimulator(config, SimOptions(trajectory="breakout", rate_hz=100.0, duration_s=20.0, rta=True))
    result = sim.run()
    expected = result.rta_metrics(config.room)
    log = tmp_path / "breakout.mcap"
    write_sim_log(str(log), config, result, sim)
    rta = build_report(log).rta
    assert rta is not None and rta.rta and rta.margin_source == "truth"
    assert rta.rta_switches == expected["rta_switches"] >= 1
    assert rta.rta_backup_fraction == pytest.approx(expected["rta_backup_fraction"])
    assert rta.rta_backup_s == pytest.approx(expected["rta_backup_fraction"] * len(result.t) / 100.0)
    assert rta.room_min_margin_m == pytest.approx(expected["room_min_margin_m"]) and rta.room_min_margin_m >= 0.0
    assert rta.room_margins_m == pytest.approx(expected["room_margins_m"])
    assert "predicted breach: # m from the x_max wall" in rta.reasons and not rta.aborted
    assert main(["report", str(log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rta"]["rta_switches"] == expected["rta_switches"]
    text = format_report(build_report(log))
    assert f"Runtime assurance: {expected['rta_switches']} switches to the backup" in text and "x_max, truth" in text


def test_an_old_log_without_rta_fields_reports_the_assurance_off(synthetic):
    _path, report = synthetic
    assert report.rta is not None and not report.rta.rta and report.rta.rta_switches == 0
    assert report.rta.room_min_margin_m is not None  # the room's closest approach is reported regardless
