"""NAT_MODELDEF (message 5): data descriptions for NatNet 3.0 to 4.2 (reference section 7).

* 3.x: rigid-body descriptions carry marker offsets and active labels.
* 4.0: + marker names.
* 4.1: + `int32 sizeInBytes` after every description type (checked exactly); asset descriptions (type 6).
  A description type this decoder does not know is kept as `UnknownDescription` (4.1+ only, where its size
  lets it be skipped; before 4.1 an unknown type cannot be skipped and is an error).
* 4.2: + a rotation-offset quaternion (qx, qy, qz, qw) in rigid-body descriptions.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from groundstation.natnet.wire import (
    F32,
    I32,
    VEC3,
    VEC4,
    Layout,
    MessageId,
    NatNetError,
    Reader,
    Vec3,
    Vec4,
    Version,
    layout_for,
    pack_cstring,
)

MARKER_SET, RIGID_BODY, SKELETON, FORCE_PLATE, DEVICE, CAMERA, ASSET = range(7)
_RB_HEAD = struct.Struct("<ii3f")
_ASSET_MARKER = struct.Struct("<i3ffH")
_II = struct.Struct("<ii")
_III = struct.Struct("<iii")


@dataclass(frozen=True, slots=True)
class MarkerSetDescription:
    type_id: ClassVar[int] = MARKER_SET
    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class RigidBodyMarker:
    """A marker of a rigid-body description: offset in the body frame, active label, name (4.0+)."""

    offset: Vec3 = (0.0, 0.0, 0.0)
    active_label: int = 0
    name: str | None = None


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """A rigid body's name, id, parent, pivot offset, rotation offset (4.2+, (qx, qy, qz, qw)) and markers."""

    type_id: ClassVar[int] = RIGID_BODY
    name: str
    id: int
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    orientation: Vec4 | None = None
    markers: tuple[RigidBodyMarker, ...] = ()


@dataclass(frozen=True, slots=True)
class SkeletonDescription:
    type_id: ClassVar[int] = SKELETON
    name: str
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class ForcePlateDescription:
    type_id: ClassVar[int] = FORCE_PLATE
    id: int
    serial: str
    width: float
    length: float
    origin: Vec3
    calibration: tuple[float, ...]  # 12 x 12, row major
    corners: tuple[float, ...]  # 4 x 3
    plate_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DeviceDescription:
    type_id: ClassVar[int] = DEVICE
    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class CameraDescription:
    type_id: ClassVar[int] = CAMERA
    name: str
    position: Vec3
    orientation: Vec4


@dataclass(frozen=True, slots=True)
class AssetMarkerDescription:
    name: str
    id: int
    position: Vec3
    size: float
    params: int


@dataclass(frozen=True, slots=True)
class AssetDescription:
    type_id: ClassVar[int] = ASSET
    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    markers: tuple[AssetMarkerDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class UnknownDescription:
    """A 4.1+ description of a type this decoder does not know, kept as raw bytes."""

    type_id: int
    data: bytes


Description = (MarkerSetDescription | RigidBodyDescription | SkeletonDescription | ForcePlateDescription
               | DeviceDescription | CameraDescription | AssetDescription | UnknownDescription)


@dataclass(frozen=True, slots=True)
class ModelDefinitions:
    """NAT_MODELDEF: the data descriptions in the order the server sent them."""

    message_id: ClassVar[int] = MessageId.MODELDEF
    descriptions: tuple[Description, ...] = ()

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """The top-level rigid-body descriptions."""
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))

    def find_rigid_body(self, key: str | int) -> RigidBodyDescription | None:
        """The rigid body named `key`, or with id `key` (an int, or a string of digits if no name matches)."""
        bodies = self.rigid_bodies
        if isinstance(key, str):
            for rb in bodies:
                if rb.name == key:
                    return rb
            if not key.strip().lstrip("-").isdigit():
                return None
            key = int(key)
        for rb in bodies:
            if rb.id == key:
                return rb
        return None

    def payload(self, version: Version | None = None) -> bytes:
        layout = layout_for(version, MessageId.MODELDEF)
        parts = [I32.pack(len(self.descriptions))]
        try:
            for d in self.descriptions:
                body = _encode_description(d, layout)
                parts.append(I32.pack(d.type_id))
                if layout.sized:
                    parts.append(I32.pack(len(body)))
                parts.append(body)
        except struct.error as exc:
            raise NatNetError(f"a description field does not fit its wire type ({exc})",
                              message_id=MessageId.MODELDEF, version=layout.version) from None
        return b"".join(parts)

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> ModelDefinitions:
        layout = layout_for(version, MessageId.MODELDEF)
        r.version = layout.version
        n = r.count("description count", 8 if layout.sized else 4)
        out: list[Description] = []
        for _ in range(n):
            type_start = r.pos
            type_id = r.int32("description type")
            end = -1
            if layout.sized:
                size_at = r.pos
                size = r.int32("description size")
                if not 0 <= size <= r.end - r.pos:
                    raise r.error(f"description size {size} is impossible with {r.end - r.pos} bytes left", size_at)
                end = r.pos + size
            reader = _READERS.get(type_id)
            if reader is None:
                if end < 0:
                    raise r.error(f"unknown description type {type_id} (cannot be skipped before NatNet 4.1)",
                                  type_start)
                out.append(UnknownDescription(type_id, r.data[r.pos:end]))
                r.pos = end
                continue
            outer = r.enter_section(end, f"description {len(out)} (type {type_id})")
            out.append(reader(r, layout))
            r.leave_section(f"description type {type_id}", outer, end)
        r.expect_end()
        return cls(tuple(out))


