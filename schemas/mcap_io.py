"""MCAP reading and writing: the one dataset format of telesocial.

A live recording (the recorder, bytes straight off Zenoh) and a lockstep
collection (typed messages in one process) go through the same `McapWriter`,
so they have the same channels, schemas and encodings, and training reads
either with `read_messages`. Each channel is one Zenoh key, JSON-encoded, with
the message type's JSON Schema as its schema record, so Foxglove and the
official `mcap` tools open the files without knowing anything of telesocial.

Times are seconds (float) in this API, as in message headers; MCAP stores
integer nanoseconds, so a time read back is the written one rounded to 1 ns.
"""

from __future__ import annotations

import io
import math
import os
import struct
import threading
from collections import Counter
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from typing import IO, Any, BinaryIO, Literal

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Metadata, Schema
from mcap.records import Header as McapHeader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType, Writer

from schemas.codec import decode, encode, json_schema_bytes, type_for
from schemas.errors import SchemaError, TelesocialError
from schemas.messages import MESSAGE_TYPES, Message
from schemas.topics import DEFAULT_ROBOT, TOPICS, validate_robot

PROFILE = "telesocial"
#: The message (and schema) encoding of view channels (`McapWriter.write_view`),
#: which readers of telesocial messages pass over.
VIEW_ENCODING = "protobuf"
#: The name of the metadata record every file starts with (robot prefix and the
#: caller's metadata).
METADATA_NAME = "telesocial"

Compression = Literal["zstd", "lz4", "none"]
OnError = Literal["raise", "skip"]
Source = str | os.PathLike[str] | BinaryIO

_COMPRESSION: dict[str, CompressionType] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
_MAX_TIME_NS = 2**64 - 1
_MAX_SEQUENCE = 2**32 - 1
#: A Message record's bytes besides its data: opcode, length, channel id,
#: sequence, log time, publish time.
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
#: What reading the torn tail of a crashed recording can raise: short reads,
#: bad lengths, a chunk whose CRC or compressed stream is cut off.
_TORN = (McapError, EOFError, struct.error, ValueError, RuntimeError, zstandard.ZstdError)


def _record_size(record: Channel | Schema) -> int:
    """The bytes a record takes in a chunk, as the mcap writer serialises it."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.count


def _library() -> str:
    try:
        ours = version("telesocial")
    except PackageNotFoundError:
        ours = "0"
    return f"telesocial/{ours} {LIBRARY_IDENTIFIER}"


def to_ns(seconds: float, what: str = "time") -> int:
    """Seconds to MCAP's unsigned 64-bit nanoseconds; ValueError if it does not fit."""
    if not isinstance(seconds, int | float) or not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"{what} must be a finite number of seconds >= 0, not {seconds!r}")
    ns = round(seconds * 1e9)
    if ns > _MAX_TIME_NS:
        raise ValueError(f"{what} {seconds!r} s is past what MCAP can store (2**64 ns)")
    return ns


def _check_ns(ns: int, what: str) -> int:
    if not isinstance(ns, int) or isinstance(ns, bool) or not 0 <= ns <= _MAX_TIME_NS:
        raise ValueError(f"{what} must be an int of nanoseconds in [0, 2**64), not {ns!r}")
    return ns


def _check_sequence(sequence: int) -> int:
    if not isinstance(sequence, int) or isinstance(sequence, bool):
        raise ValueError(f"sequence must be an int, not {sequence!r}")
    if not 0 <= sequence <= _MAX_SEQUENCE:
        raise ValueError(f"sequence {sequence} does not fit MCAP's unsigned 32 bits")
    return sequence


def _check_metadata(name: str, data: dict[str, str]) -> dict[str, str]:
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ValueError(f"metadata {name!r} must map str to str")
    return dict(data)


def channel_names(channel: Channel) -> tuple[str, str]:
    """(robot, relative topic) of a channel: its "key" metadata, else its first key chunk.

    Files from other tools may lack the metadata; the robot prefix is then the
    first chunk of the channel topic, as in every telesocial Zenoh key.
    """
    relative = channel.metadata.get("key", "")
    if relative and channel.topic.endswith(f"/{relative}"):
        return channel.topic[: -len(relative) - 1], relative
    robot, slash, rest = channel.topic.partition("/")
    return (robot, rest) if slash else ("", channel.topic)


