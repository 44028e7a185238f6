"""`groundstation report` of a fleet: a synthetic 3-blimp flight whose closest approach was chosen, read back from
its manifest and from any member's log; disarmed samples left out; clear errors for a missing or foreign log; the CLI.

The synthetic flight (100 Hz ticks, 600 of them, from T0; mocap 4 ms after each tick; a metre is a metre of NED):
- 01 (mocap) hovers at y = 0. Disarmed for ticks 0..49, armed 50..99, flying 100..499 (its "flying" event at tick
  100: the fleet's time reference), landing 500..549, disarmed after.
- 02 (mocap), same phases but takes off at tick 105: while armed, flying or landing it is at
  y = 0.9 + 0.5 |t - t(300)| (0.9 m from 01 at mocap sample 300, and never closer); while disarmed it stands 0.2 m
  from 01, which must not count.
- 03 (no mocap: the tick estimate's positions) stands 0.5 m from 01 while disarmed (ticks 0..149, 01 is airborne
  then, which must not count either), then is at y = -2.0, armed from tick 150, flying from tick 200 to 549.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from gs_cli import run_here

from groundstation.analysis.fleet_report import (
    FleetReport,
    FleetReportError,
    MissingMemberLogError,
    NotAFleetMemberError,
    build_fleet_report,
    format_fleet_report,
)
from groundstation.analysis.report import build_report
from groundstation.cli import main
from groundstation.logs.flightlog import FlightLog, flight_metadata
from groundstation.logs.reader import read_flight_log
from groundstation.records import (
    DeadlineRecord,
    EventKind,
    EventRecord,
    FleetSection,
    MocapRecord,
    SafetyState,
    TickRecord,
)

N, RATE, DT, T0 = 600, 100.0, 0.01, 1000.0
MOCAP_LAG = 0.004
CLOSEST_TICK, CLOSEST_M, APPROACH_SLOPE = 300, 0.9, 0.5
IDS = ("01", "02", "03")
STEM = "swap-fbl-cbf-20250101-120000"
CONFIG = {"controller": {"cbf": {"phi_limit_deg": 5.0, "theta_limit_deg": 5.0}}, "loop": {"rate_hz": RATE}}
# Per blimp: tracking offset while flying (m), roll and pitch (deg), deadline misses and releases.
OFFSET = {"01": 0.05, "02": 0.10, "03": 0.15}
ROLL = {"01": 1.0, "02": 2.0, "03": 3.0}
PITCH = {"01": 0.5, "02": 1.5, "03": 2.5}
MISSES = {"01": 0, "02": 3, "03": 7}


def tick_time(i: int) -> float:
    return T0 + i * DT


def phase(blimp: str, i: int, *, fly: bool = True) -> SafetyState:
    arm, take_off = (150, 200) if blimp == "03" else (50, 100 if blimp == "01" else 105)
    if i < arm or i >= 550:
        return SafetyState.DISARMED
    if not fly or i < take_off:
        return SafetyState.ARMED
    return SafetyState.FLYING if i < 500 or blimp == "03" else SafetyState.LANDING


def position(blimp: str, i: int, *, fly: bool = True) -> tuple[float, float, float]:
    disarmed = phase(blimp, i, fly=fly) == SafetyState.DISARMED
    if blimp == "01":
        y = 0.0
    elif blimp == "02":
        y = 0.2 if disarmed else CLOSEST_M + APPROACH_SLOPE * abs(i - CLOSEST_TICK) * DT
    else:
        y = -0.5 if disarmed else -2.0
    return (0.0, y, -1.0)


def write_member(directory: Path, blimp: str, logs: dict[str, str], *, fly: bool = True, mocap: bool | None = None,
                 fleet: bool = True) -> Path:
    """One member's log, written by FlightLog from typed records."""
    index = IDS.index(blimp)
    fleet_info = FleetSection(blimp, index, tuple(logs), (0.0, 0.0, 0.0), f"blimp-{blimp}", logs) if fleet else None
    meta = flight_metadata(CONFIG, controller="fbl-cbf", trajectory="swap", rate_hz=RATE, source="emulator",
                           same_clock=True, speed=1.0, fleet=fleet_info)
    path = directory / logs[blimp]
    with_mocap = blimp != "03" if mocap is None else mocap
    previous = None
    with FlightLog(path, meta, flush_interval_s=0.05) as log:
        for i in range(N):
            t = tick_time(i)
            state_now = phase(blimp, i, fly=fly)
            if state_now != previous:
                log.write_record(EventRecord(EventKind.TRANSITION, state_now, f"tick {i}"), t)
                previous = state_now
            x, y, z = position(blimp, i, fly=fly)
            flying = state_now == SafetyState.FLYING
            offset = OFFSET[blimp] if flying else 0.3
            state = (0.0,) * 6 + (x, y, z, math.radians(ROLL[blimp]), math.radians(PITCH[blimp]), 0.0)
            log.write_record(TickRecord(k=i, t_release=t, t_start=t, t_publish=t + 0.001, t_flight=None, dt=DT,
                                        state=state, ref=(x - offset, y, z, 0.0), safety=state_now, valid=True,
                                        controller="fbl-cbf", missed=0), t)
            if with_mocap:
                log.write_record(MocapRecord(frame_number=i, t_exposure=t, t_arrival=t + MOCAP_LAG,
                                             position=(x, y, z), quaternion=(1.0, 0.0, 0.0, 0.0),
                                             euler=(0.0, 0.0, 0.0), tracking_valid=True), t + MOCAP_LAG)
        summary = {"ticks": N, "releases": N + MISSES[blimp], "missed_releases": MISSES[blimp], "overruns": 0,
                   "deadline_misses": MISSES[blimp], "longest_streak": min(MISSES[blimp], 1)}
        log.write_record(DeadlineRecord(summary=summary), tick_time(N))
    return path


