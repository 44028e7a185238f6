"""The typed records: round trips, tolerant decoding, and logs written before the records module existed.

tests/data/flightlogs-v1/ holds a short emulator flight and a lock-step simulation logged by the code of commit
5e4b9fa (dict literals, before groundstation/records.py), with what that code's `report --json` and `log export
--format paper-csv` said about them (the CSVs are that export byte for byte: their sha256 is the one 5e4b9fa
gave). Today's readers must say the same.

Portable exactness: what is copied from the log (counts, strings, logged floats) must be equal; what is computed
again here (the report's statistics, the CSV's *dot columns from the model, a replay's states and commands) may
differ in the last bits on a CPU other than the one that made the fixture (other SIMD kernels), so those floats are
compared within CROSS_MACHINE_TOLERANCE (1e-12, absolute and relative: rounding only, far below anything physical).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import pytest
from float_tree import differences

from groundstation.analysis.replay import replay
from groundstation.analysis.report import build_report
from groundstation.logs.numerics import CROSS_MACHINE_TOLERANCE, numerics_fingerprint
from groundstation.logs.paper_csv import export_paper_csv, read_paper_csv
from groundstation.logs.reader import read_flight_log, read_flight_metadata, read_records
from groundstation.records import (
    LOG_RECORDS,
    BridgeStatusRecord,
    CbfStatus,
    EventRecord,
    FlightMetadata,
    ImuRecord,
    LinkHealthRecord,
    MocapRecord,
    OperatorAction,
    OperatorRequest,
    RecordError,
    SafetyState,
    Telemetry,
    TickRecord,
    TruthRecord,
    _encoder,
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
    rta = got.pop("rta")  # ... and since (runtime assurance): off in these flights, the room's closest approach known
    assert rta["rta"] is False and rta["rta_switches"] == 0 and rta["room_min_margin_m"] is not None
    link = got.pop("link")  # added since (issue 19): recomputed from the ticks and bridge timing these logs have
    if link is not None:
        assert link["live_records"] == 0 and 0 < link["commands_applied"] <= link["commands_sent"]
    got = json.loads(json.dumps(got, sort_keys=True))
    assert differences(got, expected, rel=CROSS_MACHINE_TOLERANCE, abs_=CROSS_MACHINE_TOLERANCE) == []


@pytest.mark.parametrize("name", ["flight-v1", "sim-v1"])
def test_a_log_written_before_the_records_module_exports_the_same_paper_csv(name, tmp_path):
    reference = V1 / f"{name}.paper.csv"
    assert hashlib.sha256(reference.read_bytes()).hexdigest() == PAPER_CSV_SHA256[name]  # the fixture is 5e4b9fa's
    out = tmp_path / f"{name}.csv"
    rows = export_paper_csv(V1 / f"{name}.mcap", out)
    assert rows > 50
    got, expected = read_paper_csv(out), read_paper_csv(reference)
    assert got.metadata == expected.metadata and set(got.columns) == set(expected.columns)
    for column, values in expected.columns.items():  # bit-equal where nothing is computed, 1e-12 where the model is
        assert differences(got.columns[column].tolist(), values.tolist(), rel=CROSS_MACHINE_TOLERANCE,
                           abs_=CROSS_MACHINE_TOLERANCE, path=column) == []


@pytest.fixture(scope="module")
def v1_replay():
    return replay(V1 / "flight-v1.mcap")


@pytest.fixture(scope="module")
def log_of_this_machine(v1_replay, tmp_path_factory) -> Path:
    """The fixture's inputs, its ticks' states and nominal commands as this machine computes them, and this machine's
    numerics fingerprint in the metadata: what this machine would have logged."""
    from groundstation.logs.flightlog import FlightLog

    source, target = V1 / "flight-v1.mcap", tmp_path_factory.mktemp("numerics") / "here.mcap"
    meta = read_flight_metadata(source)
    versions = {**meta.versions, "numerics": numerics_fingerprint()}
    with FlightLog(target, dataclasses.replace(meta, versions=versions)) as log:
        for record in read_flight_log(source):
            if record.channel == "metadata":
                continue
            data = dict(record.data)
            if record.channel == "tick" and data.get("t_start") in v1_replay.replayed:
                data.update(v1_replay.replayed[data["t_start"]])
            log.write(record.channel, record.t, data)
    return target


def test_a_log_written_before_the_records_module_replays_within_rounding_on_any_machine(v1_replay):
    result = v1_replay
    assert result.ticks == 201 and result.controlled == 181 and result.controller_errors == 0
    # The v1 log predates the numerics fingerprint: whose arithmetic made it is unknown, so only the cross-machine
    # bound can be claimed (measured: 2.8e-17 on an AMD EPYC guest, 0 on the machine that wrote it).
    assert result.same_numerics is None and result.tolerance == CROSS_MACHINE_TOLERANCE
    assert result.state_error_max <= CROSS_MACHINE_TOLERANCE and result.command_error_max <= CROSS_MACHINE_TOLERANCE
    assert result.reproduces()


def test_a_log_made_with_this_machines_numerics_replays_exactly(log_of_this_machine, v1_replay):
    again = replay(log_of_this_machine)
    assert again.same_numerics is True and again.tolerance == 0.0  # the same numerics: bit for bit
    assert again.controlled == v1_replay.controlled == 181
    assert again.state_error_max == 0.0 and again.command_error_max == 0.0 and again.reproduces()


def test_a_log_from_other_numerics_is_held_to_the_cross_machine_bound(log_of_this_machine, monkeypatch):
    import groundstation.analysis.replay as replay_module

    monkeypatch.setattr(replay_module, "numerics_fingerprint", lambda: "0" * 16)  # as if replayed elsewhere
    result = replay(log_of_this_machine)
    assert result.same_numerics is False and result.tolerance == CROSS_MACHINE_TOLERANCE and result.reproduces()
    assert result.as_dict()["same_numerics"] is False and result.as_dict()["tolerance"] == CROSS_MACHINE_TOLERANCE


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
    assert seen == set(LOG_RECORDS) - {"link_health"}  # link_health was added since (issue 19)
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
        LinkHealthRecord(0.95, 1.2, 48.0, 310.0, 1.0, 0.8, 120.0, ("commands applied 95% < 99%",)),
        LinkHealthRecord(),  # nothing to judge yet: every figure None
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


def filled(tp, k=0):
    """A value of declared type `tp` with every field set, cycling through awkward floats (NaN, infinities, numpy
    float64, a negative zero), enums, None for optional fields every other time, and mappings keyed by StrEnums."""
    import itertools
    import types
    import typing
    from enum import Enum

    import numpy as np

    floats = (math.nan, 1.25, math.inf, np.float64(-3.5), -math.inf, -0.0, 1e-7, np.float64(math.nan))
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return None if k % 3 == 2 else filled(inner[0], k)
    if tp is float:
        return floats[k % len(floats)]
    if tp is bool:
        return k % 2 == 0
    if tp is int:
        return k
    if tp is str:
        return f"s{k}"
    if isinstance(tp, type) and issubclass(tp, Enum):
        members = list(tp)
        return members[k % len(members)]
    if origin is tuple:
        item = args[0]
        return tuple(filled(item, k + i) for i in range(3))
    if origin is dict:
        return {CbfStatus.SOLVED: 3, CbfStatus.INACTIVE: 7} if args[0] is not str else {"a": filled(args[1], k)}
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        counter = itertools.count(k)
        return tp(**{f.name: filled(hints[f.name], next(counter)) for f in dataclasses.fields(tp)})
    raise AssertionError(f"no filler for {tp!r}")


@pytest.mark.parametrize("k", range(6))
def test_the_telemetry_wire_form_is_what_the_generic_encoder_makes_of_a_fully_set_message(k):
    message = filled(Telemetry, k)
    wire = json.loads(message.to_wire())
    assert wire == json.loads(json.dumps(_encoder(Telemetry, True)(message)))

    def leaves(v):
        return [x for u in v.values() for x in leaves(u)] if isinstance(v, dict) else \
            [x for u in v for x in leaves(u)] if isinstance(v, list) else [v]
    values = leaves(wire)
    assert None in values and sum(v is not None for v in values) > 30  # a message really filled, nulls and all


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