class _CountingOutput:
    """A write-only stream that knows its position, so that the mcap writer (which
    calls `tell()` for its indexes) works on pipes and sockets too.

    Positions count from the first byte of the MCAP file, which is what its
    offsets must mean, even when the underlying stream did not start at 0.
    """

    def __init__(self, stream: IO[bytes]) -> None:
        # A raw stream may write only part of a buffer; a buffered one may not.
        self._buffer = io.BufferedWriter(stream) if isinstance(stream, io.RawIOBase) else None
        self._stream: IO[bytes] = stream if self._buffer is None else self._buffer
        self.position = 0

    def write(self, data: bytes) -> int:
        self._stream.write(data)
        self.position += len(data)
        return len(data)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        self._stream.flush()

    def release(self) -> None:
        """Flush, and let go of a raw stream without closing it: it is the caller's."""
        self.flush()
        if self._buffer is not None:
            self._buffer.detach()


@dataclass
class _Channel:
    id: int
    key: str
    topic: str
    schema_name: str
    count: int = 0


class McapWriter:
    """Writes telesocial messages to an MCAP file or stream (a context manager).

    One channel per Zenoh key, created on first write, JSON messages, one JSON
    Schema record per message type. Thread-safe: the recorder writes from
    subscriber threads and flushes from a timer. Close it (or leave the `with`
    block, even by an exception) to write the summary; until then `flush()`
    makes everything written so far readable, which bounds what a crash loses.
    """

    def __init__(
        self,
        output: str | os.PathLike[str] | BinaryIO,
        *,
        robot: str = DEFAULT_ROBOT,
        chunk_size: int = 64 * 1024,
        compression: Compression = "zstd",
        metadata: dict[str, str] | None = None,
        strict_chunks: bool = False,
    ) -> None:
        """`strict_chunks`: end a chunk *before* a message that would take it past
        `chunk_size` (the mcap writer ends it only after, so a chunk can exceed it
        by one message). Only a single message larger than `chunk_size` then makes
        a larger chunk, alone. The recorder uses it for its 64 KiB bound."""
        if compression not in _COMPRESSION:
            raise ValueError(f"compression {compression!r} is not one of {sorted(_COMPRESSION)}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, not {chunk_size}")
        self.robot = validate_robot(robot)
        first = _check_metadata(METADATA_NAME, {**(metadata or {}), "robot": self.robot})
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._closed = False
        self._chunk_size = chunk_size
        self._strict = strict_chunks
        #: Bytes of records in the chunk in progress (mirrors the mcap writer's
        #: chunk builder, which it does not expose).
        self._pending = 0
        self._owned: IO[bytes] | None = None
        if isinstance(output, str | os.PathLike):
            self._owned = open(output, "wb")  # closed by close()
            output = self._owned
        self._output = _CountingOutput(output)
        self._writer = Writer(
            self._output,  # type: ignore[arg-type]  # write/tell/flush is all it uses
            chunk_size=chunk_size,
            compression=_COMPRESSION[compression],
        )
        self._writer.start(profile=PROFILE, library=_library())
        self._writer.add_metadata(METADATA_NAME, first)

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def write(
        self,
        topic: str,
        message: Message,
        *,
        log_time: float | None = None,
        publish_time: float | None = None,
        sequence: int | None = None,
    ) -> None:
        """Validate, encode and write one message; SchemaError on a bad value.

        `log_time` defaults to the header stamp (sim time in a lockstep run, so
        the file replays on the same clock), `publish_time` to `log_time`,
        `sequence` to a per-channel counter.
        """
        data = encode(message)
        if log_time is None:
            try:
                log_ns = to_ns(message.header.stamp, "header.stamp")
            except ValueError as exc:
                raise SchemaError(message.schema_name, "header.stamp", str(exc)) from None
        else:
            log_ns = to_ns(log_time, "log_time")
        publish_ns = log_ns if publish_time is None else to_ns(publish_time, "publish_time")
        self._add(topic, message.schema_name, data, log_ns, publish_ns, sequence)

    def write_raw(
        self,
        topic: str,
        schema_name: str,
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
        message_encoding: str = MessageEncoding.JSON,
    ) -> None:
        """Write bytes already encoded as JSON (the recorder's path, straight off Zenoh).

        The bytes are recorded as received, not decoded: a recording keeps what
        was on the wire, and readers reject bad records (see `McapReader`).
        The schema name must be a known message type, or "" for a key outside
        the topic table: a schema-less channel (schema id 0) of
        `message_encoding`, which `McapReader` rejects like any untyped record.
        """
        if schema_name:
            type_for(schema_name)
        self._add(
            topic,
            schema_name,
            bytes(data),
            _check_ns(log_time_ns, "log_time_ns"),
            _check_ns(publish_time_ns, "publish_time_ns"),
            _check_sequence(sequence),
            message_encoding,
        )

    def write_view(
        self,
        topic: str,
        schema_name: str,
        schema_data: bytes,
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int,
    ) -> None:
        """Write a protobuf message of a viewer's well-known schema (e.g. a Foxglove
        `foxglove.SceneUpdate` on `viz/scene`, beside the JSON channels it is drawn
        from), `schema_data` its FileDescriptorSet. Viewers read it; telesocial's
        readers pass over such channels (`VIEW_ENCODING`): they are views of
        other topics, neither data to train on nor bad records."""
        if not schema_name or schema_name in MESSAGE_TYPES:
            raise ValueError(f"a view's schema must not be a telesocial type: {schema_name!r}")
        with self._lock:
            self._check_open()
            if schema_name not in self._schemas:
                record = Schema(id=0, name=schema_name, encoding=VIEW_ENCODING, data=schema_data)
                size = _record_size(record)
                if self._strict and self._pending and self._pending + size > self._chunk_size:
                    self._writer.flush()
                    self._pending = 0
                self._schemas[schema_name] = self._writer.register_schema(
                    name=schema_name, encoding=VIEW_ENCODING, data=schema_data
                )
                self._pending += size
        self._add(
            topic,
            schema_name,
            bytes(data),
            _check_ns(log_time_ns, "log_time_ns"),
            _check_ns(publish_time_ns, "publish_time_ns"),
            None,
            VIEW_ENCODING,
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (trial conditions, policy artifact, operator notes)."""
        data = _check_metadata(name, data)
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, data)

    def flush(self) -> None:
        """End the chunk in progress and flush the output: what is written so far
        survives a crash. Call it on a timer (about 1 s); each call costs a chunk."""
        with self._lock:
            self._check_open()
            self._writer.flush()
            self._pending = 0

    def close(self) -> None:
        """Write the summary and close the file (a stream passed in stays open)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
                self._output.release()
            finally:
                if self._owned is not None:
                    self._owned.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far, on every channel."""
        with self._lock:
            return sum(c.count for c in self._channels.values())

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far per topic, by relative name."""
        with self._lock:
            return {c.topic: c.count for c in self._channels.values()}

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the output so far (for rotation by size); chunks in
        progress are not counted until they are flushed."""
        return self._output.position

    def _names(self, topic: str) -> tuple[str, str]:
        """(full key, relative name): a relative name goes under the robot prefix."""
        if not topic or topic.startswith("/") or topic.endswith("/"):
            raise ValueError(f"topic {topic!r} must be a non-empty key without leading/trailing /")
        prefix = f"{self.robot}/"
        if topic.startswith(prefix):
            return topic, topic[len(prefix) :]
        return prefix + topic, topic

    def _add(
        self,
        topic: str,
        schema_name: str,
        data: bytes,
        log_ns: int,
        publish_ns: int,
        sequence: int | None,
        message_encoding: str = MessageEncoding.JSON,
    ) -> None:
        key, relative = self._names(topic)
        with self._lock:
            self._check_open()
            if self._strict:
                self._make_room(key, relative, schema_name, message_encoding, len(data))
            channel = self._channel(key, relative, schema_name, message_encoding)
            if sequence is None:
                sequence = channel.count & _MAX_SEQUENCE
            else:
                _check_sequence(sequence)
            self._writer.add_message(
                channel.id, log_time=log_ns, data=data, publish_time=publish_ns, sequence=sequence
            )
            channel.count += 1
            self._pending += _MESSAGE_OVERHEAD + len(data)
            if self._pending > self._chunk_size:
                self._pending = 0  # the mcap writer ended the chunk after this message

    def _make_room(
        self, key: str, relative: str, schema_name: str, encoding: str, size: int
    ) -> None:
        """End the chunk in progress if this message (and the channel and schema
        records a new key adds to the chunk) would not fit in it."""
        if key not in self._channels:
            size += _record_size(
                Channel(
                    id=0,
                    topic=key,
                    message_encoding=encoding,
                    schema_id=0,
                    metadata={"key": relative},
                )
            )
            if schema_name and schema_name not in self._schemas:
                data = json_schema_bytes(type_for(schema_name))
                size += _record_size(
                    Schema(id=0, name=schema_name, encoding=SchemaEncoding.JSONSchema, data=data)
                )
        size += _MESSAGE_OVERHEAD
        if self._pending and self._pending + size > self._chunk_size:
            self._writer.flush()
            self._pending = 0

    def _channel(
        self, key: str, relative: str, schema_name: str, encoding: str = MessageEncoding.JSON
    ) -> _Channel:
        channel = self._channels.get(key)
        if channel is None:
            known = TOPICS.get(relative)
            if known is not None and known.type.schema_name != schema_name:
                raise SchemaError(
                    schema_name, "", f"topic {relative} carries {known.type.schema_name}"
                )
            channel_id = self._writer.register_channel(
                topic=key,
                message_encoding=encoding,
                schema_id=self._schema_id(schema_name) if schema_name else 0,
                metadata={"key": relative},
            )
            channel = self._channels[key] = _Channel(channel_id, key, relative, schema_name)
        elif channel.schema_name != schema_name:
            raise SchemaError(
                schema_name, "", f"channel {key} already carries {channel.schema_name}"
            )
        return channel

    def _schema_id(self, schema_name: str) -> int:
        schema_id = self._schemas.get(schema_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=schema_name,
                encoding=SchemaEncoding.JSONSchema,
                data=json_schema_bytes(type_for(schema_name)),
            )
            self._schemas[schema_name] = schema_id
        return schema_id

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("write to a closed McapWriter")


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One decoded message of a recording, with where and when it was logged."""

    topic: str
    """Relative topic name, e.g. "perception/tracks"."""
    key: str
    """Full channel topic, the Zenoh key, e.g. "robot/perception/tracks"."""
    message: Message
    log_time: float
    publish_time: float
    sequence: int


@dataclass
class _Linear:
    """Everything a front-to-back scan found; for pipes and crashed recordings,
    which have no usable summary to seek with."""

    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[McapMessage] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False


def _scan(stream: IO[bytes]) -> _Linear:
    """Read records until the footer, or until a torn tail ends the file.

    CRCs are checked so that a chunk cut off by a crash is dropped whole
    rather than yielding truncated messages.
    """
    out = _Linear()
    try:
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, McapMessage):
                out.messages.append(record)
            elif isinstance(record, Channel):
                out.channels[record.id] = record
            elif isinstance(record, Schema):
                out.schemas[record.id] = record
            elif isinstance(record, Metadata):
                out.metadata.append(record)
            elif isinstance(record, McapHeader):
                out.profile, out.library = record.profile, record.library
            elif isinstance(record, Footer):
                out.complete = True
    except _TORN:
        out.complete = False
    out.messages.sort(key=lambda m: m.log_time)  # stable: file order within a time
    return out