def write_fleet(directory: Path, *, fly: bool = True, station_min_m: float | None = 0.95) -> Path:
    """Three members' logs and the manifest `fly` writes beside them (its paths as fly was given them)."""
    directory.mkdir(parents=True, exist_ok=True)
    logs = {blimp: f"{STEM}-{blimp}.mcap" for blimp in IDS}
    for blimp in IDS:
        write_member(directory, blimp, logs, fly=fly)
    manifest = {"blimps": [{"id": b, "final_state": "disarmed", "reason": "", "flown": fly, "log": str(directory / logs[b]),
                            "deadline_misses": MISSES[b], "releases": N + MISSES[b]} for b in IDS],
                "min_separation_m": station_min_m,
                "closest": {"t_flight": 2.0, "between": ["01", "02"]} if station_min_m is not None else None,
                "final_state": "disarmed", "log_stem": str(directory / f"{STEM}.mcap")}
    path = directory / f"{STEM}.fleet.json"
    path.write_text(json.dumps(manifest, indent=1))
    return path


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> tuple[Path, FleetReport]:
    manifest = write_fleet(tmp_path_factory.mktemp("fleet") / "flight")
    return manifest, build_fleet_report(manifest)


def approach_time(i: int) -> float:
    """Seconds after 01's take-off (the fleet's first "flying" event) of mocap sample i."""
    return tick_time(i) + MOCAP_LAG - tick_time(100)


# ------------------------------------------------------------------------------------------------ the approach
def test_closest_approach_is_recomputed_from_the_logs(fleet):
    _, r = fleet
    assert r.closest is not None
    assert r.closest.between == ("01", "02")
    assert r.closest.distance_m == pytest.approx(CLOSEST_M, abs=1e-9)
    assert r.closest.t == pytest.approx(tick_time(CLOSEST_TICK) + MOCAP_LAG, abs=1e-9)
    assert r.time_reference == "flying" and r.t_reference == pytest.approx(tick_time(100))
    assert r.closest.t_flight == pytest.approx(approach_time(CLOSEST_TICK), abs=1e-9)
    # The manifest's own figure is carried beside it, not used for it.
    assert r.station_min_separation_m == pytest.approx(0.95)


