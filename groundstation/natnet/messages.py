"""NatNet control messages (everything except frames and model definitions), byte for byte as in reference
natnet.md sections 3 to 5.

Each class has `message_id`, `payload(version) -> bytes` and `read(reader, version)`; `codec.decode` and
`codec.encode` dispatch on the id and add the 4-byte header. Versions are the wire order (x.y.z.w) as
4-tuples of small ints.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass
from typing import ClassVar, get_args

from groundstation.natnet.wire import (
    U64,
    VERSION4,
    MessageId,
    NatNetError,
    Reader,
    Version,
    pack_cstring,
    pack_fixed_string,
)

NAME_FIELD = 256  # sSender.szName
SENDER_SIZE = 264  # sSender: name + uint8 Version[4] + uint8 NatNetVersion[4]
OPTIONS_SIZE = 5  # sConnectionOptions: bool subscribedDataOnly + uint8 BitstreamVersion[4]
SERVERINFO_SIZE = 279  # sSender_Server in 3.0 to 4.3
Version4 = tuple[int, int, int, int]
_SERVERINFO_TAIL = struct.Struct("<QHB4s")
_OPTIONS = struct.Struct("<B4B")


def _version4(v: Version4 | Version | tuple[int, ...]) -> bytes:
    t = (*(int(x) for x in v), 0, 0, 0, 0)
    try:
        return VERSION4.pack(*t[:4])
    except struct.error:
        raise NatNetError(f"version {tuple(v)} is not four bytes") from None


@dataclass(frozen=True, slots=True)
class ConnectionOptions:
    """sConnectionOptions of 4.x connects, plus whatever the sender appended after it.

    PacketClient 4.1 sends 4 unused bytes after the options, the official Python 4.x two zero bytes;
    `trailer` keeps them so a decoded connect re-encodes exactly.
    """

    subscribed_data_only: bool = False
    bitstream_version: Version4 = (0, 0, 0, 0)  # 0.0.0.0 asks for the server's current version
    trailer: bytes = bytes(4)


@dataclass(frozen=True, slots=True)
class _SenderMessage:
    """The sSender payload of NAT_CONNECT and NAT_DISCOVERY, in the forms real clients send.

    * `short_form=True`: just a NUL-terminated string (the 3.x Python SDK and PyPI `natnet` send "Ping").
    * otherwise the 264-byte sSender, followed in 4.x by `options` (connection options).
    """

    message_id: ClassVar[int]
    name: str = "NatNetLib"
    app_version: Version4 = (0, 0, 0, 0)
    natnet_version: Version4 = (0, 0, 0, 0)
    options: ConnectionOptions | None = None
    short_form: bool = False

    def payload(self, version: Version | None = None) -> bytes:
        if self.short_form:
            return pack_cstring(self.name)
        out = pack_fixed_string(self.name, NAME_FIELD) + _version4(self.app_version) + _version4(self.natnet_version)
        if self.options is not None:
            out += bytes([1 if self.options.subscribed_data_only else 0]) + _version4(self.options.bitstream_version)
            out += self.options.trailer
        return out

    @classmethod
    def read(cls, r: Reader, version: Version | None = None):
        size = r.end - r.pos
        if size < SENDER_SIZE:
            name = r.cstring("short-form sender name")
            r.expect_end()
            return cls(name=name, short_form=True)
        name = r.fixed_string(NAME_FIELD, "sender name")
        app = r.unpack(VERSION4, "sender application version")
        nat = r.unpack(VERSION4, "sender NatNet version")
        options = None
        if r.pos < r.end:
            flag, *bitstream = r.unpack(_OPTIONS, "connection options")
            if flag > 1:
                raise r.error(f"connection options: subscribedDataOnly is {flag}, not a bool", r.pos - OPTIONS_SIZE)
            options = ConnectionOptions(bool(flag), tuple(bitstream), r.rest())
        return cls(name, tuple(app), tuple(nat), options)

    @property
    def requested_version(self) -> Version | None:
        """The bitstream version a 4.x client asked for, or None for 'current' (0.0.0.0) or no options."""
        if self.options is None or not any(self.options.bitstream_version):
            return None
        return Version(*self.options.bitstream_version)


@dataclass(frozen=True, slots=True)
class Connect(_SenderMessage):
    """NAT_CONNECT: a client asks for the server info (and, in unicast, to be sent frames)."""

    message_id: ClassVar[int] = MessageId.CONNECT


@dataclass(frozen=True, slots=True)
class Discovery(_SenderMessage):
    """NAT_DISCOVERY: the same payload as connect, broadcast to port 1510."""

    message_id: ClassVar[int] = MessageId.DISCOVERY


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """NAT_SERVERINFO (sSender_Server, 279 bytes). The name field's bytes after the NUL are not kept."""

    message_id: ClassVar[int] = MessageId.SERVERINFO
    name: str = "Motive"
    app_version: Version4 = (3, 1, 0, 0)
    natnet_version: Version4 = (4, 1, 0, 0)
    hpc_frequency: int = 10_000_000
    data_port: int = 1511
    is_multicast: bool = True
    multicast_group: str = "239.255.42.99"

    @property
    def version(self) -> Version:
        """The bitstream version the server streams."""
        return Version(*self.natnet_version)

    def payload(self, version: Version | None = None) -> bytes:
        try:
            group = socket.inet_aton(self.multicast_group)
            tail = _SERVERINFO_TAIL.pack(self.hpc_frequency, self.data_port, 1 if self.is_multicast else 0, group)
        except (OSError, struct.error) as exc:
            raise NatNetError(f"server info field out of range: {exc}") from None
        return pack_fixed_string(self.name, NAME_FIELD) + _version4(self.app_version) + _version4(self.natnet_version) + tail

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> ServerInfo:
        size = r.end - r.pos
        if size == SENDER_SIZE:
            raise r.error("a 264-byte server info is a NatNet 2.x server, which is not supported")
        if size != SERVERINFO_SIZE:
            raise r.error(f"server info is {size} bytes, expected {SERVERINFO_SIZE}")
        name = r.fixed_string(NAME_FIELD, "server name")
        app = r.unpack(VERSION4, "application version")
        nat = r.unpack(VERSION4, "NatNet version")
        freq, port, multicast, group = r.unpack(_SERVERINFO_TAIL, "connection info")
        if multicast > 1:
            raise r.error(f"IsMulticast is {multicast}, not a bool", r.pos - 5)
        return cls(name, tuple(app), tuple(nat), freq, port, bool(multicast), socket.inet_ntoa(group))


