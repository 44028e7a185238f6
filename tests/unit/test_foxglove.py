"""Foxglove: the messages (frames, poses, scene) built from records and telemetry; the live view's WebSocket server
spoken to as Foxglove does (subprotocol foxglove.websocket.v1: serverInfo, advertise, subscribe, binary message
data), fed by telemetry over Zenoh from a stand-in ground station; a flight log's well-known-schema channels read
back and decoded with the schemas the file carries; the layout file in docs. Everything on 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
import math
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from protobuf_lite import Schema

from firmware_bridge.shared.attitude import euler_to_quat, qrotate
from groundstation.config import SystemConfig
from groundstation.foxglove.live import LiveView
from groundstation.logs.foxglove_schemas import BlimpScene, body_to_world, ned_to_world, planned_path
from groundstation.records import (
    CbfStatus,
    CbfTelemetry,
    CommandTelemetry,
    FlightMetadata,
    PlanTelemetry,
    ReferenceTelemetry,
    SafetyState,
    SafetyTelemetry,
    StateTelemetry,
    Telemetry,
    TickRecord,
)

REPO = Path(__file__).resolve().parents[2]
CONFIG = SystemConfig()
DEG = math.pi / 180


def telemetry(seq: int, t: float, x: float = 0.1) -> Telemetry:
    return Telemetry(seq=seq, t=t, blimp="01", safety=SafetyTelemetry(SafetyState.FLYING, "", True, False),
                     flight_plan=PlanTelemetry("fbl-cbf", "line", 1.0, "track", 2.0, 60.0),
                     state=StateTelemetry((x, 0.2, -1.0), (1.5, -3.0, 30.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None, True),
                     reference=ReferenceTelemetry((0.1, 0.0, -1.0), 0.0),
                     cbf=CbfTelemetry(CbfStatus.SOLVED, ("theta",), (5.0, 5.0), 0.4, {}),
                     command=CommandTelemetry((0.01, 0.0, -0.02, 0.0), (0.02, 0.0, -0.02, 0.0)))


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

    roles = ("tf", "pose", "reference", "scene", "attitude", "cbf", "timing", "status")
    view = LiveView(CONFIG, "01", {r: Sink(r) for r in roles})
    for i in range(10):
        view.feed(telemetry(i, 100.0 + 0.05 * i))
    assert set(logged) == set(roles)
    assert len(logged["tf"]) == 10 and len(logged["scene"]) == 1  # the scene at 2 Hz
    att = logged["attitude"][-1]
    assert att["roll_limit_deg"] == 5.0 and att["pitch_margin_deg"] == pytest.approx(2.0)
    assert logged["cbf"][-1]["active"] == 1 and logged["cbf"][-1]["active_rows"] == ["theta"]
    assert logged["status"][-1]["state"] == "flying"
    assert len(view.scene.path) > 100 and len(view.scene.trail) == 10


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


# ------------------------------------------------------------------------------------------ live, over WebSocket
INSECURE = dataclasses.replace(CONFIG.link, security="insecure")  # the stand-in and the view on plain tcp/ (the
# secured live view is flown in test_fly_with_foxglove_serves_the_flight_live)


class StandInStation:
    """Publishes telemetry on blimp/01/telemetry at 20 Hz from a Zenoh session listening on 127.0.0.1."""

    def __init__(self) -> None:
        from firmware_bridge.shared.keys import blimp_keys
        from firmware_bridge.shared.session import open_session, own_locators

        self.session = open_session(listen=["tcp/127.0.0.1:0"], link=INSECURE, admin=True)
        self.locators = own_locators(self.session)
        self.pub = self.session.declare_publisher(blimp_keys(CONFIG.link, "01").telemetry)
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.wait(0.05):
            self.sent += 1
            self.pub.put(telemetry(self.sent, time.monotonic(), x=0.1 + 0.01 * (time.monotonic() - t0)).to_wire())

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.session.close()


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def foxglove_session(url: str, seconds: float) -> tuple[dict, list[dict], dict[int, list[tuple[int, bytes]]]]:
    """Speak Foxglove's WebSocket protocol: serverInfo, advertise, subscribe to every channel, collect message data.

    foxglove-sdk's server (0.30) accepts the subprotocol only under its new name, foxglove.sdk.v1 (the messages are
    those of foxglove.websocket.v1); the app offers both, and so does this client."""
    import websockets

    received: dict[int, list[tuple[int, bytes]]] = {}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None) as ws:
        assert ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        info: dict = {}
        channels: list[dict] = []
        deadline = time.monotonic() + 10
        while (not info or len(channels) < 8) and time.monotonic() < deadline:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg["op"] == "serverInfo":
                info = msg
            elif msg["op"] == "advertise":
                channels += msg["channels"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 100 + c["id"], "channelId": c["id"]}
                                                                        for c in channels]}))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(data, bytes) and data[0] == 0x01:  # message data: op, u32 subscription, u64 time, payload
                sub, ts = struct.unpack_from("<IQ", data, 1)
                received.setdefault(sub - 100, []).append((ts, data[13:]))
    return info, channels, received


@pytest.mark.e2e
def test_live_view_over_websocket_fed_by_telemetry_over_zenoh():
    station = StandInStation()
    view = subprocess.Popen([sys.executable, "-m", "groundstation", "foxglove", "--connect", station.locators[0],
                             "--port", "0", "--duration", "60", "--set", "link.security=insecure"],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        line = view.stdout.readline()
        assert line.startswith("FOXGLOVE ws://127.0.0.1:"), line
        url = line.split()[1]
        assert view.stdout.readline().strip() == "READY"
        cpu0, t0 = cpu_seconds(view.pid), time.monotonic()
        info, channels, received = asyncio.run(foxglove_session(url, 4.0))
        cpu = (cpu_seconds(view.pid) - cpu0) / (time.monotonic() - t0)
        print(f"\nFOXGLOVE-LIVE-VIEW cpu {100 * cpu:.1f} % of a core at 20 Hz telemetry, "
              f"{sum(len(v) for v in received.values())} messages to one client in 4 s")
    finally:
        view.terminate()
        assert view.wait(15) == 0
        station.close()
    assert info["name"] == "gt-mab 01"
    by_topic = {c["topic"]: c for c in channels}
    expected = {"/tf": "foxglove.FrameTransforms", "/blimp/01/pose": "foxglove.PoseInFrame",
                "/blimp/01/reference": "foxglove.PoseInFrame", "/blimp/01/scene": "foxglove.SceneUpdate"}
    for topic, schema_name in expected.items():
        assert by_topic[topic]["schemaName"] == schema_name and by_topic[topic]["encoding"] == "protobuf"
    for topic in ("/blimp/01/attitude", "/blimp/01/cbf", "/blimp/01/timing", "/blimp/01/status"):
        assert by_topic[topic]["encoding"] == "json" and by_topic[topic]["schemaEncoding"] == "jsonschema"
        assert json.loads(by_topic[topic]["schema"])["type"] == "object"
    for c in channels:  # every channel delivered something
        assert received.get(c["id"]), c["topic"]
    tf_channel = by_topic["/tf"]
    schema = Schema(base64.b64decode(tf_channel["schema"]))
    _, payload = received[tf_channel["id"]][-1]
    body = schema.decode("foxglove.FrameTransforms", payload)["transforms"][1]
    assert body["child_frame_id"] == "blimp_01" and body["translation"]["z"] == pytest.approx(1.0)
    assert body["translation"]["y"] == pytest.approx(-0.2)
    attitude = json.loads(received[by_topic["/blimp/01/attitude"]["id"]][-1][1])
    assert attitude["roll_deg"] == 1.5 and attitude["roll_limit_deg"] == 5.0
    assert len(received[tf_channel["id"]]) >= 40  # 20 Hz for 4 s, less start-up
    assert cpu < 0.5


def test_layout_file_names_the_live_views_topics():
    layout = json.loads((REPO / "docs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout)
    for topic in ("/blimp/01/pose", "/blimp/01/scene", "/blimp/01/attitude", "/blimp/01/cbf", "/blimp/01/timing",
                  "/tick"):
        assert topic in text, topic
    scene = BlimpScene("01")
    assert scene.frame in text and "world" in text


@pytest.mark.e2e
def test_fly_with_foxglove_serves_the_flight_live(tmp_path):
    from flight_harness import start_flight

    run = start_flight(tmp_path, "--trajectory", "line", "--speed", "8", "--no-report", "--foxglove", "0",
                       "--set", "trajectories.line.settle_s=1")
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = run.proc.stdout.readline()
            if not line:
                break
            if line.startswith("FOXGLOVE "):
                url = line.split()[1]
        assert url is not None, run.finish()
        _, channels, received = asyncio.run(foxglove_session(url, 4.0))
        out = run.finish(120)
    finally:
        run.kill_leftovers()
    by_topic = {c["topic"]: c for c in channels}
    poses = received.get(by_topic["/blimp/01/pose"]["id"], [])
    assert len(poses) >= 20, out[-2000:]  # telemetry at 20 Hz while the flight runs
    schema = Schema(base64.b64decode(by_topic["/blimp/01/pose"]["schema"]))
    pose = schema.decode("foxglove.PoseInFrame", poses[-1][1])
    assert pose["frame_id"] == "world" and 0.5 < pose["pose"]["position"]["z"] < 1.5  # the blimp flies ~1 m up
    assert "flight ended:" in out  # (landed, or aborted by a stall of this shared VM: the view is not the judge)
