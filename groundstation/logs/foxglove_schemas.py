"""Foxglove's well-known schemas for the blimp: frames, poses, the reference path and the scene, built from the typed
records (in the flight log's writer process) or from telemetry (in `groundstation foxglove`'s process).

Encoding: protobuf, with the schemas foxglove-sdk ships (`foxglove.messages.X.get_schema()`: the binary
FileDescriptorSet Foxglove's 3-D panel, Rerun and the SDK's own readers expect) and its encoders
(`X(...).encode()`, ~3 us a message). So no schema is written by hand here, and the file's channels are exactly what
the SDK's own `FrameTransformsChannel`, `PoseInFrameChannel`, ... would write.

Frames (Foxglove's 3-D panel thinks Z up):
- `world`: the lab, Z up: x North, y West, z Up (NED turned 180 deg about North). The display frame.
- `ned`: the station's NED frame, a fixed child of `world` (every `/tf` message carries it, so a seek finds it).
- `blimp_<id>`: the blimp's body, FLU (x forward, y left, z up: the FRD body turned 180 deg about x), child of
  `world`. A level blimp facing North has the identity orientation in `world`.

Topics: `/tf` (foxglove.FrameTransforms: world -> ned, world -> blimp_<id>), `/blimp/<id>/pose` and
`/blimp/<id>/reference` (foxglove.PoseInFrame in `world`), `/blimp/<id>/scene` (foxglove.SceneUpdate: the planned
reference path, the path flown so far, the geofence). docs/foxglove.md lists them with the layout.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from firmware_bridge.shared.attitude import euler_to_quat, qmul, yaw_quat

WORLD = "world"
NED_FRAME = "ned"
_Q_X180 = (0.0, 1.0, 0.0, 0.0)  # (w, x, y, z): 180 deg about x; NED -> world, and FRD -> FLU
PATH_POINTS = 400  # at most this many points on the planned path
TRAIL_POINTS = 600  # ... and on the path flown so far (older points are thinned out)


def body_frame(blimp_id: str) -> str:
    return f"blimp_{blimp_id}"


def topics(blimp_id: str) -> dict[str, str]:
    """Topic by role: tf, pose, reference, scene."""
    return {"tf": "/tf", "pose": f"/blimp/{blimp_id}/pose", "reference": f"/blimp/{blimp_id}/reference",
            "scene": f"/blimp/{blimp_id}/scene"}


def ned_to_world(p: Sequence[float]) -> tuple[float, float, float]:
    """A NED position in `world` (x North, y West, z Up)."""
    return (float(p[0]), -float(p[1]), -float(p[2]))


def body_to_world(q_nb: Sequence[float]) -> tuple[float, float, float, float]:
    """The FRD-body-to-NED quaternion (w, x, y, z) as the FLU body's orientation in `world` (w, x, y, z)."""
    w, x, y, z = qmul(qmul(_Q_X180, q_nb), _Q_X180)
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def _m() -> Any:
    import foxglove.messages as messages  # foxglove-sdk: a runtime dependency (pyproject.toml)

    return messages


def timestamp(t: float) -> Any:
    """Seconds (the records' monotonic time) as a foxglove.Timestamp."""
    t = max(0.0, t) if math.isfinite(t) else 0.0
    sec = int(t)
    return _m().Timestamp(sec=sec, nsec=min(999_999_999, round((t - sec) * 1e9)))


def _parts(p_ned: Sequence[float], q_nb: Sequence[float]) -> tuple[Any, Any]:
    """(foxglove.Vector3, foxglove.Quaternion) of a NED pose in `world` (the SDK's messages are write-only)."""
    m = _m()
    x, y, z = ned_to_world(p_ned)
    w, qx, qy, qz = body_to_world(q_nb)
    return m.Vector3(x=x, y=y, z=z), m.Quaternion(x=qx, y=qy, z=qz, w=w)


def _pose(p_ned: Sequence[float], q_nb: Sequence[float]) -> Any:
    position, orientation = _parts(p_ned, q_nb)
    return _m().Pose(position=position, orientation=orientation)