@dataclass(frozen=True, slots=True)
class Request:
    """NAT_REQUEST: a command string such as 'FrameRate' or 'Bitstream,4.1'."""

    message_id: ClassVar[int] = MessageId.REQUEST
    command: str = ""

    def payload(self, version: Version | None = None) -> bytes:
        return pack_cstring(self.command)

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> Request:
        command = r.cstring("command")
        r.expect_end()
        return cls(command)


@dataclass(frozen=True, slots=True)
class Response:
    """NAT_RESPONSE: 4 bytes (an int32 or a float32, depending on the command) or a NUL-terminated string.

    The wire cannot tell int from float, so the raw bytes are kept; use `as_int`, `as_float` or `text`.
    """

    message_id: ClassVar[int] = MessageId.RESPONSE
    data: bytes = bytes(4)

    @classmethod
    def of_float(cls, value: float) -> Response:
        return cls(struct.pack("<f", value))

    @classmethod
    def of_int(cls, value: int) -> Response:
        return cls(struct.pack("<i", value))

    @classmethod
    def of_text(cls, text: str) -> Response:
        raw = pack_cstring(text)
        if len(raw) == 4:
            raise NatNetError(f"a 3-character response {text!r} would read as a 4-byte value")
        return cls(raw)

    @property
    def is_value(self) -> bool:
        return len(self.data) == 4

    @property
    def as_int(self) -> int:
        return struct.unpack("<i", self.data)[0]

    @property
    def as_float(self) -> float:
        return struct.unpack("<f", self.data)[0]

    @property
    def text(self) -> str:
        return self.data[:-1].decode("utf-8", "surrogateescape")

    def payload(self, version: Version | None = None) -> bytes:
        return self.data

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> Response:
        if r.end - r.pos == 4:
            return cls(r.rest())
        start = r.pos
        r.cstring("response text")
        r.expect_end()
        return cls(r.data[start:r.end])


@dataclass(frozen=True, slots=True)
class MessageString:
    """NAT_MESSAGESTRING: a NUL-terminated string from the server."""

    message_id: ClassVar[int] = MessageId.MESSAGESTRING
    text: str = ""

    def payload(self, version: Version | None = None) -> bytes:
        return pack_cstring(self.text)

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> MessageString:
        text = r.cstring("message text")
        r.expect_end()
        return cls(text)


