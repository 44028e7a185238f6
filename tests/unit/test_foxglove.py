"""Foxglove: the messages (frames, poses, scene) built from records and telemetry; a flight log's well-known-schema
channels read back and decoded with the schemas the file carries; the layout file in docs. The live view's WebSocket
server, fed over Zenoh: tests/e2e/test_foxglove_live.py."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
from protobuf_lite import Schema
from telemetry_samples import telemetry

from firmware_bridge.shared.attitude import euler_to_quat, qrotate
from groundstation.config import SystemConfig
from groundstation.foxglove.live import LiveView
from groundstation.logs.foxglove_schemas import BlimpScene, body_to_world, ned_to_world, planned_path
from groundstation.records import (
    CbfStatus,
    FlightMetadata,
    LinkHealthTelemetry,
    LinkTelemetry,
    TickRecord,
)

REPO = Path(__file__).resolve().parents[2]
CONFIG = SystemConfig()
DEG = math.pi / 180


# ------------------------------------------------------------------------------------------ conversion
def test_frames_ned_to_world_and_frd_to_flu():
    assert ned_to_world((1.0, 2.0, -1.5)) == (1.0, -2.0, 1.5)  # x North, y West, z Up
    level_north = body_to_world((1.0, 0.0, 0.0, 0.0))
    assert level_north == pytest.approx((1.0, 0.0, 0.0, 0.0))  # a level blimp facing North: identity
    q_nb = euler_to_quat(0.0, 0.0, 90 * DEG)  # facing East
    q_wb = body_to_world(q_nb)
    assert qrotate(q_wb, (1.0, 0.0, 0.0)) == pytest.approx(ned_to_world(qrotate(q_nb, (1.0, 0.0, 0.0))), abs=1e-12)
    # The FLU body's z (up) is the FRD body's -z, seen in world.
    q_nb = euler_to_quat(10 * DEG, -20 * DEG, 45 * DEG)
    q_wb = body_to_world(q_nb)
    down = ned_to_world(qrotate(q_nb, (0.0, 0.0, 1.0)))
    assert qrotate(q_wb, (0.0, 0.0, -1.0)) == pytest.approx(down, abs=1e-12)


def test_planned_path_passes_through_the_reference_and_spans_the_trajectory():
    from groundstation.trajectory import make_trajectory

    traj = make_trajectory("helix", CONFIG.trajectories, [0.3, -0.2, -1.0], 0.4, 2.0)
    ref = traj(5.0)
    path = planned_path("helix", CONFIG.trajectories, 2.0, (*ref.position, ref.yaw), 5.0, points=401)
    assert path[0] == pytest.approx((0.3, -0.2, -1.0))
    assert path[-1] == pytest.approx(tuple(traj(traj.duration).position))
    assert min(math.dist(p, ref.position) for p in path) < 0.02


def test_live_view_turns_telemetry_into_its_channels():
    logged: dict[str, list] = {}

    class Sink:
        def __init__(self, role: str) -> None:
            self.role = role

        def log(self, message, log_time=None) -> None:
            logged.setdefault(self.role, []).append(message)

    roles = ("tf", "pose", "reference", "scene", "attitude", "cbf", "rta", "timing", "link_health", "status")
    view = LiveView(CONFIG, "01", {r: Sink(r) for r in roles})
    for i in range(10):
        view.feed(telemetry(i, 100.0 + 0.05 * i))
    assert set(logged) == set(roles) - {"link_health"}  # nothing judged yet: no link health to plot
    health = LinkHealthTelemetry(0.93, 12.5, 180.0, "command gap 180 ms > 150 ms")
    view.feed(dataclasses.replace(telemetry(10, 100.49), link=LinkTelemetry(health=health)))
    assert logged["link_health"] == [{"delivery_ratio": 0.93, "delay_p99_ms": 12.5, "longest_gap_ms": 180.0,
                                      "warning": "command gap 180 ms > 150 ms", "warned": 1}]
    assert set(logged) == set(roles)
    assert len(logged["tf"]) == 11 and len(logged["scene"]) == 1  # the scene at 2 Hz
    att = logged["attitude"][-1]
    assert att["roll_limit_deg"] == 5.0 and att["pitch_margin_deg"] == pytest.approx(2.0)
    assert logged["cbf"][-1]["active"] == 1 and logged["cbf"][-1]["active_rows"] == ["theta"]
    assert logged["status"][-1]["state"] == "flying"
    assert logged["rta"][-1]["backup"] == 1 and logged["rta"][-1]["margin_m"] == 0.12
    assert len(view.scene.path) > 100 and len(view.scene.trail) == 11


# ------------------------------------------------------------------------------------------ the log
def test_flight_log_carries_foxglove_schemas_beside_its_json_channels(tmp_path):
    from mcap.reader import make_reader

    from firmware_bridge.shared.typed_config import to_plain
    from groundstation.logs.flightlog import FlightLog
    from groundstation.logs.reader import read_flight_log, read_records
    from groundstation.trajectory import make_trajectory

    meta = FlightMetadata(format="groundstation-flightlog", format_version=1, controller="fbl-cbf", trajectory="line",
                          rate_hz=100.0, config=to_plain(CONFIG), speed=1.0)
    path = tmp_path / "flight.mcap"
    traj = make_trajectory("line", CONFIG.trajectories, [0.0, 0.0, -1.0], 0.0, 1.0)
    t0 = 1000.0
    with FlightLog(path, meta, flush_interval_s=0.05) as log:
        for k in range(300):
            t = t0 + k * 0.01
            ref = traj(k * 0.01)
            x = (float(ref.position[0]), float(ref.position[1]) + 0.01, float(ref.position[2]))
            state = (0.05, 0, 0, 0, 0, 0, *x, 2 * DEG, -1 * DEG, 0.1)
            log.write_record(TickRecord(k=k, t_start=t, t_flight=k * 0.01, state=state, valid=True,
                                        ref=(*ref.position, ref.yaw), cbf_status=CbfStatus.INACTIVE), t)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        channels = {c.topic: c for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        for topic, schema_name in (("/tf", "foxglove.FrameTransforms"), ("/blimp/01/pose", "foxglove.PoseInFrame"),
                                   ("/blimp/01/reference", "foxglove.PoseInFrame"), ("/blimp/01/scene", "foxglove.SceneUpdate")):
            ch = channels[topic]
            assert ch.message_encoding == "protobuf" and summary.schemas[ch.schema_id].name == schema_name
            assert schemas[schema_name].encoding == "protobuf"
        assert counts[channels["/tf"].id] == 300 and counts[channels["/blimp/01/scene"].id] == 3  # 1 Hz over 3 s
        assert channels["tick"].message_encoding == "json"  # today's channels are still there
        decoded = {}
        for schema, channel, message in reader.iter_messages(topics=["/tf", "/blimp/01/scene"]):
            decoded.setdefault(channel.topic, []).append(Schema(schema.data).decode(schema.name, message.data))
            assert message.log_time > 0
    last_tf = decoded["/tf"][-1]["transforms"]
    assert [t["child_frame_id"] for t in last_tf] == ["ned", "blimp_01"]
    assert last_tf[0]["rotation"] == {"x": 1.0}  # world -> ned: 180 deg about x (w = 0 is proto3's default)
    x = traj(2.99).position
    body = last_tf[1]["translation"]
    assert (body["x"], body.get("y", 0.0), body["z"]) == pytest.approx(ned_to_world((x[0], x[1] + 0.01, x[2])))
    scene = decoded["/blimp/01/scene"][-1]["entities"]
    by_id = {e["id"]: e for e in scene}
    assert set(by_id) == {"reference_path", "flown_path", "geofence"}
    path_points = by_id["reference_path"]["lines"][0]["points"]
    assert len(path_points) == 400 and path_points[0]["z"] == pytest.approx(1.0)  # 1 m up, in world
    # The project's own reader skips the protobuf channels: records read as before.
    assert sum(1 for _ in read_flight_log(path)) == 300 + 2  # ticks, metadata, log_end
    assert sum(1 for _ in read_records(path, [TickRecord])) == 300


def test_layout_file_names_the_live_views_topics():
    layout = json.loads((REPO / "docs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout)
    for topic in ("/blimp/01/pose", "/blimp/01/scene", "/blimp/01/attitude", "/blimp/01/cbf", "/blimp/01/timing",
                  "/tick"):
        assert topic in text, topic
    scene = BlimpScene("01")
    assert scene.frame in text and "world" in text
