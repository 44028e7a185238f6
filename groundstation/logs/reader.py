"""Reading a flight log back: records in file order, the metadata, counts; a truncated end stops cleanly.

`read_flight_log(path)` yields `LogRecord(channel, t, data)` and stops cleanly at a truncated end (a log whose
writer was killed still reads up to its last flush); `read_metadata(path)` returns the first record (the flight's
metadata); `inspect_flight_log(path)` counts channels and reads the time span without decoding every record.
"""

from __future__ import annotations

import dataclasses
import json
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, cast

from groundstation.logs.format import END_CHANNEL, FORMAT_NAME, METADATA_CHANNEL, FlightLogError, LogRecord
from groundstation.records import LOG_RECORDS, FlightMetadata, LogRecordBase


class _Truncated(Exception):
    def __init__(self, offset: int, at_boundary: bool) -> None:
        self.offset = offset
        self.at_boundary = at_boundary


class _ExactReads:
    """A file for mcap's StreamReader on which a short read raises: the file ends inside a record."""

    def __init__(self, handle: Any) -> None:
        self._handle = handle

    def read(self, n: int = -1) -> bytes:
        offset = self._handle.tell()
        data = self._handle.read(n)
        if n > 0 and len(data) < n:
            # Reading the 1-byte opcode and getting nothing: the file stops between records.
            raise _Truncated(offset, at_boundary=(n == 1 and not data))
        return data


_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])


class FlightLogReader:
    """Reads a flight log front to back, tolerating a truncated end. After iterating, `finalised` says whether
    the footer was reached and `problem` (if any) how the file ended."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.finalised = False
        self.problem: str | None = None
        self.encodings: dict[str, str] = {}  # topic -> message encoding, as the channels are met
        self.counts: dict[str, int] = {}  # topic -> messages read so far, on every channel (also those not asked for)

    @property
    def truncated(self) -> bool:
        return not self.finalised

    def messages(self, channels: Collection[str] | None = None) -> Iterator[tuple[str, Any]]:
        """(channel, mcap Message) pairs, not decoded: for counting and time ranges."""
        from mcap.exceptions import McapError
        from mcap.records import Channel, Footer, Header, Message
        from mcap.stream_reader import StreamReader

        wanted = None if channels is None else frozenset(channels)
        try:
            handle = open(self.path, "rb")
        except OSError as exc:
            raise FlightLogError(f"{self.path}: cannot open: {exc.strerror}") from exc
        with handle:
            head = handle.read(len(_MAGIC))
            if head != _MAGIC[: len(head)]:
                raise FlightLogError(f"{self.path}: not a flight log (not an MCAP file)")
            if len(head) < len(_MAGIC):
                self.problem = "empty: the writer never wrote the header" if not head else "file ends inside the header"
                return
            handle.seek(0)
            topics: dict[int, str] = {}
            try:
                # mcap annotates its input as a file (IO[bytes] and others) but only ever calls read() on it.
                stream = cast(IO[bytes], _ExactReads(handle))
                for record in StreamReader(stream, validate_crcs=True).records:
                    if isinstance(record, Message):
                        topic = topics.get(record.channel_id)
                        if topic is None:
                            raise FlightLogError(f"{self.path}: message on unknown channel id {record.channel_id}")
                        self.counts[topic] = self.counts.get(topic, 0) + 1
                        if wanted is None or topic in wanted:
                            yield topic, record
                    elif isinstance(record, Channel):
                        topics[record.id] = record.topic
                        self.encodings[record.topic] = record.message_encoding
                    elif isinstance(record, Header) and record.profile != FORMAT_NAME:
                        raise FlightLogError(f"{self.path}: an MCAP file, but not a flight log "
                                             f"(profile {record.profile!r}, expected {FORMAT_NAME!r})")
                    elif isinstance(record, Footer):
                        self.finalised = True
            except FlightLogError:
                raise
            except _Truncated as exc:
                # A cut after the footer record but inside the closing magic (the last 8 bytes): not finalised.
                self.finalised = False
                self.problem = ("ends after its last complete record (no footer)" if exc.at_boundary
                                else f"ends inside a record at byte {exc.offset} (partial last record)")
            except (McapError, ValueError, struct.error) as exc:  # includes a chunk whose CRC does not match
                self.problem = f"corrupt data after byte {handle.tell()}: {exc}"
            except Exception as exc:  # e.g. a zstd error on a damaged chunk
                self.problem = f"unreadable data after byte {handle.tell()}: {type(exc).__name__}: {exc}"

    def records(self, channels: Collection[str] | None = None) -> Iterator[LogRecord]:
        """The records, in file order, optionally only those on `channels`. Only JSON channels hold records: the
        Foxglove channels beside them (protobuf, groundstation.logs.foxglove_schemas) are a view of the tick records."""
        for topic, message in self.messages(channels):
            if self.encodings.get(topic, "json") != "json":
                continue
            try:
                body = json.loads(message.data)
                yield LogRecord(topic, body["t"], body["data"])
            except (ValueError, KeyError, TypeError) as exc:
                raise FlightLogError(f"{self.path}: undecodable {topic!r} message at log time {message.log_time} ns: {exc}") from exc


def read_flight_log(path: str | Path, channels: Collection[str] | None = None) -> Iterator[LogRecord]:
    """Iterate the records of a flight log (all, or those on `channels`); a truncated file ends early, cleanly."""
    return FlightLogReader(path).records(channels)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The flight's metadata: the first record of the log. Raises FlightLogError if the file has none."""
    reader = FlightLogReader(path)
    for record in reader.records():
        return metadata_of(path, record)
    raise no_records(path, reader)