class BlimpScene:
    """Builds the Foxglove messages of one blimp (pure: no I/O; the caller logs or publishes them)."""

    def __init__(self, blimp_id: str, geofence: tuple[Sequence[float], Sequence[float]] | None = None) -> None:
        self.blimp_id = blimp_id
        self.frame = body_frame(blimp_id)
        self.topics = topics(blimp_id)
        self.geofence = geofence
        self.path: list[tuple[float, float, float]] = []  # planned reference path, NED
        self.trail: list[tuple[float, float, float]] = []  # flown so far, NED
        self._trail_stride = 1
        self._trail_count = 0

    # ------------------------------------------------------------------ per sample
    def transforms(self, t: float, p_ned: Sequence[float], q_nb: Sequence[float]) -> Any:
        """foxglove.FrameTransforms: world -> ned (fixed) and world -> blimp_<id>."""
        m = _m()
        ts = timestamp(t)
        translation, rotation = _parts(p_ned, q_nb)
        ned = m.FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=NED_FRAME,
                               translation=m.Vector3(x=0.0, y=0.0, z=0.0), rotation=m.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0))
        body = m.FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=self.frame,
                                translation=translation, rotation=rotation)
        return m.FrameTransforms(transforms=[ned, body])

    def pose(self, t: float, p_ned: Sequence[float], q_nb: Sequence[float]) -> Any:
        """foxglove.PoseInFrame of the blimp in `world`."""
        return _m().PoseInFrame(timestamp=timestamp(t), frame_id=WORLD, pose=_pose(p_ned, q_nb))

    def reference(self, t: float, ref_ned: Sequence[float], yaw: float) -> Any:
        """foxglove.PoseInFrame of the reference (position, yaw; level) in `world`."""
        return _m().PoseInFrame(timestamp=timestamp(t), frame_id=WORLD, pose=_pose(ref_ned, yaw_quat(yaw)))

    def add_trail(self, p_ned: Sequence[float]) -> None:
        """Remember a flown position (thinned: the trail keeps at most TRAIL_POINTS, evenly spread)."""
        self._trail_count += 1
        if self._trail_count % self._trail_stride:
            return
        self.trail.append((float(p_ned[0]), float(p_ned[1]), float(p_ned[2])))
        if len(self.trail) > TRAIL_POINTS:
            self.trail = self.trail[::2]
            self._trail_stride *= 2

    # ------------------------------------------------------------------ scene
    def scene(self, t: float) -> Any:
        """foxglove.SceneUpdate: the planned path (green), the path flown (orange), the geofence (grey box)."""
        m = _m()
        ts = timestamp(t)
        entities = []

        def line(name: str, points: list[tuple[float, float, float]], color: tuple[float, float, float, float],
                 thickness: float) -> None:
            if len(points) < 2:
                return
            pts = [m.Point3(x=x, y=y, z=z) for x, y, z in (ned_to_world(p) for p in points)]
            prim = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=thickness, scale_invariant=True,
                                   points=pts, color=m.Color(r=color[0], g=color[1], b=color[2], a=color[3]))
            entities.append(m.SceneEntity(timestamp=ts, frame_id=WORLD, id=name, lines=[prim], frame_locked=True))

        line("reference_path", self.path, (0.2, 0.8, 0.3, 1.0), 3.0)
        line("flown_path", self.trail, (1.0, 0.55, 0.1, 1.0), 2.0)
        if self.geofence is not None:
            lo, hi = ned_to_world(self.geofence[0]), ned_to_world(self.geofence[1])
            centre = [(a + b) / 2 for a, b in zip(lo, hi)]
            size = [abs(b - a) for a, b in zip(lo, hi)]
            cube = m.CubePrimitive(
                pose=m.Pose(position=m.Vector3(x=centre[0], y=centre[1], z=centre[2]),
                            orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                size=m.Vector3(x=size[0], y=size[1], z=size[2]), color=m.Color(r=0.6, g=0.6, b=0.6, a=0.08))
            entities.append(m.SceneEntity(timestamp=ts, frame_id=WORLD, id="geofence", cubes=[cube], frame_locked=True))
        return m.SceneUpdate(entities=entities)


def state_pose(state: Sequence[float]) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """(NED position, body-to-NED quaternion) of the 12-state (u v w p q r x y z phi theta psi)."""
    return (float(state[6]), float(state[7]), float(state[8])), euler_to_quat(float(state[9]), float(state[10]), float(state[11]))


def planned_path(kind: Any, trajectories: Any, speed: float, ref: Sequence[float], t_flight: float,
                 points: int = PATH_POINTS) -> list[tuple[float, float, float]]:
    """The whole planned reference path (NED), from one reference sample: the trajectory `kind` at `speed` with the
    `trajectories` settings (a TrajectorySettings), placed so that it passes through `ref` (x, y, z, psi) at
    `t_flight`. The trajectories are defined relative to their start, so one sample fixes the start."""
    import numpy as np

    from groundstation.trajectory import make_trajectory

    yaw = float(ref[3]) if len(ref) > 3 else 0.0
    unit = make_trajectory(kind, trajectories, np.zeros(3), yaw, speed)
    start = np.asarray(ref[:3], dtype=float) - unit(max(0.0, t_flight)).position
    duration = float(unit.duration)
    out = []
    for i in range(points):
        p = start + unit(duration * i / (points - 1)).position
        out.append((float(p[0]), float(p[1]), float(p[2])))
    return out


class LogChannels:
    """The well-known-schema channels of a flight log, written beside its JSON channels by the log writer process
    (groundstation.logs.flightlog) from the typed records it gets: the metadata (blimp id, plan, geofence) and each
    tick (estimated pose, reference). Registers its schemas and channels on the MCAP writer on first use. Never
    raises into the writer: a failure is counted (`errors`, `first_error`) and the JSON record is logged regardless."""

    SCENE_PERIOD_S = 1.0  # the scene (paths, geofence) is re-sent this often, so a seek finds a recent one

    def __init__(self, writer: Any) -> None:
        self._writer = writer
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._scene: BlimpScene | None = None
        self._plan: tuple[Any, Any, float] | None = None  # (kind, TrajectorySettings, speed) from the metadata
        self._path_done = False
        self._next_scene = -math.inf
        self.counts: dict[str, int] = {}
        self.errors = 0
        self.first_error: str | None = None

    def add(self, record: Any, t: float, publish_ns: int) -> None:
        from groundstation.records import FlightMetadata, TickRecord

        try:
            if isinstance(record, TickRecord):
                self._tick(record, t, publish_ns)
            elif isinstance(record, FlightMetadata):
                self._metadata(record)
        except Exception as exc:  # the JSON channels are the record of truth; these are a view of them
            self.errors += 1
            if self.first_error is None:
                self.first_error = f"{type(exc).__name__}: {exc}"

    def _metadata(self, meta: Any) -> None:
        from firmware_bridge.shared.typed_config import build
        from groundstation.config import GeofenceSettings, TrajectorySettings

        config = meta.config or {}
        blimp_id = str((config.get("blimp") or {}).get("id", "01"))
        fence = None
        try:
            g = build(GeofenceSettings, ((config.get("safety") or {}).get("geofence")) or {})
            fence = (tuple(g.min_ned), tuple(g.max_ned))
        except Exception:
            fence = None
        self._scene = BlimpScene(blimp_id, fence)
        try:
            self._plan = (meta.trajectory, build(TrajectorySettings, config.get("trajectories") or {}),
                          float(meta.speed if meta.speed is not None else 1.0))
        except Exception:
            self._plan = None

    def _tick(self, tick: Any, t: float, publish_ns: int) -> None:
        if not tick.valid or tick.state is None or len(tick.state) < 12:
            return
        scene = self._scene
        if scene is None:
            scene = self._scene = BlimpScene("01")
        p, q = state_pose(tick.state)
        if not all(math.isfinite(v) for v in (*p, *q)):
            return
        top = scene.topics
        self._emit(top["tf"], t, publish_ns, scene.transforms(t, p, q))
        self._emit(top["pose"], t, publish_ns, scene.pose(t, p, q))
        ref = tick.ref
        if ref is not None and len(ref) >= 4 and all(math.isfinite(v) for v in ref[:4]):
            self._emit(top["reference"], t, publish_ns, scene.reference(t, ref[:3], ref[3]))
            if not self._path_done and self._plan is not None and tick.t_flight is not None:
                self._path_done = True
                kind, trajectories, speed = self._plan
                try:
                    scene.path = planned_path(kind, trajectories, speed, ref, float(tick.t_flight))
                except Exception:
                    scene.path = []
                self._next_scene = -math.inf
        scene.add_trail(p)
        if t >= self._next_scene:
            self._next_scene = t + self.SCENE_PERIOD_S
            self._emit(top["scene"], t, publish_ns, scene.scene(t))

    def _emit(self, topic: str, t: float, publish_ns: int, message: Any) -> None:
        channel_id = self._channels.get(topic)
        if channel_id is None:
            schema = type(message).get_schema()
            schema_id = self._writer.register_schema(schema.name, schema.encoding, schema.data)
            channel_id = self._writer.register_channel(topic, schema.encoding, schema_id)
            self._channels[topic] = channel_id
            self._sequence[topic] = 0
        seq = self._sequence[topic] = (self._sequence[topic] + 1) & 0xFFFFFFFF
        log_time = max(0, round(t * 1e9)) if math.isfinite(t) else 0
        self._writer.add_message(channel_id, log_time=log_time, data=message.encode(), publish_time=publish_ns, sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1