class RecordingError(TelesocialError, ValueError):
    """A file that is not an MCAP recording at all (`recover` cannot help either)."""


class McapReader:
    """Reads a telesocial MCAP back into typed messages (a context manager).

    `errors="skip"` (the default) drops records that do not decode and counts
    them in `rejected` / `rejected_by_topic`, the way a service counts bad
    input and keeps going: the recorder keeps raw bytes, so one bad message on
    the wire is one bad record, and it must not cost the analysis of the whole
    file. `errors="raise"` (a reader's `--strict`) turns the first such record
    into a SchemaError naming the topic, log time and field.

    A file with a summary is read by seeking (only the chunks of the wanted
    topics and times). A non-seekable stream, or a recording cut off by a
    crash, is scanned once into memory; `truncated` tells the latter.
    """

    def __init__(self, source: Source, *, errors: OnError = "skip") -> None:
        if errors not in ("raise", "skip"):
            raise ValueError(f"errors must be 'raise' or 'skip', not {errors!r}")
        self.errors: OnError = errors
        self.rejected = 0
        self.rejected_by_topic: Counter[str] = Counter()
        self.last_error: SchemaError | None = None
        self._owned: IO[bytes] | None = None
        self._seeking: SeekingReader | None = None
        self._summary: Summary | None = None
        self._linear: _Linear | None = None
        self._types: dict[int, type[Message] | SchemaError] = {}
        if isinstance(source, str | os.PathLike):
            self._owned = open(source, "rb")  # closed by close()
            source = self._owned
        try:
            self._open(source)
        except InvalidMagic:
            self.close()
            name = getattr(source, "name", "the input")
            raise RecordingError(f"{name}: not an MCAP recording (bad magic bytes)") from None
        except BaseException:
            self.close()
            raise

    def _open(self, stream: IO[bytes]) -> None:
        if stream.seekable():
            reader = SeekingReader(stream)  # checks the magic: not MCAP fails here
            summary = None
            try:
                # No closing magic: a crash or a copy in progress; its "footer" is noise.
                stream.seek(-len(MCAP0_MAGIC), io.SEEK_END)
                if stream.read(len(MCAP0_MAGIC)) == MCAP0_MAGIC:
                    summary = reader.get_summary()
            except _TORN:
                summary = None
            if summary is not None and summary.channels and summary.chunk_indexes:
                self._seeking, self._summary = reader, summary
                return
            stream.seek(0)
        self._linear = _scan(stream)

    def __enter__(self) -> McapReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        if self._owned is not None:
            self._owned.close()

    @property
    def truncated(self) -> bool:
        """True for a recording that ends before its footer (a crash, a copy in progress)."""
        return self._linear is not None and not self._linear.complete

    @property
    def channels(self) -> list[Channel]:
        return list(self._channel_map().values())

    def iter(
        self,
        topics: Iterable[str] | None = None,
        *,
        robot: str | None = None,
        start: float | None = None,
        end: float | None = None,
    ) -> Iterator[RecordedMessage]:
        """Decoded messages in log-time order, across all channels.

        `topics` are relative names ("perception/tracks"); `robot` keeps one
        robot prefix; `start` is inclusive and `end` exclusive, in seconds.
        """
        # Checked here, not on the first next(): a bad argument fails at the call.
        wanted = _channel_filter(topics, robot)
        start_ns = None if start is None else to_ns(max(start, 0.0), "start")
        end_ns = None if end is None else to_ns(max(end, 0.0), "end")
        if start_ns is not None and end_ns is not None and end_ns < start_ns:
            raise ValueError(f"end {end} is before start {start}")
        return self._decoded(wanted, start_ns, end_ns)

    def _decoded(
        self, wanted: Callable[[Channel], bool], start_ns: int | None, end_ns: int | None
    ) -> Iterator[RecordedMessage]:
        for channel, record in self._records(wanted, start_ns, end_ns):
            decoded = self._decode(channel, record)
            if decoded is not None:
                yield decoded

    def summary(self) -> dict[str, Any]:
        """Per-channel counts, schema and first/last log time, and the metadata.

        Counts and times come from the records themselves (not decoded), so
        they are right for crashed recordings too.
        """
        channels = self._channel_map()
        schemas = self._schema_map()
        topics: dict[str, dict[str, Any]] = {}
        for channel in channels.values():
            robot, relative = channel_names(channel)
            schema = schemas.get(channel.schema_id)
            topics[channel.topic] = {
                "topic": relative,
                "robot": robot,
                "schema": schema.name if schema else "",
                "message_encoding": channel.message_encoding,
                "count": 0,
                "first": None,
                "last": None,
            }
        for channel, record in self._records(lambda _: True, None, None):
            entry = topics[channel.topic]
            t = record.log_time / 1e9
            entry["count"] += 1
            entry["first"] = t if entry["first"] is None else min(entry["first"], t)
            entry["last"] = t if entry["last"] is None else max(entry["last"], t)
        times = [e[k] for e in topics.values() for k in ("first", "last") if e[k] is not None]
        profile, library = self._header()
        return {
            "profile": profile,
            "library": library,
            "message_count": sum(e["count"] for e in topics.values()),
            "start": min(times, default=None),
            "end": max(times, default=None),
            "topics": topics,
            "metadata": [{"name": m.name, "data": dict(m.metadata)} for m in self._metadata()],
            "truncated": self.truncated,
        }

    def _records(
        self, wanted: Callable[[Channel], bool], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[Channel, McapMessage]]:
        if self._seeking is not None and self._summary is not None:
            keys = [c.topic for c in self._summary.channels.values() if wanted(c)]
            if not keys:
                return
            for _, channel, record in self._seeking.iter_messages(
                topics=keys, log_time_order=True, starting_at=start_ns, ending_before=end_ns
            ):
                if wanted(channel):
                    yield channel, record
            return
        assert self._linear is not None
        channels = self._linear.channels
        for record in self._linear.messages:
            channel = channels[record.channel_id]
            if start_ns is not None and record.log_time < start_ns:
                continue
            if end_ns is not None and record.log_time >= end_ns:
                continue
            if wanted(channel):
                yield channel, record

    def _decode(self, channel: Channel, record: McapMessage) -> RecordedMessage | None:
        _, relative = channel_names(channel)
        try:
            message = decode(record.data, self._type_of(channel))
        except SchemaError as exc:
            error = SchemaError(
                exc.type_name,
                exc.field,
                f"{exc.reason} (topic {channel.topic}, log time {record.log_time / 1e9:.9f} s,"
                f" sequence {record.sequence})",
            )
            if self.errors == "raise":
                raise error from None
            self.rejected += 1
            self.rejected_by_topic[relative] += 1
            self.last_error = error
            return None
        return RecordedMessage(
            topic=relative,
            key=channel.topic,
            message=message,
            log_time=record.log_time / 1e9,
            publish_time=record.publish_time / 1e9,
            sequence=record.sequence,
        )

    def _type_of(self, channel: Channel) -> type[Message]:
        """The message type of a channel, once per channel; SchemaError if it has none."""
        found = self._types.get(channel.id)
        if found is None:
            found = self._types[channel.id] = self._resolve(channel)
        if isinstance(found, SchemaError):
            raise found
        return found

    def _resolve(self, channel: Channel) -> type[Message] | SchemaError:
        schema = self._schema_map().get(channel.schema_id)
        if schema is None:
            return SchemaError("", "", f"channel {channel.topic} has no schema")
        if channel.message_encoding != MessageEncoding.JSON:
            return SchemaError(
                schema.name, "", f"message encoding {channel.message_encoding!r}, not json"
            )
        try:
            return type_for(schema.name)
        except SchemaError as exc:
            return exc

    def _channel_map(self) -> dict[int, Channel]:
        if self._summary is not None:
            return self._summary.channels
        assert self._linear is not None
        return self._linear.channels

    def _schema_map(self) -> dict[int, Schema]:
        if self._summary is not None:
            return self._summary.schemas
        assert self._linear is not None
        return self._linear.schemas

    def _metadata(self) -> list[Metadata]:
        if self._seeking is not None:
            return list(self._seeking.iter_metadata())
        assert self._linear is not None
        return self._linear.metadata

    def _header(self) -> tuple[str, str]:
        if self._seeking is not None:
            header = self._seeking.get_header()
            return header.profile, header.library
        assert self._linear is not None
        return self._linear.profile, self._linear.library


