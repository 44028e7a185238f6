"""A small protobuf decoder for the tests: reads a FileDescriptorSet (what an MCAP schema or a Foxglove WebSocket
channel carries for a protobuf channel) and decodes messages with it into dicts, so that a test checks that the
schema really describes the bytes (no protobuf package needed). Only what Foxglove's schemas use: scalars, strings,
bytes, enums, nested and repeated messages, packed repeated numbers; google.protobuf.Timestamp as {seconds, nanos}."""

from __future__ import annotations

import struct
from typing import Any

# FieldDescriptorProto.Type
DOUBLE, FLOAT, INT64, UINT64, INT32, FIXED64, FIXED32, BOOL, STRING, GROUP, MESSAGE, BYTES, UINT32, ENUM = range(1, 15)
SFIXED32, SFIXED64, SINT32, SINT64 = 15, 16, 17, 18
LABEL_REPEATED = 3


def _varint(data: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def fields(data: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, raw value) in order."""
    out, i = [], 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
        elif wire == 1:
            value, i = data[i:i + 8], i + 8
        elif wire == 2:
            n, i = _varint(data, i)
            value, i = data[i:i + n], i + n
        elif wire == 5:
            value, i = data[i:i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out.append((number, wire, value))
    return out


class Schema:
    """The message types of a FileDescriptorSet, by full name ("foxglove.FrameTransform")."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.messages: dict[str, dict[int, tuple[str, int, str, bool]]] = {}  # name -> number -> (field, type, type_name, repeated)
        for number, _, file_bytes in fields(descriptor_set):
            if number != 1:
                continue
            package = ""
            for n, _, v in fields(file_bytes):
                if n == 2:
                    package = v.decode()
            for n, _, v in fields(file_bytes):
                if n == 4:
                    self._message(package, v)

    def _message(self, prefix: str, data: bytes) -> None:
        name, table, nested = "", {}, []
        for n, _, v in fields(data):
            if n == 1:
                name = v.decode()
            elif n == 2:
                f = {k: val for k, _, val in fields(v)}
                field_type, type_name = f.get(5, 0), f.get(6, b"").decode().lstrip(".")
                table[f[3]] = (f[1].decode(), field_type, type_name, f.get(4) == LABEL_REPEATED)
            elif n == 3:
                nested.append(v)
        full = f"{prefix}.{name}" if prefix else name
        self.messages[full] = table
        for v in nested:
            self._message(full, v)

    def decode(self, type_name: str, data: bytes) -> dict[str, Any]:
        table = self.messages[type_name]
        out: dict[str, Any] = {}
        for number, wire, raw in fields(data):
            if number not in table:
                continue
            name, ftype, tname, repeated = table[number]
            if wire == 2 and ftype not in (STRING, BYTES, MESSAGE):  # packed
                values, i = [], 0
                while i < len(raw):
                    if ftype in (DOUBLE, FIXED64, SFIXED64):
                        values.append(self._scalar(ftype, 1, raw[i:i + 8]))
                        i += 8
                    elif ftype in (FLOAT, FIXED32, SFIXED32):
                        values.append(self._scalar(ftype, 5, raw[i:i + 4]))
                        i += 4
                    else:
                        v, i = _varint(raw, i)
                        values.append(v)
                out.setdefault(name, []).extend(values)
                continue
            if ftype == MESSAGE:
                value: Any = self.decode(tname, raw)
            elif ftype == STRING:
                value = raw.decode()
            elif ftype == BYTES:
                value = bytes(raw)
            else:
                value = self._scalar(ftype, wire, raw)
            if repeated:
                out.setdefault(name, []).append(value)
            else:
                out[name] = value
        return out

    @staticmethod
    def _scalar(ftype: int, wire: int, raw: Any) -> Any:
        if ftype == DOUBLE:
            return struct.unpack("<d", raw)[0]
        if ftype == FLOAT:
            return struct.unpack("<f", raw)[0]
        if ftype == BOOL:
            return bool(raw)
        if ftype in (FIXED32, FIXED64):
            return int.from_bytes(raw, "little")
        if ftype in (SFIXED32, SFIXED64):
            return int.from_bytes(raw, "little", signed=True)
        if ftype in (SINT32, SINT64):
            return (raw >> 1) ^ -(raw & 1)
        return raw  # int32, int64, uint32, uint64, enum (as varints)
