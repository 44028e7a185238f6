"""NAT_FRAMEOFDATA (message 7) for NatNet 3.0 to 4.2: dataclasses, decoder and encoder (reference section 6).

Values are kept exactly as on the wire, in Motive's frame: positions in metres, Y up, quaternions in wire
order (qx, qy, qz, qw). `groundstation.natnet.axes` converts them to NED. Layout per version:

* 3.0, 3.1, 4.0: sections are `int32 count` + items; the suffix has 3 uint64 HPC stamps.
* 4.1, 4.2: every section count is followed by `int32 nBytes` (checked: the items must use exactly that
  many bytes); an assets section sits between skeletons and labeled markers; the suffix gains the two
  uint32 precision-timestamp fields. The frame params are read from where the layout puts them, never
  from a guessed offset (the SDK 4.3 Python client reads them from the precision timestamp).

The decoder is strict: every byte of the payload must be consumed and the end-of-data tag must be 0.

The frame classes are plain (not frozen) slots dataclasses: a frozen 18-field dataclass costs ~4 us to build
in CPython against ~0.5 us, and the client decodes every frame it uses. Treat them as read-only.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, TypeVar

from groundstation.natnet.wire import COUNT_SIZE, I32, VEC3, MessageId, NatNetError, Reader, Vec3, Vec4, Version, layout_for, pack_cstring

RIGID_BODY = struct.Struct("<i3f4ffH")  # id, x y z, qx qy qz qw, mean error, params: 38 bytes
MARKER = struct.Struct("<i3ffHf")  # id, x y z, size, params, residual: 26 bytes (labeled and asset markers)
_SUFFIX = struct.Struct("<IIdQQQ")  # timecode, subframe, fTimestamp, mid-exposure, data received, transmit
_PRECISION = struct.Struct("<II")
_TAIL = struct.Struct("<Hi")  # frame params, eod
_ID_COUNT = struct.Struct("<ii")
_Item = TypeVar("_Item")  # what one item of a frame's section decodes into


@dataclass(slots=True)
class RigidBodyData:
    """One rigid body of a frame, in Motive's frame. `orientation` is (qx, qy, qz, qw), scalar last."""

    id: int
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: Vec4 = (0.0, 0.0, 0.0, 1.0)
    mean_error: float = 0.0
    params: int = 1

    @property
    def tracking_valid(self) -> bool:
        """Params bit 0: Motive solved the body in this frame."""
        return bool(self.params & 1)


@dataclass(slots=True)
class MarkerSetData:
    """A named marker set and its marker positions."""

    name: str
    markers: tuple[Vec3, ...] = ()


@dataclass(slots=True)
class LabeledMarker:
    """A labeled marker (also the layout of an asset's markers). id = model id << 16 | marker id."""

    id: int
    position: Vec3 = (0.0, 0.0, 0.0)
    size: float = 0.0
    params: int = 0  # 0x01 occluded, 0x02 point-cloud solved, 0x04 model solved, 0x08 has model, ...
    residual: float = 0.0

    @property
    def model_id(self) -> int:
        return self.id >> 16

    @property
    def marker_id(self) -> int:
        return self.id & 0xFFFF


@dataclass(slots=True)
class SkeletonData:
    """A skeleton: its id and bones (rigid bodies with id = skeleton id << 16 | bone id)."""

    id: int
    rigid_bodies: tuple[RigidBodyData, ...] = ()


@dataclass(slots=True)
class AssetData:
    """A 4.1+ asset: its rigid bodies and markers."""

    id: int
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    markers: tuple[LabeledMarker, ...] = ()


@dataclass(slots=True)
class AnalogData:
    """A force plate or a device: per channel, the samples of this mocap frame."""

    id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(slots=True)
class FrameOfData:
    """One NAT_FRAMEOFDATA. HPC stamps are in server ticks (divide by ServerInfo.hpc_frequency)."""

    message_id: ClassVar[int] = MessageId.FRAMEOFDATA
    frame_number: int
    marker_sets: tuple[MarkerSetData, ...] = ()
    other_markers: tuple[Vec3, ...] = ()
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    skeletons: tuple[SkeletonData, ...] = ()
    assets: tuple[AssetData, ...] = ()  # 4.1+ only; not sent in older versions
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[AnalogData, ...] = ()
    devices: tuple[AnalogData, ...] = ()
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp: float = 0.0  # seconds since Motive started (frame number / rate)
    mid_exposure: int = 0
    data_received: int = 0
    transmit: int = 0
    precision_seconds: int = 0  # 4.1+ only
    precision_fraction: int = 0  # 4.1+ only
    params: int = 0  # 0x01 recording, 0x02 model list changed, 0x04 edit mode, 0x08 bitstream changed

    def rigid_body(self, rigid_body_id: int) -> RigidBodyData | None:
        """The rigid body with that id, or None."""
        for rb in self.rigid_bodies:
            if rb.id == rigid_body_id:
                return rb
        return None

    def payload(self, version: Version | None = None) -> bytes:
        return encode_frame_payload(self, version)

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> FrameOfData:
        return read_frame(r, version)