def _channel_filter(topics: Iterable[str] | None, robot: str | None) -> Callable[[Channel], bool]:
    wanted = None if topics is None else frozenset([topics] if isinstance(topics, str) else topics)

    def keep(channel: Channel) -> bool:
        if channel.message_encoding == VIEW_ENCODING:
            return False  # a viewer's scene, drawn from other channels: not ours to decode
        channel_robot, relative = channel_names(channel)
        if robot is not None and channel_robot != robot:
            return False
        return wanted is None or relative in wanted

    return keep


class MessageStream(Iterator[RecordedMessage]):
    """What `read_messages` returns: the messages, and what was skipped on the way.

    `rejected_by_topic` counts, per relative topic, the records that did not
    decode (with `errors="skip"`); read it after the iteration. The file is
    closed when the iteration ends or the stream is discarded.
    """

    def __init__(self, reader: McapReader, messages: Iterator[RecordedMessage]) -> None:
        self._reader = reader
        self._messages = _closing(reader, messages)

    def __iter__(self) -> MessageStream:
        return self

    def __next__(self) -> RecordedMessage:
        return next(self._messages)

    @property
    def rejected(self) -> int:
        return self._reader.rejected

    @property
    def rejected_by_topic(self) -> Counter[str]:
        return self._reader.rejected_by_topic

    def close(self) -> None:
        self._messages.close()