def metadata_of(path: str | Path, first: LogRecord) -> dict[str, Any]:
    """The data of a log's first record, which must be its metadata (else the file is no flight log)."""
    if first.channel != METADATA_CHANNEL:
        raise FlightLogError(f"{path}: not a flight log: the first record is on {first.channel!r}, not {METADATA_CHANNEL!r}")
    return first.data


def no_records(path: str | Path, reader: FlightLogReader) -> FlightLogError:
    """The error for a log that ended before its first record."""
    return FlightLogError(f"{path}: holds no records (the log {reader.problem or 'is empty'})")


@dataclass(frozen=True)
class FlightLogInfo:
    """What `groundstation log info` prints."""

    path: Path
    size_bytes: int
    finalised: bool
    problem: str | None
    channels: dict[str, int]
    first_t: float | None
    last_t: float | None
    metadata: dict[str, Any] | None
    end: dict[str, Any] | None

    @property
    def duration_s(self) -> float:
        return (self.last_t - self.first_t) if self.first_t is not None and self.last_t is not None else 0.0

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["path"] = str(self.path)
        d["duration_s"] = self.duration_s
        d.pop("metadata")
        meta = self.metadata or {}
        d["flight"] = {k: meta.get(k) for k in ("start_time_utc", "controller", "trajectory", "rate_hz", "host")}
        return d


def inspect_flight_log(path: str | Path) -> FlightLogInfo:
    """Channels and counts, time span, metadata and how the log ended, without decoding every record."""
    reader = FlightLogReader(path)
    counts: dict[str, int] = {}
    first = last = None
    metadata = end = None
    for topic, message in reader.messages():
        counts[topic] = counts.get(topic, 0) + 1
        t = message.log_time * 1e-9
        first = t if first is None else min(first, t)
        last = t if last is None else max(last, t)
        if topic == METADATA_CHANNEL and metadata is None:
            metadata = json.loads(message.data)["data"]
        elif topic == END_CHANNEL:
            end = json.loads(message.data)["data"]
    return FlightLogInfo(Path(path), Path(path).stat().st_size, reader.finalised, reader.problem, counts, first, last, metadata, end)


def read_records(path: str | Path, kinds: Collection[type[LogRecordBase]] | None = None) -> Iterator[tuple[float, LogRecordBase]]:
    """(record time, typed record) in file order (groundstation.records), all kinds or only `kinds`.

    Channels this version does not know are skipped; a record that lacks keys (an older log) takes its fields'
    defaults. A truncated file ends early, cleanly.
    """
    wanted = None if kinds is None else {k.CHANNEL: k for k in kinds}
    channels = None if wanted is None else list(wanted)
    for record in FlightLogReader(path).records(channels):
        cls = LOG_RECORDS.get(record.channel) if wanted is None else wanted[record.channel]
        if cls is not None:
            yield record.t, cls.from_log(record.data)


def read_flight_metadata(path: str | Path) -> FlightMetadata:
    """The flight's metadata record, typed."""
    return FlightMetadata.from_log(read_metadata(path))
