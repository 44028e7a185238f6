"""Decode and encode whole NatNet datagrams: `decode(datagram, version)` and `encode(message, version)`.

A datagram is `uint16 message id, uint16 nDataBytes, payload`. Strict rules (anything else raises
`NatNetError`, which names the message, the version, what was wrong and the byte offset):

* the datagram is exactly 4 + nDataBytes long;
* the message's decoder consumes exactly nDataBytes (and, in 4.1+, each frame section and each data
  description exactly its declared byte count);
* the message id is one NatNet defines.

`version` (from `ServerInfo.version`, or configured) is required for frames and model definitions only.
Decoding never raises anything but `NatNetError`, whatever the bytes (a fuzz test holds it to that).
"""

from __future__ import annotations

from groundstation.natnet.frame_data import FrameOfData
from groundstation.natnet.messages import CONTROL_MESSAGES, ControlMessage
from groundstation.natnet.modeldef import ModelDefinitions
from groundstation.natnet.wire import HEADER, MAX_PAYLOAD, MessageId, NatNetError, Reader, Version

Message = ControlMessage | ModelDefinitions | FrameOfData
MESSAGE_TYPES: dict[int, type[Message]] = {cls.message_id: cls for cls in (*CONTROL_MESSAGES, ModelDefinitions, FrameOfData)}


def peek_header(datagram: bytes) -> tuple[int, int]:
    """(message id, declared payload length) of a datagram, checking only that the 4 header bytes exist."""
    if len(datagram) < 4:
        raise NatNetError(f"datagram of {len(datagram)} bytes is shorter than the 4-byte header", offset=0)
    return HEADER.unpack_from(datagram, 0)


def decode(datagram: bytes, version: Version | tuple[int, ...] | None = None) -> Message:
    """Decode one datagram into its message dataclass; raises NatNetError on anything not valid NatNet."""
    message_id, size = peek_header(datagram)
    cls = MESSAGE_TYPES.get(message_id)
    if cls is None:
        raise NatNetError(f"unknown message id {message_id}", offset=0, message_id=message_id)
    if len(datagram) != 4 + size:
        raise NatNetError(f"datagram is {len(datagram)} bytes but the header declares {size} payload bytes "
                          f"({4 + size} in all)", offset=2, message_id=message_id)
    if version is not None and not isinstance(version, Version):
        version = Version(*version)
    reader = Reader(datagram, 4, 4 + size, message_id, version)
    try:
        message = cls.read(reader, version)
    except NatNetError:
        raise
    except Exception as exc:
        # test checks that this never happens)
        raise reader.error(f"undecodable ({type(exc).__name__}: {exc})") from None
    reader.expect_end()
    return message


def decode_frame(datagram: bytes, version: Version | tuple[int, ...] | None) -> FrameOfData:
    """Decode a datagram that must be a NAT_FRAMEOFDATA (the client's hot path)."""
    message = decode(datagram, version)
    if not isinstance(message, FrameOfData):
        raise NatNetError(f"expected a frame of data, got {type(message).__name__}", offset=0,
                          message_id=message.message_id)
    return message


def encode(message: Message, version: Version | tuple[int, ...] | None = None) -> bytes:
    """The datagram of a message (header + payload) in `version`'s layout (needed for frames and model
    definitions); raises NatNetError if a field does not fit or the payload exceeds 65503 bytes."""
    if version is not None and not isinstance(version, Version):
        version = Version(*version)
    payload = message.payload(version)
    if len(payload) > MAX_PAYLOAD:
        raise NatNetError(f"payload of {len(payload)} bytes exceeds NatNet's {MAX_PAYLOAD}",
                          message_id=message.message_id)
    return HEADER.pack(message.message_id, len(payload)) + payload


__all__ = ["MESSAGE_TYPES", "Message", "MessageId", "NatNetError", "decode", "decode_frame", "encode", "peek_header"]