def _strings(r: Reader, what: str) -> tuple[str, ...]:
    n = r.count(f"{what} count", 1)
    return tuple(r.cstring(what) for _ in range(n))


def _read_marker_set(r: Reader, layout: Layout) -> MarkerSetDescription:
    return MarkerSetDescription(r.cstring("marker set name"), _strings(r, "marker name"))


def _read_rigid_body(r: Reader, layout: Layout) -> RigidBodyDescription:
    name = r.cstring("rigid body name")
    ident, parent, *offset = r.unpack(_RB_HEAD, "rigid body id, parent and offset")
    orientation = tuple(r.unpack(VEC4, "rigid body orientation")) if layout.rigid_body_orientation else None
    n = r.count("rigid body marker count", 16)
    offsets = [r.unpack(VEC3, "marker offset") for _ in range(n)]
    labels = [r.int32("marker active label") for _ in range(n)]
    names = [r.cstring("marker name") for _ in range(n)] if layout.marker_names else [None] * n
    markers = tuple(RigidBodyMarker(tuple(o), lab, nm) for o, lab, nm in zip(offsets, labels, names))
    return RigidBodyDescription(name, ident, parent, tuple(offset), orientation, markers)


def _read_skeleton(r: Reader, layout: Layout) -> SkeletonDescription:
    name = r.cstring("skeleton name")
    ident = r.int32("skeleton id")
    n = r.count("skeleton bone count", 25)
    return SkeletonDescription(name, ident, tuple(_read_rigid_body(r, layout) for _ in range(n)))


def _read_force_plate(r: Reader, layout: Layout) -> ForcePlateDescription:
    ident = r.int32("force plate id")
    serial = r.cstring("force plate serial")
    width, length = r.floats(2, "force plate size")
    ox, oy, oz = r.floats(3, "force plate origin")
    calibration = r.floats(144, "force plate calibration matrix")
    corners = r.floats(12, "force plate corners")
    plate_type, data_type = r.unpack(_II, "force plate type")
    return ForcePlateDescription(ident, serial, width, length, (ox, oy, oz), calibration, corners, plate_type, data_type,
                                 _strings(r, "force plate channel name"))


def _read_device(r: Reader, layout: Layout) -> DeviceDescription:
    ident = r.int32("device id")
    name = r.cstring("device name")
    serial = r.cstring("device serial")
    device_type, data_type = r.unpack(_II, "device type")
    return DeviceDescription(ident, name, serial, device_type, data_type, _strings(r, "device channel name"))


def _read_camera(r: Reader, layout: Layout) -> CameraDescription:
    name = r.cstring("camera name")
    px, py, pz = r.floats(3, "camera position")
    qx, qy, qz, qw = r.floats(4, "camera orientation")
    return CameraDescription(name, (px, py, pz), (qx, qy, qz, qw))


