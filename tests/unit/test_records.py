"""The typed records: round trips, tolerant decoding, and logs written before the records module existed.

tests/data/flightlogs-v1/ holds a short emulator flight and a lock-step simulation logged by the code of commit
5e4b9fa (dict literals, before groundstation/records.py), with what that code's `report --json`, `log export
--format paper-csv` and `replay` said about them. Today's readers must say the same.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import pytest

from groundstation.analysis.replay import replay
from groundstation.analysis.report import build_report
from groundstation.logs.paper_csv import export_paper_csv
from groundstation.logs.reader import read_flight_log, read_flight_metadata, read_records
from groundstation.records import (
    LOG_RECORDS,
    BridgeStatusRecord,
    CbfStatus,
    EventRecord,
    FlightMetadata,
    ImuRecord,
    MocapRecord,
    OperatorAction,
    OperatorRequest,
    RecordError,
    SafetyState,
    Telemetry,
    TickRecord,
    TruthRecord,
    decode_log_record,
    from_plain,
    to_plain,
)

V1 = Path(__file__).resolve().parents[1] / "data" / "flightlogs-v1"
# sha256 of the paper CSV that commit 5e4b9fa exported from each fixture log.
PAPER_CSV_SHA256 = {
    "flight-v1": "d326886d952086962ed38ea281e070d0f7a28ae6760db7ef840ffbefe153b2f1",
    "sim-v1": "c87b361fdb8040963949ff8f52bb802e7ca0c9e09cc377dc2693c4e1314a5bfd",
}


# ---------------------------------------------------------------------------------------------- old logs
@pytest.mark.parametrize("name", ["flight-v1", "sim-v1"])
def test_a_log_written_before_the_records_module_reports_the_same(name):
    expected = json.loads((V1 / f"{name}.report.json").read_text())
    got = build_report(V1 / f"{name}.mcap").as_dict()
    got["log"].pop("path")
    assert got.pop("solver") is None  # a section added since (NMPC ladder): these flights had no NMPC
    assert json.loads(json.dumps(got, sort_keys=True)) == expected


@pytest.mark.parametrize("name", ["flight-v1", "sim-v1"])
def test_a_log_written_before_the_records_module_exports_the_same_paper_csv(name, tmp_path):
    out = tmp_path / f"{name}.csv"
    rows = export_paper_csv(V1 / f"{name}.mcap", out)
    assert rows > 50
    assert hashlib.sha256(out.read_bytes()).hexdigest() == PAPER_CSV_SHA256[name]


def test_a_log_written_before_the_records_module_replays_exactly():
    result = replay(V1 / "flight-v1.mcap")
    assert result.ticks == 201 and result.controlled == 181 and result.controller_errors == 0
    assert result.state_error_max == 0.0 and result.command_error_max == 0.0


def test_every_channel_of_an_old_log_decodes_into_its_record_with_every_field_it_wrote():
    seen = set()
    for record in read_flight_log(V1 / "flight-v1.mcap"):
        typed = decode_log_record(record.channel, record.data)
        assert typed is not None, record.channel
        seen.add(record.channel)
        plain = typed.to_log()
        for key, value in record.data.items():  # nothing the old writer logged is lost on the way through
            assert key in plain, (record.channel, key)
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(plain[key])
            else:
                assert plain[key] == value, (record.channel, key)
    assert seen == set(LOG_RECORDS)
    meta = read_flight_metadata(V1 / "flight-v1.mcap")
    assert meta.source == "emulator" and meta.same_clock is True and meta.controller == "fbl-cbf"
    ticks = [tick for _, tick in read_records(V1 / "flight-v1.mcap", [TickRecord])]
    assert {tick.safety for tick in ticks} <= set(SafetyState) and any(t.cbf_status == CbfStatus.SOLVED for t in ticks)


# ---------------------------------------------------------------------------------------------- new records
def test_every_record_round_trips_through_its_logged_form():
    samples = [
        TickRecord(k=3, seq=4, t_start=1.5, state=tuple(float(i) for i in range(12)), cbf_status=CbfStatus.SOLVED,
                   cbf_active=("cbf_phi",), safety=SafetyState.FLYING, valid=True),
        MocapRecord(7, 1.0, 1.006, 1.005, (0.0, 1.0, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.1), True, 0.0001),
        ImuRecord(9, 1.0, 1.003, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        BridgeStatusRecord("active", 3, 10, 9, (0, 0, 0, 1, 0, 0, 0), (0, 0, 0, 0), 0, 0, 9, 12, 200, 5, 6, 1.0, 0),
        EventRecord("transition", SafetyState.ABORTED, "e-stop"),
        TruthRecord(tuple(0.5 * i for i in range(12))),
    ]
    for record in samples:
        logged = json.loads(json.dumps(record.to_log()))  # what the file holds
        assert type(record).from_log(logged) == record


def test_decoding_is_tolerant_field_by_field():
    tick = TickRecord.from_log({"k": "three", "t_start": 2.0, "state": [1, None, "x"], "safety": "sideways",
                                "cbf_status": "solved", "cbf_active": ["a", 1], "valid": 1, "unknown_key": 5})
    assert tick.k is None and tick.t_start == 2.0
    assert tick.state is None  # a vector with a non-number is not a vector
    assert tick.safety is None  # not a state this version knows
    assert tick.cbf_status is CbfStatus.SOLVED
    assert tick.cbf_active == ()  # falls back to the default
    assert tick.valid is None  # 1 is not a boolean
    assert math.isnan(TickRecord.from_log({"state": [1.0, None]}).state[1])  # a NaN logged as null stays a NaN
    assert TickRecord.from_log("not a mapping") == TickRecord()


def test_telemetry_round_trips_and_rejects_what_is_not_telemetry():
    t = Telemetry(seq=5, t=12.5, blimp="01")
    back = Telemetry.from_wire(t.to_wire())
    assert back == t
    assert json.loads(t.to_wire())["v"] == 1
    for bad in (b"\xff", b"[]", b'{"v": 2, "seq": 1, "t": 0, "safety": {}, "link": {}, "timing": {}}', b'{"v": 1}'):
        with pytest.raises(RecordError):
            Telemetry.from_wire(bad)
    nan = dataclasses.replace(t, t=math.nan)
    assert json.loads(nan.to_wire())["t"] is None  # strict JSON: non-finite numbers become null


def test_operator_requests_round_trip_and_unknown_actions_are_refused():
    request = OperatorRequest(OperatorAction.LAND, 3, "dashboard:1")
    assert OperatorRequest.from_wire(request.to_wire()) == request
    with pytest.raises(RecordError, match="unknown action 'fly'"):
        OperatorRequest.from_wire(b'{"v": 1, "action": "fly", "seq": 1}')


def test_enums_are_their_strings_in_plain_forms():
    assert to_plain({"s": SafetyState.FLYING, "c": (CbfStatus.NONE,)}) == {"s": "flying", "c": ["none"]}
    assert SafetyState.FLYING == "flying" and json.dumps(SafetyState.ABORTED) == '"aborted"'
    assert from_plain(FlightMetadata, {"endpoints": ["tcp/a:1"], "rate_hz": 20}).endpoints == ("tcp/a:1",)


def test_truth_wire_form():
    record = TruthRecord(tuple(float(i) for i in range(12)))
    t, back = TruthRecord.from_wire(record.to_wire(3.25))
    assert t == 3.25 and back == record
    with pytest.raises(RecordError):
        TruthRecord.from_wire(b"\x02" + bytes(104))