def test_disarmed_samples_do_not_count(fleet):
    _, r = fleet
    # 02 stands 0.2 m from 01 while disarmed, 03 0.5 m while 01 flies but 03 is disarmed: neither is the answer.
    assert r.closest.distance_m > 0.5
    pairs = {p.between: p for p in r.pairs}
    assert set(pairs) == {("01", "02"), ("01", "03"), ("02", "03")}
    assert pairs[("01", "03")].distance_m == pytest.approx(2.0, abs=1e-9)
    assert pairs[("01", "03")].t == pytest.approx(tick_time(150), abs=1e-9)  # 03's first airborne tick
    assert pairs[("02", "03")].distance_m == pytest.approx(2.0 + CLOSEST_M, abs=1e-9)
    by_id = {b.id: b for b in r.blimps}
    assert by_id["01"].airborne_samples == 500 and by_id["02"].airborne_samples == 500
    assert by_id["03"].airborne_samples == 400 and by_id["03"].position_samples == N


def test_each_blimp_carries_its_own_report(fleet):
    _, r = fleet
    assert [b.id for b in r.blimps] == list(IDS) and [b.index for b in r.blimps] == [0, 1, 2]
    for b in r.blimps:
        single = build_report(b.log).tracking.flying
        assert single is not None
        assert b.mean_position_error_m == pytest.approx(single.mean_position_error_m)
        assert b.mean_position_error_m == pytest.approx(OFFSET[b.id], rel=1e-9)
        assert b.peak_roll_deg == pytest.approx(ROLL[b.id], rel=1e-9)
        assert b.peak_pitch_deg == pytest.approx(PITCH[b.id], rel=1e-9)
        assert (b.deadline_misses, b.releases) == (MISSES[b.id], N + MISSES[b.id])
        assert b.deadline_source == "from the deadline record"
        assert b.final_state == SafetyState.DISARMED and b.flown
        assert b.position_source == ("tick" if b.id == "03" else "mocap")
    assert r.final_state == SafetyState.DISARMED


def test_a_member_log_finds_the_same_fleet(fleet):
    manifest, r = fleet
    member = manifest.parent / f"{STEM}-02.mcap"
    from_member = build_fleet_report(member)
    assert [b.log for b in from_member.blimps] == [b.log for b in r.blimps]
    assert from_member.closest == r.closest and from_member.pairs == r.pairs
    assert from_member.log_stem == r.log_stem == str(manifest.parent / f"{STEM}.mcap")
    assert from_member.station_min_separation_m is None  # only the manifest has the station's figure


def test_text_and_json_forms(fleet):
    _, r = fleet
    text = format_fleet_report(r)
    lines = text.splitlines()
    for b in r.blimps:
        line = next(line for line in lines if line.startswith(b.id) and b.log.name in line)
        assert f"{b.mean_position_error_m:.3f}" in line and f"{b.peak_roll_deg:.2f}" in line
        assert f"{b.deadline_misses}/{b.releases}" in line
    closest = next(line for line in lines if line.startswith("closest approach"))
    assert f"{r.closest.distance_m:.3f} m between 01 and 02" in closest and f"t = {r.closest.t_flight:.2f} s" in closest
    d = r.as_dict()
    json.dumps(d, allow_nan=False)
    assert d["min_separation_m"] == pytest.approx(CLOSEST_M)
    assert d["closest"]["between"] == ["01", "02"] and d["closest"]["t_flight"] == pytest.approx(r.closest.t_flight)
    assert [b["id"] for b in d["blimps"]] == list(IDS)
    assert d["blimps"][1]["deadline_misses"] == MISSES["02"] and d["blimps"][2]["position_source"] == "tick"