def _read_asset(r: Reader, layout: Layout) -> AssetDescription:
    name = r.cstring("asset name")
    asset_type, ident = r.unpack(_II, "asset type and id")
    n = r.count("asset rigid body count", 25)
    bodies = tuple(_read_rigid_body(r, layout) for _ in range(n))
    n = r.count("asset marker count", 23)
    markers = []
    for _ in range(n):
        mname = r.cstring("asset marker name")
        mid, x, y, z, size, params = r.unpack(_ASSET_MARKER, "asset marker")
        markers.append(AssetMarkerDescription(mname, mid, (x, y, z), size, params))
    return AssetDescription(name, asset_type, ident, bodies, tuple(markers))


_READERS: dict[int, Callable[[Reader, Layout], Description]] = {
    MARKER_SET: _read_marker_set, RIGID_BODY: _read_rigid_body, SKELETON: _read_skeleton, FORCE_PLATE: _read_force_plate,
    DEVICE: _read_device, CAMERA: _read_camera, ASSET: _read_asset,
}


def _pack_strings(names: tuple[str, ...]) -> bytes:
    return I32.pack(len(names)) + b"".join(pack_cstring(n) for n in names)


def _floats(values, n: int, what: str) -> bytes:
    values = tuple(values)
    if len(values) != n:
        raise NatNetError(f"{what}: expected {n} numbers, got {len(values)}", message_id=MessageId.MODELDEF)
    return struct.pack(f"<{n}f", *values)


def _encode_rigid_body(d: RigidBodyDescription, layout: Layout) -> bytes:
    out = [pack_cstring(d.name), _RB_HEAD.pack(d.id, d.parent_id, *d.offset)]
    if layout.rigid_body_orientation:
        out.append(VEC4.pack(*(d.orientation if d.orientation is not None else (0.0, 0.0, 0.0, 1.0))))
    out.append(I32.pack(len(d.markers)))
    out.extend(VEC3.pack(*m.offset) for m in d.markers)
    out.extend(I32.pack(m.active_label) for m in d.markers)
    if layout.marker_names:
        out.extend(pack_cstring(m.name or "") for m in d.markers)
    return b"".join(out)


def _encode_description(d: Description, layout: Layout) -> bytes:
    """One description's bytes after its type (and size) fields, in `layout`; fields the version lacks are
    not sent (marker names before 4.0, the orientation before 4.2)."""
    if isinstance(d, MarkerSetDescription):
        return pack_cstring(d.name) + _pack_strings(d.marker_names)
    if isinstance(d, RigidBodyDescription):
        return _encode_rigid_body(d, layout)
    if isinstance(d, SkeletonDescription):
        return (pack_cstring(d.name) + _II.pack(d.id, len(d.rigid_bodies))
                + b"".join(_encode_rigid_body(rb, layout) for rb in d.rigid_bodies))
    if isinstance(d, ForcePlateDescription):
        return (I32.pack(d.id) + pack_cstring(d.serial) + F32.pack(d.width) + F32.pack(d.length)
                + _floats(d.origin, 3, "force plate origin") + _floats(d.calibration, 144, "force plate calibration")
                + _floats(d.corners, 12, "force plate corners") + _II.pack(d.plate_type, d.channel_data_type)
                + _pack_strings(d.channel_names))
    if isinstance(d, DeviceDescription):
        return (I32.pack(d.id) + pack_cstring(d.name) + pack_cstring(d.serial)
                + _II.pack(d.device_type, d.channel_data_type) + _pack_strings(d.channel_names))
    if isinstance(d, CameraDescription):
        return pack_cstring(d.name) + _floats(d.position, 3, "camera position") + _floats(d.orientation, 4, "camera orientation")
    if isinstance(d, AssetDescription):
        out = [pack_cstring(d.name), _III.pack(d.asset_type, d.id, len(d.rigid_bodies))]
        out.extend(_encode_rigid_body(rb, layout) for rb in d.rigid_bodies)
        out.append(I32.pack(len(d.markers)))
        out.extend(pack_cstring(m.name) + _ASSET_MARKER.pack(m.id, *m.position, m.size, m.params) for m in d.markers)
        return b"".join(out)
    if isinstance(d, UnknownDescription):
        if not layout.sized:
            raise NatNetError(f"description type {d.type_id} cannot be sent before NatNet 4.1",
                              message_id=MessageId.MODELDEF, version=layout.version)
        return d.data
    raise NatNetError(f"not a data description: {d!r}", message_id=MessageId.MODELDEF)