def _rigid_body(v: tuple) -> RigidBodyData:
    return RigidBodyData(v[0], v[1:4], v[4:8], v[8], v[9])


def _marker(v: tuple) -> LabeledMarker:
    return LabeledMarker(v[0], v[1:4], v[4], v[5], v[6])


def _fixed(r: Reader, n: int, fmt: struct.Struct) -> list[tuple]:
    # The count was checked against the bytes left, so these reads are in bounds.
    data, pos, size = r.data, r.pos, fmt.size
    r.pos = pos + n * size
    return [fmt.unpack_from(data, pos + i * size) for i in range(n)]


def _counted_fixed(r: Reader, what: str, fmt: struct.Struct) -> list[tuple]:
    return _fixed(r, r.count(what, fmt.size), fmt)


def _analog(r: Reader, what: str) -> AnalogData:
    ident = r.int32(f"{what} id")
    n = r.count(f"{what} channel count", 4)
    channels = []
    for _ in range(n):
        frames = r.count(f"{what} channel sample count", 4)
        channels.append(r.floats(frames, f"{what} samples"))
    return AnalogData(ident, tuple(channels))


def _check_end(r: Reader, what: str, end: int) -> None:
    if end >= 0 and r.pos != end:
        raise r.error(f"{what}: the declared byte count leaves {end - r.pos} bytes unread")


def _nested(r: Reader, what: str, min_item: int, sized: bool, read_one: Callable[[Reader], _Item]) -> tuple[_Item, ...]:
    """A section of variable-size items, each read by `read_one`; a sized section's byte count is checked. The readers
    are module functions, not closures: this runs five times per frame on the control tick's path."""
    n, end = r.section(what, min_item, sized)
    if not n:
        _check_end(r, what, end)
        return ()
    outer = r.enter_section(end, what)
    items = tuple([read_one(r) for _ in range(n)])
    r.leave_section(what, outer, end)
    return items


def _flat(r: Reader, what: str, fmt: struct.Struct, sized: bool, convert: Callable[[tuple], _Item]) -> tuple[_Item, ...]:
    """A section of fixed-size items, each unpacked by `fmt` and made by `convert`."""
    n, end = r.section(what, fmt.size, sized)
    items = tuple([convert(v) for v in _fixed(r, n, fmt)]) if n else ()
    _check_end(r, what, end)
    return items


def _as_is(v: tuple) -> tuple:
    return v


def _marker_set(r: Reader) -> MarkerSetData:
    return MarkerSetData(r.cstring("marker set name"), tuple(_counted_fixed(r, "marker set marker count", VEC3)))


def _skeleton(r: Reader) -> SkeletonData:
    ident = r.int32("skeleton id")
    return SkeletonData(ident, tuple(_rigid_body(v) for v in _counted_fixed(r, "skeleton bone count", RIGID_BODY)))


def _asset(r: Reader) -> AssetData:
    ident = r.int32("asset id")
    bodies = tuple(_rigid_body(v) for v in _counted_fixed(r, "asset rigid body count", RIGID_BODY))
    markers = tuple(_marker(v) for v in _counted_fixed(r, "asset marker count", MARKER))
    return AssetData(ident, bodies, markers)


def _force_plate(r: Reader) -> AnalogData:
    return _analog(r, "force plate")


def _device(r: Reader) -> AnalogData:
    return _analog(r, "device")


