"""A flight log's file side, in the writer process: pipe frames -> records -> MCAP messages (groundstation.logs.format).

The ground station's `FlightLog` (groundstation.logs.flightlog) frames each record as its length then its pickle;
the writer process (groundstation.logs.shared_writer) reads each log's pipe with `read_available`, which hands every
complete frame to that log's `McapSink`: one MCAP channel per record channel (JSON, with a JSON schema inferred from
its first record), Foxglove's well-known channels beside them (groundstation.logs.foxglove_schemas), a chunk closed
and the file flushed on every `flush()`, the summary, footer and fsync on `finish()`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import pickle
import struct
import time
from collections.abc import Mapping
from typing import Any

from groundstation.logs.format import END_CHANNEL, FORMAT_NAME, FORMAT_VERSION
from groundstation.records import LOG_RECORDS, LogRecordBase

# Written by FlightLog.close(): carries the ground station's counters into the writer's log_end record; never stored.
CLOSE_CHANNEL = "\x00close"
FRAME = struct.Struct("<I")  # each pipe frame: payload length, then the pickled record
MAX_FRAME_BYTES = 256 << 20  # a larger length can only be a corrupt stream
_log = logging.getLogger(__name__)


class McapSink:
    """Records -> MCAP messages on one channel per record channel, with a JSON schema inferred from the first."""

    def __init__(self, path: str, compression: str) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression: expected one of {', '.join(kinds)}, got {compression!r}")
        self._file = open(path, "wb")
        # Chunks are closed on every flush (Writer.flush); chunk_size only bounds a chunk within one interval.
        self._writer = Writer(self._file, chunk_size=512 * 1024, compression=kinds[compression], index_types=IndexType.ALL)
        self._writer.start(profile=FORMAT_NAME, library=f"groundstation.logs.flightlog/{FORMAT_VERSION}")
        self._file.flush()
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.rejected = 0
        self.first_rejection: str | None = None
        self.close_info: dict[str, Any] | None = None
        self._dirty = False
        self._foxglove: Any = None
        try:
            from groundstation.logs.foxglove_schemas import LogChannels

            self._foxglove = LogChannels(self._writer)
        except ImportError as exc:  # foxglove-sdk missing (a --no-deps install): the JSON channels alone
            _log.warning("flight log: no Foxglove channels (%s)", exc)

    def add(self, channel: str, t: float, publish_ns: int, data: Any) -> None:
        if channel == CLOSE_CHANNEL:
            self.close_info = dict(data)
            return
        publish_time = publish_ns if isinstance(publish_ns, int) and 0 <= publish_ns < (1 << 64) else 0
        if isinstance(data, LogRecordBase):
            if self._foxglove is not None:  # Foxglove's well-known schemas beside the JSON channel (logs/foxglove_schemas.py)
                self._foxglove.add(data, t, publish_time)
            data = data.to_log()
        channel_id = self._channel_ids.get(channel)
        if channel_id is None:
            channel_id = self._register(channel, data)
        body = json.dumps({"t": t, "data": data}, separators=(",", ":"), default=_json_default).encode()
        seq = self._sequence[channel] = (self._sequence[channel] + 1) & 0xFFFFFFFF
        self._writer.add_message(channel_id, log_time=_to_ns(t), data=body, publish_time=publish_time, sequence=seq)
        self.counts[channel] = self.counts.get(channel, 0) + 1
        self._dirty = True

    def _register(self, channel: str, data: Any) -> int:
        schema = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": channel,
            "type": "object",
            "properties": {"t": {"type": "number", "description": "record time, time.monotonic() s"}, "data": _schema_of(data)},
        }
        schema_id = self._writer.register_schema(channel, "jsonschema", json.dumps(schema).encode())
        channel_id = self._writer.register_channel(channel, "json", schema_id)
        self._channel_ids[channel] = channel_id
        self._sequence[channel] = 0
        return channel_id

    def add_frame(self, payload: memoryview) -> None:
        try:
            item = pickle.loads(payload)
            if len(item) == 5:  # a typed record's field values (FlightLog.write_record)
                channel, t, publish_ns, values, _ = item
                data = LOG_RECORDS[channel](*values)
            else:
                channel, t, publish_ns, data = item
            self.add(channel, t, publish_ns, data)
        except Exception as exc:  # one bad record must not end the log
            self.rejected += 1
            if self.first_rejection is None:
                self.first_rejection = f"{type(exc).__name__}: {exc}"

    def flush(self) -> None:
        if self._dirty:
            self._writer.flush()  # closes the chunk in progress and flushes the file to the kernel
            self._dirty = False

    def finish(self, reason: str, partial_frame_bytes: int) -> dict[str, Any]:
        summary = {
            "reason": reason,
            "records_written": sum(self.counts.values()),
            "records_rejected": self.rejected,
            "first_rejection": self.first_rejection,
            "partial_frame_bytes": partial_frame_bytes,
            "ground_station": self.close_info,
        }
        fox = self._foxglove
        if fox is not None and fox.errors:
            _log.error("flight log: %d Foxglove messages not written (first: %s)", fox.errors, fox.first_error)
        self.add(END_CHANNEL, time.monotonic(), time.monotonic_ns(), summary)
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())  # once per flight: the finished log survives a power cut too
        self._file.close()
        return summary


_READ_BUDGET = 8 << 20  # bytes a pipe gives per poll before the writer looks at its other logs and the flush deadlines


def read_available(fd: int, sink: McapSink, pending: bytearray) -> bool:
    """Consume what the pipe holds now (up to a budget); True at EOF (every write end closed)."""
    taken = 0
    while taken < _READ_BUDGET:
        try:
            chunk = os.read(fd, 1 << 20)
        except BlockingIOError:
            return False
        if not chunk:
            return True
        taken += len(chunk)
        pending += chunk
        _consume_frames(pending, sink)
    return False


def _consume_frames(pending: bytearray, sink: McapSink) -> None:
    """Hand every complete frame in `pending` to the sink and remove it; a partial frame stays."""
    view = memoryview(pending)
    pos, end = 0, len(pending)
    try:
        while end - pos >= FRAME.size:
            (size,) = FRAME.unpack_from(view, pos)
            if size > MAX_FRAME_BYTES:
                raise ValueError(f"corrupt pipe stream: frame of {size} bytes")
            stop = pos + FRAME.size + size
            if stop > end:
                break
            sink.add_frame(view[pos + FRAME.size : stop])
            pos = stop
    finally:
        view.release()
    del pending[:pos]


def _to_ns(t: float) -> int:
    """Seconds -> non-negative integer ns for MCAP (a NaN or negative time becomes 0, the record is kept)."""
    if not (t >= 0.0) or math.isinf(t):
        return 0
    return min(round(t * 1e9), (1 << 64) - 1)


def _json_default(obj: Any) -> Any:
    tolist = getattr(obj, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return tolist()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj, key=repr)
    if isinstance(obj, (bytes, bytearray)):
        return obj.hex()
    return str(obj)


def _schema_of(value: Any) -> dict[str, Any]:
    """A descriptive JSON schema of a value (leaves nullable: later records may hold null)."""
    if isinstance(value, Mapping):
        return {"type": "object", "properties": {str(k): _schema_of(v) for k, v in value.items()}}
    if isinstance(value, (list, tuple)):
        return {"type": "array", "items": _schema_of(value[0]) if value else {}}
    if isinstance(value, bool):
        return {"type": ["boolean", "null"]}
    if isinstance(value, (int, float)):
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": ["string", "null"]}
    if hasattr(value, "tolist"):
        return _schema_of(value.tolist())
    return {}