def read_messages(
    source: Source,
    topics: Iterable[str] | None = None,
    *,
    robot: str | None = None,
    start: float | None = None,
    end: float | None = None,
    errors: OnError = "skip",
) -> MessageStream:
    """Decoded messages of a recording in log-time order; see `McapReader.iter`.

    Undecodable records are skipped and counted (`MessageStream.rejected_by_topic`)
    unless `errors="raise"`. The source is opened now (a missing file fails here).
    """
    reader = McapReader(source, errors=errors)
    try:
        messages = reader.iter(topics, robot=robot, start=start, end=end)
    except BaseException:
        reader.close()
        raise
    return MessageStream(reader, messages)


def _closing(
    reader: McapReader, messages: Iterator[RecordedMessage]
) -> Generator[RecordedMessage, None, None]:
    with reader:
        yield from messages


class TopicMessages(dict[str, list[RecordedMessage]]):
    """`read_by_topic`'s result: messages by relative topic, and the records skipped."""

    def __init__(self) -> None:
        super().__init__()
        self.rejected_by_topic: Counter[str] = Counter()


def read_by_topic(
    source: Source, topics: Iterable[str] | None = None, **kwargs: Any
) -> TopicMessages:
    """Messages grouped by relative topic name, each list in log-time order.

    A file holding several robots needs `robot=`: merging two robots' streams
    under one topic name would silently mix them, so that raises ValueError.
    """
    out = TopicMessages()
    keys: dict[str, str] = {}
    stream = read_messages(source, topics, **kwargs)
    for recorded in stream:
        if keys.setdefault(recorded.topic, recorded.key) != recorded.key:
            stream.close()
            raise ValueError(
                f"topic {recorded.topic} is in several robots ({keys[recorded.topic]},"
                f" {recorded.key}); pass robot="
            )
        out.setdefault(recorded.topic, []).append(recorded)
    out.rejected_by_topic.update(stream.rejected_by_topic)
    return out


def rejections_line(rejected_by_topic: Counter[str] | dict[str, int]) -> str:
    """One line for a reader's summary: how many undecodable records were skipped, where."""
    total = sum(rejected_by_topic.values())
    if not total:
        return "no undecodable messages"
    where = ", ".join(f"{topic} {n}" for topic, n in sorted(rejected_by_topic.items()) if n)
    return f"skipped {total} undecodable message{'s' * (total != 1)} ({where}); --strict fails"


def summarize(source: Source) -> dict[str, Any]:
    """What a recording holds, without decoding it; see `McapReader.summary`."""
    with McapReader(source) as reader:
        return reader.summary()
