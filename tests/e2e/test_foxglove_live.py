"""Foxglove live: the live view's WebSocket server spoken to as Foxglove does (subprotocol foxglove.websocket.v1:
serverInfo, advertise, subscribe, binary message data), fed by telemetry over Zenoh from a stand-in ground station,
and `fly --foxglove` serving a flight. Everything on 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from protobuf_lite import Schema
from telemetry_samples import telemetry

from groundstation.config import SystemConfig
from groundstation.records import LinkHealthTelemetry
from tools.benchlib import cpu_seconds

REPO = Path(__file__).resolve().parents[2]
CONFIG = SystemConfig()


# ------------------------------------------------------------------------------------------ live, over WebSocket
INSECURE = dataclasses.replace(CONFIG.link, security="insecure")  # the stand-in and the view on plain tcp/ (the
# secured live view is flown in test_fly_with_foxglove_serves_the_flight_live)


HEALTH = LinkHealthTelemetry(0.99, 1.2, 110.0, None)  # a judged link: its channel carries something too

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
            self.pub.put(telemetry(self.sent, time.monotonic(), x=0.1 + 0.01 * (time.monotonic() - t0),
                                  health=HEALTH).to_wire())

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.session.close()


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
@pytest.mark.realtime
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


@pytest.mark.e2e
@pytest.mark.realtime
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
