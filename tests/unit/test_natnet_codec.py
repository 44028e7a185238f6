"""NatNet codec: the real Motive packets byte for byte, synthetic 4.1/4.2 packets, every message, strictness,
and none of the official clients' known bugs (reference natnet.md section 9)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.natnet import (
    AnalogData,
    AssetData,
    AssetDescription,
    AssetMarkerDescription,
    CameraDescription,
    Connect,
    ConnectionOptions,
    DeviceDescription,
    Disconnect,
    DisconnectByTimeout,
    Discovery,
    EchoRequest,
    EchoResponse,
    ForcePlateDescription,
    FrameOfData,
    KeepAlive,
    LabeledMarker,
    MarkerSetData,
    MarkerSetDescription,
    MessageId,
    MessageString,
    ModelDefinitions,
    NatNetError,
    Request,
    RequestFrameOfData,
    RequestModelDef,
    Response,
    RigidBodyData,
    RigidBodyDescription,
    RigidBodyMarker,
    ServerInfo,
    SkeletonData,
    SkeletonDescription,
    UnknownDescription,
    UnrecognizedRequest,
    Version,
    decode,
    encode,
)
from groundstation.natnet.wire import SUPPORTED_VERSIONS

FIXTURES = Path(__file__).resolve().parents[1] / "data" / "natnet"
V30, V31, V40, V41, V42 = SUPPORTED_VERSIONS

# Reference section 6.2: a one-rigid-body 4.1 frame built from PacketClient 4.1's layout.
SYNTHETIC_41 = bytes.fromhex(
    "0700a000d2040000 0000000000000000 0000000000000000 0100000026000000 01000000cdcccc3d9a99993f9a9999be"
    "000000000000000000000000 0000803f 17b75139 0100 0000000000000000 0000000000000000 0000000000000000"
    "0000000000000000 0000000000000000 0000000000000000 0000000000802440 e803000000000000 d007000000000000"
    "b80b000000000000 0000000000000000 0000 00000000".replace(" ", ""))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def rich_frame(frame_number: int = 42) -> FrameOfData:
    """A frame with something in every section (float32-exact values so equality holds after a round trip)."""
    rb = RigidBodyData(3, (f32(0.1), f32(1.5), f32(-0.25)), (f32(0.5), f32(-0.5), f32(0.5), f32(0.5)), f32(3e-4), 1)
    lost = RigidBodyData(-7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, 0)
    marker = LabeledMarker((3 << 16) | 2, (f32(0.2), f32(1.25), 0.5), f32(0.014), 0x0A, f32(2e-4))
    return FrameOfData(
        frame_number=frame_number,
        marker_sets=(MarkerSetData("blimp", ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))), MarkerSetData("all", ())),
        other_markers=((0.5, 0.25, 0.125),),
        rigid_bodies=(rb, lost),
        skeletons=(SkeletonData(5, ((rb.__class__((5 << 16) | 1, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0, 1.0), 0.0, 1)),)),),
        assets=(AssetData(9, (rb,), (marker,)),),
        labeled_markers=(marker, LabeledMarker(50007, (0.0, 0.0, 0.0), f32(0.02), 0x12, 0.0)),
        force_plates=(AnalogData(1, ((1.0, 2.0), (3.0,))),),
        devices=(AnalogData(2, ((0.5,),)),),
        timecode=0x01020304, timecode_subframe=7, timestamp=frame_number / 120, mid_exposure=10_000_000,
        data_received=10_045_000, transmit=10_055_000, precision_seconds=1_700_000_000, precision_fraction=12345,
        params=0x01,
    )


def rich_modeldef() -> ModelDefinitions:
    markers = (RigidBodyMarker((f32(0.1), 0.0, 0.0), 1, "Marker1"), RigidBodyMarker((0.0, f32(0.2), 0.0), 2, "Marker2"))
    rb = RigidBodyDescription("blimp", 1, -1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), markers)
    return ModelDefinitions((
        MarkerSetDescription("blimp", ("Marker1", "Marker2")),
        rb,
        SkeletonDescription("walker", 4, (RigidBodyDescription("hip", 1, -1, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0), ()),)),
        ForcePlateDescription(1, "FP-1", 0.5, f32(0.6), (0.0, 0.0, 0.0), tuple(float(i) for i in range(144)),
                              tuple(float(i) for i in range(12)), 2, 1, ("Fx", "Fy")),
        DeviceDescription(2, "NI-DAQ", "SN2", 1, 1, ("ch0",)),
        CameraDescription("Cam 1", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),
        AssetDescription("prop", 0, 11, (rb,), (AssetMarkerDescription("m1", 1, (0.0, 0.0, 0.0), f32(0.014), 0),)),
    ))


def for_version(frame: FrameOfData, v: Version) -> FrameOfData:
    """What a decoder of version v gets back from `frame`: fields the version lacks are not sent."""
    from dataclasses import replace

    if v >= (4, 1):
        return frame
    return replace(frame, assets=(), precision_seconds=0, precision_fraction=0)


def modeldef_for_version(defs: ModelDefinitions, v: Version) -> ModelDefinitions:
    from dataclasses import replace

    def rb(d: RigidBodyDescription) -> RigidBodyDescription:
        markers = tuple(replace(m, name=m.name if v >= (4, 0) else None) for m in d.markers)
        return replace(d, orientation=d.orientation if v >= (4, 2) else None, markers=markers)

    out = []
    for d in defs.descriptions:
        if isinstance(d, RigidBodyDescription):
            out.append(rb(d))
        elif isinstance(d, (SkeletonDescription, AssetDescription)):
            out.append(replace(d, rigid_bodies=tuple(rb(b) for b in d.rigid_bodies)))
        else:
            out.append(d)
    return ModelDefinitions(tuple(out))


# ------------------------------------------------------------------------------------------ real packets
@pytest.mark.parametrize("path", sorted(FIXTURES.glob("*.bin")), ids=lambda p: p.name)
def test_every_real_packet_decodes_fully_and_reencodes_byte_for_byte(path):
    data = path.read_bytes()
    message = decode(data, V30)  # decode() itself refuses leftover bytes
    expected = data
    if isinstance(message, ServerInfo):  # real Motive leaves garbage after the NUL of the name field
        expected = data[:4] + b"Motive" + bytes(250) + data[260:]
        assert data[4 + 7:4 + 256] != bytes(249), "the fixture should have the garbage this test is about"
    assert encode(message, V30) == expected


def test_real_frame_values():
    frame = decode((FIXTURES / "mocapframe_packet_v3.bin").read_bytes(), V30)
    assert frame.frame_number == 162734
    assert frame.timestamp * 120 == pytest.approx(162734, abs=1e-6)
    (rb,) = frame.rigid_bodies
    assert rb.id == 2 and rb.tracking_valid and rb.params == 1
    assert rb.position == pytest.approx((0.17445, 1.44713, -0.73430), abs=1e-5)
    assert rb.orientation == pytest.approx((-0.05459, 0.50995, 0.04370, -0.85736), abs=1e-5)
    assert rb.mean_error == pytest.approx(5.152e-4, rel=1e-3)
    assert (frame.mid_exposure, frame.data_received, frame.transmit) == (1416497730518, 1416497745808, 1416497748722)
    assert 5.0e-3 < (frame.transmit - frame.mid_exposure) / 3312787 < 6.0e-3
    assert len(frame.other_markers) == 5 and len(frame.labeled_markers) == 6
    assert frame.labeled_markers[0].model_id == 2 and frame.labeled_markers[0].marker_id == 1
    assert frame.labeled_markers[0].params == 10


def test_real_occluded_frame_and_model_definitions():
    frame = decode((FIXTURES / "mocapframe_packet_occluded_v3.bin").read_bytes(), V30)
    assert [ms.name for ms in frame.marker_sets] == ["FakeTree", "all"]
    assert frame.rigid_bodies[0].id == 7
    assert [m.params for m in frame.labeled_markers].count(11) == 1  # occluded + PC-solved + has-model
    defs = decode((FIXTURES / "modeldef_packet_v3.bin").read_bytes(), V30)
    rb = defs.find_rigid_body("RaceQuad")
    assert rb is not None and rb.id == 2 and rb.parent_id == -1 and len(rb.markers) == 5
    assert defs.find_rigid_body(2) is rb and defs.find_rigid_body("2") is rb and defs.find_rigid_body("nope") is None
    assert [d.name for d in defs.descriptions if isinstance(d, MarkerSetDescription)] == ["RaceQuad", "all"]


def test_real_control_packets():
    info = decode((FIXTURES / "serverinfo_packet_v3.bin").read_bytes())
    assert (info.name, info.app_version, info.version, info.hpc_frequency) == ("Motive", (2, 1, 0, 0), (3, 0, 0, 0), 3312787)
    assert (info.data_port, info.is_multicast, info.multicast_group) == (1511, True, "239.255.42.99")
    echo = decode((FIXTURES / "echoresponse_packet_v3.bin").read_bytes())
    assert (echo.request_stamp, echo.server_ticks) == (278554190, 1416498545924)
    assert decode((FIXTURES / "echorequest_packet_v3.bin").read_bytes()).stamp == 278554190
    connect = decode((FIXTURES / "connect_packet_v3.bin").read_bytes())
    assert isinstance(connect, Connect) and connect.name == "NatNetLib" and connect.natnet_version == (3, 0, 0, 0)
    assert isinstance(decode((FIXTURES / "discovery_packet_v3.bin").read_bytes()), Discovery)


# ------------------------------------------------------------------------------------------ synthetic 4.x
def test_synthetic_41_frame_from_the_reference():
    frame = decode(SYNTHETIC_41, V41)
    assert len(SYNTHETIC_41) == 164
    assert frame.frame_number == 1234 and frame.timestamp == 10.25
    (rb,) = frame.rigid_bodies
    assert rb.position == pytest.approx((0.1, 1.2, -0.3)) and rb.orientation == (0.0, 0.0, 0.0, 1.0)
    assert rb.tracking_valid
    assert (frame.mid_exposure, frame.data_received, frame.transmit) == (1000, 2000, 3000)
    assert encode(frame, V41) == SYNTHETIC_41 and encode(frame, V42) == SYNTHETIC_41
    with pytest.raises(NatNetError):
        decode(SYNTHETIC_41, V40)  # the 3.x/4.0 layout must not accept a 4.1 frame


@pytest.mark.parametrize("version", SUPPORTED_VERSIONS, ids=str)
def test_one_rigid_body_frame_sizes(version):
    frame = FrameOfData(1, rigid_bodies=(RigidBodyData(1),))
    assert len(encode(frame, version)) == (164 if version >= (4, 1) else 120)


@pytest.mark.parametrize("version", SUPPORTED_VERSIONS, ids=str)
@pytest.mark.parametrize(("make", "as_in_version"), [(rich_frame, for_version), (rich_modeldef, modeldef_for_version)],
                         ids=["frame", "model definitions"])
def test_rich_messages_round_trip(make, as_in_version, version):
    """Every field of a rich frame and of rich model definitions survives encode -> decode (less what the version
    does not carry), and encodes back to the same bytes."""
    message = make()
    data = encode(message, version)
    assert decode(data, version) == as_in_version(message, version)
    assert encode(decode(data, version), version) == data


def test_42_rigid_body_description_carries_its_orientation():
    q = (f32(0.1), f32(0.2), f32(0.3), f32(0.927))
    defs = ModelDefinitions((RigidBodyDescription("blimp", 1, -1, (0.0, 0.0, 0.0), q, ()),))
    assert decode(encode(defs, V42), V42).rigid_bodies[0].orientation == q
    assert len(encode(defs, V42)) - len(encode(defs, V41)) == 16
    assert decode(encode(defs, V41), V41).rigid_bodies[0].orientation is None


def test_41_sizes_let_unknown_descriptions_be_skipped():
    defs = ModelDefinitions((UnknownDescription(77, b"\x01\x02\x03"), RigidBodyDescription("blimp", 1)))
    back = decode(encode(defs, V41), V41)
    assert back.descriptions[0] == UnknownDescription(77, b"\x01\x02\x03")
    assert back.find_rigid_body("blimp").id == 1
    raw = struct.pack("<ii", 1, 77) + b"\x01\x02\x03"
    with pytest.raises(NatNetError, match="unknown description type 77"):
        decode(struct.pack("<HH", 5, len(raw)) + raw, V31)


finite = st.floats(width=32, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
vec4 = st.tuples(finite, finite, finite, finite)
i32 = st.integers(-2**31, 2**31 - 1)
u16 = st.integers(0, 0xFFFF)
rigid_bodies = st.builds(RigidBodyData, i32, vec3, vec4, finite, u16)
markers = st.builds(LabeledMarker, i32, vec3, finite, u16, finite)
names = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=12)
frames = st.builds(
    FrameOfData, i32,
    marker_sets=st.lists(st.builds(MarkerSetData, names, st.lists(vec3, max_size=3).map(tuple)), max_size=2).map(tuple),
    other_markers=st.lists(vec3, max_size=3).map(tuple),
    rigid_bodies=st.lists(rigid_bodies, max_size=4).map(tuple),
    skeletons=st.lists(st.builds(SkeletonData, i32, st.lists(rigid_bodies, max_size=2).map(tuple)), max_size=2).map(tuple),
    assets=st.lists(st.builds(AssetData, i32, st.lists(rigid_bodies, max_size=2).map(tuple),
                              st.lists(markers, max_size=2).map(tuple)), max_size=2).map(tuple),
    labeled_markers=st.lists(markers, max_size=4).map(tuple),
    force_plates=st.lists(st.builds(AnalogData, i32, st.lists(st.lists(finite, max_size=3).map(tuple), max_size=2)
                                    .map(tuple)), max_size=2).map(tuple),
    timestamp=st.floats(allow_nan=False), mid_exposure=st.integers(0, 2**64 - 1),
    data_received=st.integers(0, 2**64 - 1), transmit=st.integers(0, 2**64 - 1),
    precision_seconds=st.integers(0, 2**32 - 1), precision_fraction=st.integers(0, 2**32 - 1), params=u16,
)


@settings(max_examples=150, deadline=None)
@given(frame=frames, version=st.sampled_from(SUPPORTED_VERSIONS))
def test_any_frame_round_trips_in_any_version(frame, version):
    data = encode(frame, version)
    assert decode(data, version) == for_version(frame, version)


# ------------------------------------------------------------------------------------------ control messages
CONTROL_MESSAGES = [
    Connect("Ping", short_form=True),  # 3.x Python SDK and PyPI natnet: 9 bytes
    Connect("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0)),  # NatNetLib 3.0: 268 bytes
    Connect("", (0, 0, 0, 0), (0, 0, 0, 0), ConnectionOptions(False, (4, 1, 0, 0), bytes(4))),  # PacketClient 4.1: 277
    Connect("Ping", options=ConnectionOptions(False, (4, 2, 0, 0), bytes(2))),  # official Python 4.x: 275
    Discovery("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0)),
    ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), 10_000_000, 1511, False, "239.255.42.99"),
    Request("FrameRate"), Request("Bitstream,4.1"),
    Response.of_float(120.0), Response.of_int(-1), Response.of_text("Bitstream,4.1.0"), Response.of_text(""),
    RequestModelDef(), RequestModelDef(trailing_nul=True), RequestFrameOfData(), Disconnect(), KeepAlive(),
    KeepAlive(trailing_nul=True), DisconnectByTimeout(), MessageString("hello"), EchoRequest(2**64 - 1),
    EchoResponse(278554190, 1416498545924), UnrecognizedRequest(b""), UnrecognizedRequest(b"NatNetLib\0junk"),
]


@pytest.mark.parametrize("message", CONTROL_MESSAGES, ids=lambda m: type(m).__name__)
def test_control_messages_round_trip(message):
    data = encode(message)
    assert decode(data) == message
    assert encode(decode(data)) == data


def test_connect_lengths_real_clients_send():
    assert len(encode(Connect("Ping", short_form=True))) == 9
    assert len(encode(Connect("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0)))) == 268
    assert len(encode(Connect(options=ConnectionOptions(False, (4, 1, 0, 0))))) == 4 + 273
    assert len(encode(Connect("Ping", options=ConnectionOptions(False, (4, 2, 0, 0), bytes(2))))) == 275
    assert decode(encode(Connect(options=ConnectionOptions(False, (4, 1, 0, 0))))).requested_version == (4, 1)
    assert decode(encode(Connect(options=ConnectionOptions()))).requested_version is None


def test_response_reads_floats_as_floats():
    # The capture's answer to "FrameRate": the official Python reads it as the int 1123024896.
    response = decode(bytes.fromhex("0300040000 00f042".replace(" ", "")))
    assert response.is_value and response.as_float == 120.0
    assert decode(encode(Response.of_text("Bitstream,4.1.0"))).text == "Bitstream,4.1.0"


def test_unrecognized_request_is_decimal_100():
    assert MessageId.UNRECOGNIZED_REQUEST == 100
    assert isinstance(decode(b"\x64\x00\x00\x00"), UnrecognizedRequest)
    with pytest.raises(NatNetError, match="unknown message id 256"):
        decode(b"\x00\x01\x00\x00")


def test_server_info_of_a_natnet_2_server_is_refused_clearly():
    with pytest.raises(NatNetError, match=r"2.x"):
        decode(struct.pack("<HH", 1, 264) + bytes(264))


# ------------------------------------------------------------------------------------------ strictness
def _with_payload(data: bytes, payload: bytes) -> bytes:
    return data[:2] + struct.pack("<H", len(payload)) + payload


def test_a_byte_left_over_is_an_error():
    real = (FIXTURES / "mocapframe_packet_v3.bin").read_bytes()
    with pytest.raises(NatNetError, match="left over") as info:
        decode(_with_payload(real, real[4:] + b"\0"), V30)
    assert info.value.message_id == 7 and info.value.offset == len(real)
    with pytest.raises(NatNetError, match="left over"):
        decode(_with_payload(b"\x0c\x00", bytes(9)))


def test_truncation_anywhere_is_an_error():
    for data, version in ((SYNTHETIC_41, V41), (encode(rich_frame(), V42), V42), (encode(rich_modeldef(), V41), V41),
                          ((FIXTURES / "modeldef_packet_v3.bin").read_bytes(), V30)):
        for cut in range(len(data)):
            with pytest.raises(NatNetError):
                decode(_with_payload(data, data[4:cut]) if cut >= 4 else data[:cut], version)


def test_datagram_must_match_its_declared_length():
    with pytest.raises(NatNetError, match="declares 0 payload bytes") as info:
        decode(b"\x04\x00\x00\x00\x00")  # the official Python SDK's stray NUL
    assert info.value.offset == 2
    with pytest.raises(NatNetError, match="shorter than the 4-byte header"):
        decode(b"\x07\x00")


def test_a_wrong_41_section_byte_count_says_which_section_and_where():
    bad = bytearray(SYNTHETIC_41)
    bad[28:32] = struct.pack("<i", 37)  # rigid bodies: 1 item of 38 bytes cannot fit 37
    with pytest.raises(NatNetError, match="rigid bodies") as info:
        decode(bytes(bad), V41)
    assert info.value.offset == 24 and info.value.version == (4, 1)
    data = bytearray(encode(rich_frame(), V41))
    _n_sets, size = struct.unpack_from("<ii", data, 8)
    data[12:16] = struct.pack("<i", size + 12)  # marker sets claim 12 more bytes than their items use
    with pytest.raises(NatNetError, match="marker sets"):
        decode(bytes(data), V41)


def test_a_wrong_41_description_size_is_an_error():
    data = bytearray(encode(rich_modeldef(), V41))
    size = struct.unpack_from("<i", data, 12)[0]
    data[12:16] = struct.pack("<i", size - 1)
    with pytest.raises(NatNetError, match="description"):
        decode(bytes(data), V41)


def test_nonzero_end_of_data_tag_and_missing_or_unsupported_versions():
    data = bytearray(encode(FrameOfData(1, rigid_bodies=(RigidBodyData(1),)), V30))
    data[-4:] = b"\x01\0\0\0"
    with pytest.raises(NatNetError, match="end-of-data"):
        decode(bytes(data), V30)
    with pytest.raises(NatNetError, match="version is needed"):
        decode(SYNTHETIC_41)
    for v in ((2, 9), (5, 0), (4, 4)):
        with pytest.raises(NatNetError, match="not supported"):
            decode(SYNTHETIC_41, v)


def test_negative_or_impossible_counts_are_errors_not_allocations():
    data = bytearray(encode(FrameOfData(1), V30))
    data[12:16] = struct.pack("<i", 2**31 - 1)  # other markers
    with pytest.raises(NatNetError, match="other markers"):
        decode(bytes(data), V30)
    data[12:16] = struct.pack("<i", -1)
    with pytest.raises(NatNetError, match="other markers"):
        decode(bytes(data), V30)


def test_encoding_refuses_what_the_wire_cannot_carry():
    with pytest.raises(NatNetError):
        encode(Request("a\0b"))
    with pytest.raises(NatNetError):
        encode(FrameOfData(2**31))
    with pytest.raises(NatNetError):
        encode(ServerInfo(name="x" * 256))
    with pytest.raises(NatNetError):
        encode(FrameOfData(1, other_markers=((0.0, 0.0, 0.0),) * 6000), V30)  # > 65503 bytes


# ------------------------------------------------------------------------------------------ section 9 bugs
def test_no_bogus_rigid_body_padding_in_30():
    # SDK 3.0.0/3.0.1 Python skipped 4 "padding" bytes before the mean error; the real capture has none.
    (rb,) = decode((FIXTURES / "mocapframe_packet_v3.bin").read_bytes(), V30).rigid_bodies
    assert rb.mean_error == pytest.approx(5.152e-4, rel=1e-3) and rb.params == 1


def test_40_frames_have_no_precision_timestamp():
    # SDK 4.0/4.1 Python read the 4.1 precision timestamp in 4.0 streams too.
    frame = FrameOfData(5, rigid_bodies=(RigidBodyData(1),), params=0x05)
    data = encode(frame, V40)
    assert len(data) == 120 and decode(data, V40).params == 0x05


def test_41_params_are_read_after_the_precision_timestamp():
    # SDK 4.3 Python never reads the precision timestamp, so it takes params from PrecisionTimestampSecs.
    frame = FrameOfData(5, rigid_bodies=(RigidBodyData(1),), precision_seconds=0xABCD, precision_fraction=99, params=0x03)
    back = decode(encode(frame, V41), V41)
    assert (back.params, back.precision_seconds, back.precision_fraction) == (0x03, 0xABCD, 99)
    assert struct.unpack("<H", encode(frame, V41)[-6:-4])[0] == 0x03  # PacketClient's "last 6 bytes" trick agrees
