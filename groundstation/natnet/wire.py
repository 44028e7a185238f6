"""NatNet wire primitives: the typed error, versions, message ids and a bounds-checked little-endian reader.

Everything on the wire is little-endian and packed (reference natnet.md section 0). Every read goes through
`Reader`, which checks the remaining bytes first, so a short or corrupt packet raises `NatNetError` (naming
what was being read and the byte offset from the start of the packet) instead of `struct.error`, `IndexError`
or `UnicodeDecodeError`. Counts are checked against the bytes left before any loop runs, so a random count
can neither allocate gigabytes nor spin for long: decoding time is bounded by the packet length.
"""

from __future__ import annotations

import struct
from enum import IntEnum
from typing import NamedTuple

MAX_PAYLOAD = 65503  # MAX_PACKETSIZE in NatNetTypes.h 4.x
HEADER = struct.Struct("<HH")

# Positions and quaternions exactly as on the wire (Motive frame, wire order).
Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


class MessageId(IntEnum):
    """NatNet message ids (NatNetTypes.h); UNRECOGNIZED_REQUEST is decimal 100, as the real capture shows."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    DISCONNECTBYTIMEOUT = 11
    ECHOREQUEST = 12
    ECHORESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


def message_name(message_id: int | None) -> str:
    """'NAT_FRAMEOFDATA' for 7, 'message 42' for an id NatNet does not define."""
    if message_id is None:
        return "packet"
    try:
        return "NAT_" + MessageId(message_id).name
    except ValueError:
        return f"message {message_id}"


class NatNetError(ValueError):
    """The one error the codec raises: a packet that is not valid NatNet of the given version.

    `reason` says what was wrong, `offset` where (bytes from the start of the datagram, header included),
    `message_id` which message it was (None if even the header was unreadable).
    """

    def __init__(self, reason: str, *, offset: int | None = None, message_id: int | None = None,
                 version: Version | None = None) -> None:
        self.reason = reason
        self.offset = offset
        self.message_id = message_id
        self.version = version
        where = f" at byte {offset}" if offset is not None else ""
        ver = f" (NatNet {version})" if version is not None else ""
        super().__init__(f"{message_name(message_id)}{ver}: {reason}{where}")


class Version(NamedTuple):
    """A NatNet (or application) version; compares like a tuple, so `v >= (4, 1)` gates a layout."""

    major: int
    minor: int
    revision: int = 0
    build: int = 0

    @classmethod
    def parse(cls, text: str) -> Version:
        """'4.1' or '4.1.0.0' -> Version(4, 1, 0, 0)."""
        parts = str(text).strip().split(".")
        try:
            numbers = [int(p) for p in parts]
        except ValueError:
            raise ValueError(f"not a version: {text!r}") from None
        if not 2 <= len(numbers) <= 4 or any(not 0 <= n <= 255 for n in numbers):
            raise ValueError(f"not a version: {text!r}")
        return cls(*numbers)

    def __eq__(self, other) -> bool:  # Version(4, 1, 0, 0) == (4, 1): missing components count as 0
        if isinstance(other, tuple):
            a, b = tuple(self), tuple(other)
            n = max(len(a), len(b))
            return a + (0,) * (n - len(a)) == b + (0,) * (n - len(b))
        return NotImplemented

    def __ne__(self, other) -> bool:
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    def __hash__(self) -> int:
        t = tuple(self)
        while len(t) > 2 and t[-1] == 0:
            t = t[:-1]
        return hash(t)

    def __str__(self) -> str:
        if self.revision or self.build:
            return f"{self.major}.{self.minor}.{self.revision}.{self.build}"
        return f"{self.major}.{self.minor}"


SUPPORTED_VERSIONS = (Version(3, 0), Version(3, 1), Version(4, 0), Version(4, 1), Version(4, 2))


class Layout(NamedTuple):
    """What a bitstream version carries (reference section 8); one cached instance per version."""

    version: Version
    sized: bool  # 4.1+: int32 nBytes after every frame section count and every description type
    precision_timestamp: bool  # 4.1+: two uint32 after the HPC stamps
    marker_names: bool  # 4.0+: rigid-body descriptions carry marker names
    rigid_body_orientation: bool  # 4.2+: rigid-body descriptions carry a quaternion


_LAYOUTS: dict[tuple[int, int], Layout] = {}
# The last version looked up (by identity) and its layout. One pair in a one-item list, replaced whole: a reader on
# another thread sees either the old pair or the new one, never a version with another version's layout.
_last: list[tuple[object, Layout | None]] = [(object(), None)]


def layout_for(version: Version | tuple[int, ...] | None, message_id: int | None = None) -> Layout:
    """The layout of a supported version (3.0 to 4.3; 4.3 streams the 4.2 layout), else NatNetError."""
    last_version, last_layout = _last[0]
    if version is last_version and last_layout is not None:  # fast path: the client passes the same Version every frame
        return last_layout
    if version is None:
        raise NatNetError("the NatNet version is needed to decode this message (from NAT_SERVERINFO or configured)",
                          message_id=message_id)
    key = (int(version[0]), int(version[1]))
    found = _LAYOUTS.get(key)
    if found is not None:
        _last[0] = (version, found)
        return found
    if not ((3, 0) <= key <= (3, 1) or (4, 0) <= key <= (4, 3)):
        raise NatNetError(f"NatNet {key[0]}.{key[1]} is not supported (3.0, 3.1, 4.0 to 4.3)", message_id=message_id)
    v = Version(*key)
    found = Layout(v, sized=key >= (4, 1), precision_timestamp=key >= (4, 1), marker_names=key >= (4, 0),
                   rigid_body_orientation=key >= (4, 2))
    _LAYOUTS[key] = found
    _last[0] = (version, found)
    return found


# Precompiled formats: struct.Struct.unpack_from is the fastest way to read packed fields in CPython.
I32 = struct.Struct("<i")
U32 = struct.Struct("<I")
I16 = struct.Struct("<h")
U16 = struct.Struct("<H")
U64 = struct.Struct("<Q")
F32 = struct.Struct("<f")
VEC3 = struct.Struct("<3f")
VEC4 = struct.Struct("<4f")
COUNT_SIZE = struct.Struct("<ii")
VERSION4 = struct.Struct("<4B")


class Reader:
    """A cursor over one packet's payload that refuses to read past its end."""

    __slots__ = ("data", "end", "message_id", "pos", "scope", "version")

    def __init__(self, data: bytes, pos: int, end: int, message_id: int | None = None,
                 version: Version | None = None) -> None:
        self.data = data
        self.pos = pos
        self.end = end
        self.message_id = message_id
        self.version = version
        self.scope = "packet"  # what `end` is the end of, for error messages

    def error(self, reason: str, offset: int | None = None) -> NatNetError:
        """A NatNetError about this packet at `offset` (default: the cursor)."""
        return NatNetError(reason, offset=self.pos if offset is None else offset, message_id=self.message_id,
                           version=self.version)

    def unpack(self, fmt: struct.Struct, what: str) -> tuple:
        """Read one packed record."""
        pos = self.pos
        if pos + fmt.size > self.end:
            raise self.error(f"{what}: need {fmt.size} bytes, {self.end - pos} left in the {self.scope}")
        self.pos = pos + fmt.size
        return fmt.unpack_from(self.data, pos)

    def int32(self, what: str) -> int:
        return self.unpack(I32, what)[0]

    def count(self, what: str, min_item_size: int) -> int:
        """An int32 item count that must be >= 0 and fit the bytes left at `min_item_size` bytes per item."""
        start = self.pos
        n = self.unpack(I32, what)[0]
        if n < 0 or n * min_item_size > self.end - self.pos:
            raise self.error(f"{what}: {n} items cannot fit in the {self.end - self.pos} bytes left in the {self.scope}",
                             start)
        return n

    def section(self, what: str, min_item_size: int, sized: bool) -> tuple[int, int]:
        """A frame-section count and, in 4.1+, its int32 byte size: (count, end offset of the items or -1).

        Written out by hand (one unpack, no nested calls): it runs eight times per frame on the hot path.
        """
        pos, end = self.pos, self.end
        if sized:
            if pos + 8 > end:
                raise self.error(f"{what} count and byte count: need 8 bytes, {end - pos} left")
            n, size = COUNT_SIZE.unpack_from(self.data, pos)
            pos += 8
            if n < 0 or size < n * min_item_size or size > end - pos:
                raise self.error(f"{what}: count {n} with byte count {size} is impossible with {end - pos} bytes left",
                                 pos - 8)
            self.pos = pos
            return n, pos + size
        if pos + 4 > end:
            raise self.error(f"{what} count: need 4 bytes, {end - pos} left")
        (n,) = I32.unpack_from(self.data, pos)
        pos += 4
        if n < 0 or n * min_item_size > end - pos:
            raise self.error(f"{what}: {n} items cannot fit in the {end - pos} bytes left", pos - 4)
        self.pos = pos
        return n, -1

    def enter_section(self, section_end: int, what: str = "section") -> int:
        """Limit reads to a 4.1+ section's declared bytes; returns the outer end to restore with leave_section."""
        outer = self.end
        if section_end >= 0:
            self.end = section_end
            self.scope = f"{what} (declared byte count)"
        return outer

    def leave_section(self, what: str, outer_end: int, section_end: int) -> None:
        """In 4.1+ (section_end >= 0), the items must have used exactly the section's declared byte count."""
        if section_end >= 0:
            if self.pos != section_end:
                raise self.error(f"{what}: the declared byte count leaves {section_end - self.pos} bytes unread")
            self.end = outer_end
            self.scope = "packet"

    def cstring(self, what: str) -> str:
        """A NUL-terminated UTF-8 string (undecodable bytes kept as surrogates, so encode() restores them)."""
        pos = self.pos
        nul = self.data.find(b"\0", pos, self.end)
        if nul < 0:
            raise self.error(f"{what}: no NUL terminator before the end of the {self.scope}")
        self.pos = nul + 1
        return self.data[pos:nul].decode("utf-8", "surrogateescape")

    def fixed_string(self, size: int, what: str) -> str:
        """A NUL-padded fixed-size field; bytes after the first NUL are ignored (Motive leaves garbage there)."""
        pos = self.pos
        if pos + size > self.end:
            raise self.error(f"{what}: need {size} bytes, {self.end - pos} left in the {self.scope}")
        nul = self.data.find(b"\0", pos, pos + size)
        if nul < 0:
            raise self.error(f"{what}: no NUL within the {size}-byte field")
        self.pos = pos + size
        return self.data[pos:nul].decode("utf-8", "surrogateescape")

    def floats(self, n: int, what: str) -> tuple[float, ...]:
        """n float32 values."""
        pos = self.pos
        size = 4 * n
        if pos + size > self.end:
            raise self.error(f"{what}: need {size} bytes, {self.end - pos} left in the {self.scope}")
        self.pos = pos + size
        return struct.unpack_from(f"<{n}f", self.data, pos)

    def rest(self) -> bytes:
        """Every byte left, consumed."""
        out = self.data[self.pos:self.end]
        self.pos = self.end
        return out

    def expect_end(self) -> None:
        """Strictness: the payload must be used up exactly."""
        if self.pos != self.end:
            raise self.error(f"{self.end - self.pos} bytes left over after the message")


def pack_cstring(text: str) -> bytes:
    """A string as NUL-terminated UTF-8 (surrogate-escaped bytes restored); NUL inside is an error."""
    raw = text.encode("utf-8", "surrogateescape")
    if b"\0" in raw:
        raise NatNetError(f"string {text!r} contains a NUL")
    return raw + b"\0"


def pack_fixed_string(text: str, size: int) -> bytes:
    """A NUL-padded fixed-size string field (at least one NUL)."""
    raw = pack_cstring(text)
    if len(raw) > size:
        raise NatNetError(f"string {text!r} does not fit a {size}-byte field")
    return raw + bytes(size - len(raw))