def test_without_a_take_off_times_are_from_the_first_record(tmp_path):
    r = build_fleet_report(write_fleet(tmp_path / "grounded", fly=False, station_min_m=None))
    first = min(record.t for b in r.blimps for record in read_flight_log(b.log))
    assert r.time_reference == "first record" and r.t_reference == pytest.approx(first)
    assert r.closest is not None
    assert r.closest.between == ("01", "02") and r.closest.distance_m == pytest.approx(CLOSEST_M, abs=1e-9)
    assert r.closest.t_flight == pytest.approx(r.closest.t - first)
    assert not any(b.flown for b in r.blimps) and all(b.mean_position_error_m is None for b in r.blimps)
    assert "closest approach" in format_fleet_report(r)


# ------------------------------------------------------------------------------------------------ errors
def test_a_missing_member_log_is_named(fleet, tmp_path):
    manifest, _ = fleet
    copy = tmp_path / "copy"
    shutil.copytree(manifest.parent, copy)
    (copy / f"{STEM}-03.mcap").unlink()
    for path in (copy / manifest.name, copy / f"{STEM}-01.mcap"):
        with pytest.raises(MissingMemberLogError, match=f"{STEM}-03.mcap") as caught:
            build_fleet_report(path)
        assert isinstance(caught.value, ValueError) and caught.value.path == copy / f"{STEM}-03.mcap"
        assert "03" in str(caught.value)


def test_a_log_that_is_not_a_member_is_refused(fleet, tmp_path):
    manifest, _ = fleet
    single = write_member(tmp_path, "01", {"01": "single.mcap"}, fleet=False)
    with pytest.raises(NotAFleetMemberError, match=r"single\.mcap: not a fleet member"):
        build_fleet_report(single)
    # Another blimp's log under a member's name: its own metadata says whose it is.
    copy = tmp_path / "swapped"
    shutil.copytree(manifest.parent, copy)
    shutil.copyfile(copy / f"{STEM}-02.mcap", copy / f"{STEM}-03.mcap")
    with pytest.raises(NotAFleetMemberError, match=r"-03\.mcap: is the log of blimp '02', not of blimp '03'"):
        build_fleet_report(copy / manifest.name)
    bad = tmp_path / "bad.fleet.json"
    bad.write_text("{not json")
    with pytest.raises(FleetReportError, match=r"bad\.fleet\.json: not a fleet manifest"):
        build_fleet_report(bad)


# ------------------------------------------------------------------------------------------------ the CLI
def test_cli_prints_the_fleet_report_as_json(fleet):
    manifest, r = fleet
    done = run_here("report", str(manifest), "--json")
    assert done.returncode == 0, done.stderr
    d = json.loads(done.stdout)
    assert d["min_separation_m"] == pytest.approx(CLOSEST_M)
    assert d["closest"]["between"] == ["01", "02"]
    assert d["closest"]["t_flight"] == pytest.approx(approach_time(CLOSEST_TICK), abs=1e-9)
    assert [b["log"] for b in d["blimps"]] == [b.log.name for b in r.blimps]
    assert d == json.loads(json.dumps(r.as_dict()))


def test_cli_fleet_flag_and_single_blimp_unchanged(fleet, capsys, tmp_path):
    manifest, _ = fleet
    member = str(manifest.parent / f"{STEM}-01.mcap")
    assert main(["report", member, "--fleet"]) == 0
    out = capsys.readouterr().out
    assert out.strip() == format_fleet_report(build_fleet_report(member))
    assert main(["report", member]) == 0  # without --fleet: that blimp's own report, as before
    words = " ".join(capsys.readouterr().out.splitlines()[:2]).split()  # a long path goes on a line of its own
    assert words[:2] == ["Flight", "report:"] and words[2] == member
    copy = tmp_path / "missing"
    shutil.copytree(manifest.parent, copy)
    (copy / f"{STEM}-02.mcap").unlink()
    assert main(["report", str(copy / manifest.name)]) == 1
    assert f"{STEM}-02.mcap" in capsys.readouterr().err
    assert main(["report", str(manifest), "--plots", str(tmp_path / "plots")]) == 2
