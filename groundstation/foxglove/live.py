"""`groundstation foxglove`: a live view for Foxglove, in its own process, fed by the telemetry over Zenoh.

It subscribes to blimp/<id>/telemetry (a ring, polled: no callback thread, like the dashboard), turns each message
into Foxglove messages and serves them with foxglove-sdk's WebSocket server (protocol foxglove.websocket.v1) on
127.0.0.1 by default. Nothing here runs in the ground station's process: the control loop only publishes the
telemetry it publishes anyway (20 Hz).

Channels (docs/foxglove.md): `/tf` (foxglove.FrameTransforms), `/blimp/<id>/pose`, `/blimp/<id>/reference`
(foxglove.PoseInFrame), `/blimp/<id>/scene` (foxglove.SceneUpdate: planned path, path flown, geofence; 2 Hz), and
JSON for the plots: `/blimp/<id>/attitude` (roll and pitch against the barrier's limits), `/blimp/<id>/cbf`
(activity), `/blimp/<id>/rta` (the runtime assurance's mode and margin), `/blimp/<id>/timing` (latencies),
`/blimp/<id>/link_health` (the command link's delivery, delay and gap, and its warning; docs/link.md),
`/blimp/<id>/status` (safety state, links).
"""

from __future__ import annotations

import math
import multiprocessing
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from firmware_bridge.shared.attitude import euler_to_quat
from groundstation.logs.foxglove_schemas import BlimpScene, planned_path
from groundstation.records import LinkHealthTelemetry, RecordError, Telemetry

POLL_S = 0.01
SCENE_PERIOD_S = 0.5

_NUMBER = {"type": ["number", "null"]}
ATTITUDE_SCHEMA = {"type": "object", "title": "gt_mab.Attitude", "properties": {
    "roll_deg": _NUMBER, "pitch_deg": _NUMBER, "yaw_deg": _NUMBER, "roll_limit_deg": _NUMBER,
    "pitch_limit_deg": _NUMBER, "roll_margin_deg": _NUMBER, "pitch_margin_deg": _NUMBER}}
CBF_SCHEMA = {"type": "object", "title": "gt_mab.Cbf", "properties": {
    "status": {"type": ["string", "null"]}, "active": {"type": "integer"}, "active_rows": {"type": "array", "items": {"type": "string"}},
    "active_fraction": _NUMBER, "u": {"type": "array", "items": _NUMBER}, "u_nominal": {"type": "array", "items": _NUMBER}}}
TIMING_FIELDS = ("lateness_p99_ms", "lateness_max_ms", "compute_p50_ms", "compute_p99_ms", "sample_age_p99_ms",
                 "mocap_latency_ms", "mocap_age_ms", "mocap_rate_hz", "imu_age_ms", "bridge_cmd_age_ms", "missed")
TIMING_SCHEMA = {"type": "object", "title": "gt_mab.Timing", "properties": dict.fromkeys(TIMING_FIELDS, _NUMBER)}
RTA_SCHEMA = {"type": "object", "title": "gt_mab.Rta", "properties": {
    "mode": {"type": ["string", "null"]}, "backup": {"type": "integer"}, "margin_m": _NUMBER,
    "reason": {"type": ["string", "null"]}, "switches": _NUMBER, "backup_s": _NUMBER}}
LINK_HEALTH_SCHEMA = {"type": "object", "title": "gt_mab.LinkHealth", "properties": {
    "delivery_ratio": _NUMBER, "delay_p99_ms": _NUMBER, "longest_gap_ms": _NUMBER,
    "warning": {"type": ["string", "null"]}, "warned": {"type": "integer"}}}
STATUS_SCHEMA = {"type": "object", "title": "gt_mab.Status", "properties": {
    "state": {"type": ["string", "null"]}, "reason": {"type": ["string", "null"]}, "phase": {"type": ["string", "null"]},
    "t_flight": _NUMBER, "error_m": _NUMBER, "bridge_alive": {"type": ["boolean", "null"]},
    "tracking_valid": {"type": ["boolean", "null"]}}}