@dataclass(frozen=True, slots=True)
class _Empty:
    """A message without payload. `trailing_nul` keeps the one NUL byte some clients send (natnet-go, PyPI natnet)."""

    message_id: ClassVar[int]
    trailing_nul: bool = False

    def payload(self, version: Version | None = None) -> bytes:
        return b"\0" if self.trailing_nul else b""

    @classmethod
    def read(cls, r: Reader, version: Version | None = None):
        size = r.end - r.pos
        if size == 0:
            return cls()
        if size == 1 and r.data[r.pos] == 0:
            r.pos += 1
            return cls(trailing_nul=True)
        raise r.error(f"expected an empty payload (or one NUL), got {size} bytes")


@dataclass(frozen=True, slots=True)
class RequestModelDef(_Empty):
    """NAT_REQUEST_MODELDEF."""

    message_id: ClassVar[int] = MessageId.REQUEST_MODELDEF


@dataclass(frozen=True, slots=True)
class RequestFrameOfData(_Empty):
    """NAT_REQUEST_FRAMEOFDATA: the server answers with its latest frame."""

    message_id: ClassVar[int] = MessageId.REQUEST_FRAMEOFDATA


@dataclass(frozen=True, slots=True)
class Disconnect(_Empty):
    """NAT_DISCONNECT: a unicast client leaves."""

    message_id: ClassVar[int] = MessageId.DISCONNECT


@dataclass(frozen=True, slots=True)
class KeepAlive(_Empty):
    """NAT_KEEPALIVE: a unicast client is still there."""

    message_id: ClassVar[int] = MessageId.KEEPALIVE


@dataclass(frozen=True, slots=True)
class DisconnectByTimeout(_Empty):
    """NAT_DISCONNECTBYTIMEOUT: the server dropped a silent unicast client."""

    message_id: ClassVar[int] = MessageId.DISCONNECTBYTIMEOUT


@dataclass(frozen=True, slots=True)
class EchoRequest:
    """NAT_ECHOREQUEST: a client stamp the server echoes unchanged (our client sends time.monotonic_ns())."""

    message_id: ClassVar[int] = MessageId.ECHOREQUEST
    stamp: int = 0

    def payload(self, version: Version | None = None) -> bytes:
        try:
            return U64.pack(self.stamp)
        except struct.error:
            raise NatNetError(f"echo stamp {self.stamp} is not a uint64") from None

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> EchoRequest:
        (stamp,) = r.unpack(U64, "echo stamp")
        r.expect_end()
        return cls(stamp)


_ECHO_RESPONSE = struct.Struct("<QQ")


@dataclass(frozen=True, slots=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the echoed request stamp and the server's HPC ticks when it received the request."""

    message_id: ClassVar[int] = MessageId.ECHORESPONSE
    request_stamp: int = 0
    server_ticks: int = 0

    def payload(self, version: Version | None = None) -> bytes:
        try:
            return _ECHO_RESPONSE.pack(self.request_stamp, self.server_ticks)
        except struct.error:
            raise NatNetError("echo response fields are not uint64") from None

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> EchoResponse:
        stamp, ticks = r.unpack(_ECHO_RESPONSE, "echo response")
        r.expect_end()
        return cls(stamp, ticks)


@dataclass(frozen=True, slots=True)
class UnrecognizedRequest:
    """NAT_UNRECOGNIZED_REQUEST (id 100): the server did not know a command. Its payload has no defined
    meaning (Motive 2.1 sent a 264-byte sSender with garbage), so it is kept as raw bytes."""

    message_id: ClassVar[int] = MessageId.UNRECOGNIZED_REQUEST
    data: bytes = b""

    def payload(self, version: Version | None = None) -> bytes:
        return self.data

    @classmethod
    def read(cls, r: Reader, version: Version | None = None) -> UnrecognizedRequest:
        return cls(r.rest())


# Every control message, once: the codec dispatches over these (with frames and model definitions).
ControlMessage = (Connect | ServerInfo | Request | Response | RequestModelDef | RequestFrameOfData | MessageString | Disconnect
                  | KeepAlive | DisconnectByTimeout | EchoRequest | EchoResponse | Discovery | UnrecognizedRequest)
CONTROL_MESSAGES: tuple[type[ControlMessage], ...] = get_args(ControlMessage)