def read_frame(r: Reader, version: Version | None) -> FrameOfData:
    """Decode a frame payload (the reader spans exactly the payload)."""
    layout = layout_for(version, MessageId.FRAMEOFDATA)
    r.version = layout.version
    sized = layout.sized
    frame_number = r.int32("frame number")
    marker_sets = _nested(r, "marker sets", 5, sized, _marker_set)
    other_markers = _flat(r, "other markers", VEC3, sized, _as_is)
    rigid_bodies = _flat(r, "rigid bodies", RIGID_BODY, sized, _rigid_body)
    skeletons = _nested(r, "skeletons", 8, sized, _skeleton)
    assets = _nested(r, "assets", 12, True, _asset) if sized else ()  # assets exist in the sized (4.1+) layouts only
    labeled = _flat(r, "labeled markers", MARKER, sized, _marker)
    force_plates = _nested(r, "force plates", 8, sized, _force_plate)
    devices = _nested(r, "devices", 8, sized, _device)
    timecode, subframe, timestamp, mid, received, transmit = r.unpack(_SUFFIX, "frame suffix (timecode, timestamps)")
    prec_s = prec_f = 0
    if layout.precision_timestamp:
        prec_s, prec_f = r.unpack(_PRECISION, "precision timestamp")
    params, eod = r.unpack(_TAIL, "frame params and end-of-data tag")
    if eod != 0:
        raise r.error(f"end-of-data tag is {eod}, expected 0 (wrong version or corrupt frame)", r.pos - 4)
    if r.pos != r.end:
        raise r.error(f"{r.end - r.pos} bytes left over after the frame")
    return FrameOfData(frame_number, marker_sets, other_markers, rigid_bodies, skeletons, assets, labeled,
                       force_plates, devices, timecode, subframe, timestamp, mid, received, transmit, prec_s, prec_f,
                       params)


def _section(parts: list[bytes], count: int, items: bytes, sized: bool) -> None:
    if sized:
        parts.append(COUNT_SIZE.pack(count, len(items)))
    else:
        parts.append(I32.pack(count))
    parts.append(items)


def _rb_bytes(rb: RigidBodyData) -> bytes:
    return RIGID_BODY.pack(rb.id, *rb.position, *rb.orientation, rb.mean_error, rb.params)


def _marker_bytes(m: LabeledMarker) -> bytes:
    return MARKER.pack(m.id, *m.position, m.size, m.params, m.residual)


def _analog_bytes(a: AnalogData) -> bytes:
    out = [_ID_COUNT.pack(a.id, len(a.channels))]
    for channel in a.channels:
        out.append(I32.pack(len(channel)) + struct.pack(f"<{len(channel)}f", *channel))
    return b"".join(out)


def encode_frame_payload(frame: FrameOfData, version: Version | None) -> bytes:
    """Encode a frame payload in `version`'s layout; fields that version lacks (assets, precision
    timestamp before 4.1) are not sent, as Motive does when it streams an older bitstream."""
    layout = layout_for(version, MessageId.FRAMEOFDATA)
    sized = layout.sized
    try:
        parts = [I32.pack(frame.frame_number)]
        _section(parts, len(frame.marker_sets), b"".join(
            pack_cstring(ms.name) + I32.pack(len(ms.markers)) + b"".join(VEC3.pack(*m) for m in ms.markers)
            for ms in frame.marker_sets), sized)
        _section(parts, len(frame.other_markers), b"".join(VEC3.pack(*m) for m in frame.other_markers), sized)
        _section(parts, len(frame.rigid_bodies), b"".join(_rb_bytes(rb) for rb in frame.rigid_bodies), sized)
        _section(parts, len(frame.skeletons), b"".join(
            _ID_COUNT.pack(s.id, len(s.rigid_bodies)) + b"".join(_rb_bytes(rb) for rb in s.rigid_bodies)
            for s in frame.skeletons), sized)
        if sized:
            _section(parts, len(frame.assets), b"".join(
                _ID_COUNT.pack(a.id, len(a.rigid_bodies)) + b"".join(_rb_bytes(rb) for rb in a.rigid_bodies)
                + I32.pack(len(a.markers)) + b"".join(_marker_bytes(m) for m in a.markers)
                for a in frame.assets), True)
        _section(parts, len(frame.labeled_markers), b"".join(_marker_bytes(m) for m in frame.labeled_markers), sized)
        _section(parts, len(frame.force_plates), b"".join(_analog_bytes(a) for a in frame.force_plates), sized)
        _section(parts, len(frame.devices), b"".join(_analog_bytes(a) for a in frame.devices), sized)
        parts.append(_SUFFIX.pack(frame.timecode, frame.timecode_subframe, frame.timestamp, frame.mid_exposure,
                                  frame.data_received, frame.transmit))
        if layout.precision_timestamp:
            parts.append(_PRECISION.pack(frame.precision_seconds, frame.precision_fraction))
        parts.append(_TAIL.pack(frame.params, 0))
    except struct.error as exc:
        raise NatNetError(f"frame {frame.frame_number}: a field does not fit its wire type ({exc})",
                          message_id=MessageId.FRAMEOFDATA, version=layout.version) from None
    return b"".join(parts)