class LiveView:
    """Telemetry in, Foxglove channels out. `feed(telemetry)` is pure of I/O except the channels' `log` calls, so
    the conversion is tested without a server (the channels are any objects with `log(msg, log_time=ns)`)."""

    def __init__(self, config: Any, blimp_id: str, channels: dict[str, Any]) -> None:
        fence = config.safety.geofence
        self.config = config
        self.scene = BlimpScene(blimp_id, (tuple(fence.min_ned), tuple(fence.max_ned)))
        self.channels = channels
        self._plan: tuple[str | None, float | None] | None = None
        self._next_scene = -math.inf
        self.messages = 0

    def _log(self, role: str, message: Any, ns: int) -> None:
        self.channels[role].log(message, log_time=ns)
        self.messages += 1

    def feed(self, tm: Telemetry, now_ns: int | None = None) -> None:
        ns = time.time_ns() if now_ns is None else now_ns
        t = tm.t if tm.t is not None else ns * 1e-9
        st, ref, plan = tm.state, tm.reference, tm.flight_plan
        if st is not None and st.position is not None and st.euler_deg is not None and st.valid is not False:
            phi, theta, psi = (math.radians(a) for a in st.euler_deg)
            q = euler_to_quat(phi, theta, psi)
            self._log("tf", self.scene.transforms(t, st.position, q), ns)
            self._log("pose", self.scene.pose(t, st.position, q), ns)
            self.scene.add_trail(st.position)
        if ref is not None and ref.position is not None:
            yaw = math.radians(ref.yaw_deg or 0.0)
            self._log("reference", self.scene.reference(t, ref.position, yaw), ns)
            key = (plan.trajectory, plan.speed)
            if plan.t_flight is not None and plan.trajectory and key != self._plan:
                self._plan = key
                try:
                    self.scene.path = planned_path(plan.trajectory, self.config.trajectories, plan.speed or 1.0,
                                                   (*ref.position, yaw), plan.t_flight)
                except Exception:  # an unknown trajectory from another version: the trail still shows
                    self.scene.path = []
                self._next_scene = -math.inf
        cbf = tm.cbf
        limits = cbf.limits_deg if cbf is not None and cbf.limits_deg else (None, None)
        if st is not None and st.euler_deg is not None:
            roll, pitch, yaw_deg = st.euler_deg
            self._log("attitude", {
                "roll_deg": roll, "pitch_deg": pitch, "yaw_deg": yaw_deg, "roll_limit_deg": limits[0],
                "pitch_limit_deg": limits[1],
                "roll_margin_deg": None if limits[0] is None else limits[0] - abs(roll),
                "pitch_margin_deg": None if limits[1] is None else limits[1] - abs(pitch)}, ns)
        if cbf is not None:
            cmd = tm.command
            self._log("cbf", {"status": None if cbf.status is None else str(cbf.status), "active": 1 if cbf.active else 0,
                              "active_rows": list(cbf.active), "active_fraction": cbf.active_fraction,
                              "u": list(cmd.u) if cmd is not None and cmd.u is not None else [],
                              "u_nominal": list(cmd.u_nominal) if cmd is not None and cmd.u_nominal is not None else []}, ns)
        if tm.rta is not None:
            rta = tm.rta
            self._log("rta", {"mode": None if rta.mode is None else str(rta.mode), "backup": int(rta.mode == "backup"),
                              "margin_m": rta.margin_m, "reason": rta.reason, "switches": rta.switches,
                              "backup_s": rta.backup_s}, ns)
        tim, link = tm.timing, tm.link
        self._log("timing", {
            "lateness_p99_ms": tim.lateness_ms.p99, "lateness_max_ms": tim.lateness_ms.max,
            "compute_p50_ms": tim.compute_ms.p50, "compute_p99_ms": tim.compute_ms.p99,
            "sample_age_p99_ms": tim.sample_age_ms.p99, "mocap_latency_ms": link.mocap.latency_ms,
            "mocap_age_ms": link.mocap.age_ms, "mocap_rate_hz": link.mocap.rate_hz, "imu_age_ms": link.imu.age_ms,
            "bridge_cmd_age_ms": link.bridge.cmd_age_ms, "missed": tim.missed}, ns)
        self._log_link_health(link.health, ns)
        self._log("status", {
            "state": None if tm.safety.state is None else str(tm.safety.state), "reason": tm.safety.reason,
            "phase": plan.phase, "t_flight": plan.t_flight, "error_m": tm.error.distance if tm.error else None,
            "bridge_alive": link.bridge.alive, "tracking_valid": link.mocap.tracking_valid}, ns)
        if t >= self._next_scene:
            self._next_scene = t + SCENE_PERIOD_S
            self._log("scene", self.scene.scene(t), ns)

    def _log_link_health(self, health: LinkHealthTelemetry, ns: int) -> None:
        if health.delivery_ratio is None and health.warning is None:  # nothing judged yet: nothing to plot
            return
        self._log("link_health", {
            "delivery_ratio": health.delivery_ratio, "delay_p99_ms": health.delay_p99_ms,
            "longest_gap_ms": health.longest_gap_ms, "warning": health.warning,
            "warned": int(health.warning is not None)}, ns)


