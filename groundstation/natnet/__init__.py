"""NatNet 3.0 to 4.2: codec, asyncio client, echo clock sync and Motive-to-NED conversion.

What the ground station uses:

* `NatNetClient(settings: NatNetSettings, *, rigid_bodies=[name or id, ...], on_sample=None, on_frame=None)`
  with `await start()`, `await stop()`, `latest(body) -> MocapSample | None`, `bodies` (each followed body: its
  resolved `id` and `name`, `tracking_valid`), `stats`
  (`NatNetStats`), `clock` (`ClockSync`: offset, skew, rtt_min, converged), `wait_for_sample()`,
  `request(command)`; see `groundstation.natnet.client`.
* `MocapSample`: frame_number, rigid_body_id, t_exposure, t_arrival, t_transmit (local monotonic s),
  position (NED), quaternion (w, x, y, z body->NED), euler (phi, theta, psi unwrapped), tracking_valid,
  mean_error, clock_synced, timestamp.
* The codec: `decode(datagram, version) -> message`, `encode(message, version) -> bytes`, `NatNetError`
  (the only exception decoding raises), the message dataclasses and `Version`.
* `MotiveFrame(MocapFrameSettings)`: Motive Y-up <-> NED.

Modules: wire (primitives, NatNetError, Version), messages (control messages), frame_data (frames),
modeldef (data descriptions), codec (dispatch), clock, frames (NED), samples, client.
"""

from groundstation.natnet.axes import MotiveFrame
from groundstation.natnet.clock import ClockSync
from groundstation.natnet.codec import MESSAGE_TYPES, decode, decode_frame, encode, peek_header
from groundstation.natnet.frame_data import (
    AnalogData,
    AssetData,
    FrameOfData,
    LabeledMarker,
    MarkerSetData,
    RigidBodyData,
    SkeletonData,
)
from groundstation.natnet.messages import (
    Connect,
    ConnectionOptions,
    Disconnect,
    DisconnectByTimeout,
    Discovery,
    EchoRequest,
    EchoResponse,
    KeepAlive,
    MessageString,
    Request,
    RequestFrameOfData,
    RequestModelDef,
    Response,
    ServerInfo,
    UnrecognizedRequest,
)
from groundstation.natnet.modeldef import (
    AssetDescription,
    AssetMarkerDescription,
    CameraDescription,
    DeviceDescription,
    ForcePlateDescription,
    MarkerSetDescription,
    ModelDefinitions,
    RigidBodyDescription,
    RigidBodyMarker,
    SkeletonDescription,
    UnknownDescription,
)
from groundstation.natnet.samples import MocapSample, NatNetStats
from groundstation.natnet.wire import SUPPORTED_VERSIONS, MessageId, NatNetError, Version


def __getattr__(name: str):
    # The client pulls in asyncio and rotations (numpy); import it only when asked for.
    if name == "NatNetClient":
        from groundstation.natnet.client import NatNetClient

        return NatNetClient
    raise AttributeError(name)


__all__ = [
    "MESSAGE_TYPES",
    "SUPPORTED_VERSIONS",
    "AnalogData",
    "AssetData",
    "AssetDescription",
    "AssetMarkerDescription",
    "CameraDescription",
    "ClockSync",
    "Connect",
    "ConnectionOptions",
    "DeviceDescription",
    "Disconnect",
    "DisconnectByTimeout",
    "Discovery",
    "EchoRequest",
    "EchoResponse",
    "ForcePlateDescription",
    "FrameOfData",
    "KeepAlive",
    "LabeledMarker",
    "MarkerSetData",
    "MarkerSetDescription",
    "MessageId",
    "MessageString",
    "MocapSample",
    "ModelDefinitions",
    "MotiveFrame",
    "NatNetClient",
    "NatNetError",
    "NatNetStats",
    "Request",
    "RequestFrameOfData",
    "RequestModelDef",
    "Response",
    "RigidBodyData",
    "RigidBodyDescription",
    "RigidBodyMarker",
    "ServerInfo",
    "SkeletonData",
    "SkeletonDescription",
    "UnknownDescription",
    "UnrecognizedRequest",
    "Version",
    "decode",
    "decode_frame",
    "encode",
    "peek_header",
]