def make_channels(blimp_id: str, context: Any) -> dict[str, Any]:
    """The live view's foxglove-sdk channels, in `context`."""
    import foxglove
    from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel

    top = BlimpScene(blimp_id).topics
    base = f"/blimp/{blimp_id}"
    return {
        "tf": FrameTransformsChannel(top["tf"], context=context),
        "pose": PoseInFrameChannel(top["pose"], context=context),
        "reference": PoseInFrameChannel(top["reference"], context=context),
        "scene": SceneUpdateChannel(top["scene"], context=context),
        "attitude": foxglove.Channel(f"{base}/attitude", schema=ATTITUDE_SCHEMA, context=context),
        "cbf": foxglove.Channel(f"{base}/cbf", schema=CBF_SCHEMA, context=context),
        "rta": foxglove.Channel(f"{base}/rta", schema=RTA_SCHEMA, context=context),
        "timing": foxglove.Channel(f"{base}/timing", schema=TIMING_SCHEMA, context=context),
        "link_health": foxglove.Channel(f"{base}/link_health", schema=LINK_HEALTH_SCHEMA, context=context),
        "status": foxglove.Channel(f"{base}/status", schema=STATUS_SCHEMA, context=context),
    }


def run_live_view(config: Any, connect_endpoints: Sequence[str], blimp_id: str, *, host: str = "127.0.0.1",
                  port: int = 8765, duration_s: float | None = None, stop: threading.Event | None = None) -> int:
    """Serve until SIGINT/SIGTERM, `stop`, or `duration_s`. Prints `FOXGLOVE ws://HOST:PORT` (the real port when
    `port` is 0) and `READY` on stdout. Returns 0; the Zenoh session and the server are closed on every path."""
    import foxglove
    from zenoh.handlers import RingChannel

    from firmware_bridge.shared.keys import blimp_keys
    from firmware_bridge.shared.security import DASHBOARD
    from firmware_bridge.shared.session import open_session

    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    foxglove.set_log_level("WARN")
    context = foxglove.Context()
    channels = make_channels(blimp_id, context)
    view = LiveView(config, blimp_id, channels)
    # A viewer like the dashboard: on the secured link it is the `dashboard` role (telemetry in, nothing out), with
    # the viewer's ACL: this blimp's telemetry from the station (or the router) only.
    session = open_session(connect=list(connect_endpoints), link=config.link, role=DASHBOARD, blimps=[blimp_id])
    server = None
    try:
        sub = session.declare_subscriber(blimp_keys(config.link, blimp_id).telemetry, RingChannel(8))
        server = foxglove.start_server(name=f"gt-mab {blimp_id}", host=host, port=port, context=context)
        print(f"FOXGLOVE ws://{host}:{server.port}", flush=True)
        print("READY", flush=True)
        deadline = math.inf if duration_s is None else time.monotonic() + duration_s
        bad = 0
        while not stop.is_set() and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                stop.wait(POLL_S)
                continue
            try:
                view.feed(Telemetry.from_wire(sample.payload.to_bytes()))
            except RecordError:
                bad += 1
        if bad:
            print(f"foxglove: {bad} undecodable telemetry messages", file=sys.stderr)
    finally:
        if server is not None:
            server.stop()
        session.close()
    return 0


def spawn_live_view(config: Any, connect_endpoints: Sequence[str], blimp_id: str, port: int) -> multiprocessing.process.BaseProcess:
    """`run_live_view` in a fresh interpreter (spawn: the caller has a Zenoh session open); stop it with terminate()."""
    context = multiprocessing.get_context("spawn")
    process = context.Process(target=_live_view_process, args=(config, [str(e) for e in connect_endpoints], blimp_id, port),
                              name=f"foxglove-{blimp_id}", daemon=True)
    process.start()
    return process


def _live_view_process(config: Any, connect_endpoints: list[str], blimp_id: str, port: int) -> None:
    import os

    os.nice(10)  # started by fly on the control loop's machine: the view yields to the flight's processes
    try:
        code = run_live_view(config, connect_endpoints, blimp_id, port=port)
    except KeyboardInterrupt:
        code = 130
    sys.exit(code)
