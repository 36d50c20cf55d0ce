"""Rebuild a truncated recording (a crash, a full disk, a copy cut short).

The input is walked record by record from the front; a record counts only if
all of its bytes are there (its length is checked against the file size
before anything is read, so a torn length field can never ask for a huge
read) and, for a chunk, if its CRC matches and it decompresses. Everything up
to the first record that fails is kept: schemas, channels, metadata and the
messages of every complete chunk. The output is a complete, indexed MCAP file
with the same channels, times and sequence numbers.

`RecoveryError` (a RecorderError) is the only error raised for bad input: a
file too short to hold the MCAP magic and header, or one that is not MCAP.
"""

from __future__ import annotations

import io
import logging
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from services.recorder.recording import RecorderError

log = logging.getLogger(__name__)

_OP_HEADER = 0x01
_OP_FOOTER = 0x02
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_METADATA = 0x0C
_OP_DATA_END = 0x0F
_RECORD_PREFIX = struct.Struct("<BQ")
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}


class RecoveryError(RecorderError):
    """Nothing can be rebuilt: not an MCAP file, or cut before its header ends."""


@dataclass
class RecoveryReport:
    input_bytes: int
    #: Bytes of the input up to the end of the last record kept.
    kept_bytes: int
    lost_bytes: int
    chunks_kept: int
    messages_kept: int
    metadata_kept: int
    #: The input had its footer: nothing was lost.
    complete: bool
    #: What ended the walk, e.g. "chunk at offset 1234 cut after 100 of 5000 bytes".
    stopped_by: str
    output_bytes: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def text(self) -> str:
        kept = ", ".join(f"{t} {n}" for t, n in sorted(self.messages_by_topic.items()))
        return (
            f"kept {self.messages_kept} messages in {self.chunks_kept} chunks "
            f"({self.kept_bytes} of {self.input_bytes} bytes); "
            f"lost {self.lost_bytes} bytes"
            + (" (file was complete)" if self.complete else f" ({self.stopped_by})")
            + (f"\n  {kept}" if kept else "")
        )


@dataclass
class _Found:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    #: In file order: messages and metadata, as they are to be rewritten.
    records: list[Message | Metadata] = field(default_factory=list)
    chunks: int = 0
    compression: str = ""
    complete: bool = False
    kept_bytes: int = 0
    stopped_by: str = "end of file"


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise McapError(f"unsupported chunk compression {chunk.compression!r}")


def _chunk_records(chunk: Chunk) -> list[Schema | Channel | Message]:
    """The records of a chunk, or an error if it is not whole and exact."""
    data = _decompress(chunk)
    if len(data) != chunk.uncompressed_size:
        raise McapError(f"chunk decompresses to {len(data)}, not {chunk.uncompressed_size} bytes")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    out: list[Schema | Channel | Message] = []
    stream = ReadDataStream(io.BytesIO(data))
    while stream.count < len(data):
        if len(data) - stream.count < _RECORD_PREFIX.size:
            raise McapError("chunk ends inside a record header")
        opcode = stream.read1()
        length = stream.read8()
        if length > len(data) - stream.count:
            raise McapError("chunk record runs past the chunk")
        body = ReadDataStream(io.BytesIO(stream.read(length)))
        if opcode == _OP_SCHEMA:
            out.append(Schema.read(body))
        elif opcode == _OP_CHANNEL:
            out.append(Channel.read(body))
        elif opcode == _OP_MESSAGE:
            out.append(Message.read(body, length))
    return out


def scan(source: BinaryIO, size: int) -> _Found:
    """Walk `source` from the front; everything up to the first bad record."""
    found = _Found()
    magic = source.read(len(MCAP0_MAGIC))
    if len(magic) < len(MCAP0_MAGIC):
        raise RecoveryError(f"only {size} bytes: not even the MCAP magic is complete")
    if magic != MCAP0_MAGIC:
        raise RecoveryError("not an MCAP file (bad magic)")
    offset = len(magic)
    first = True
    while True:
        prefix = source.read(_RECORD_PREFIX.size)
        if len(prefix) < _RECORD_PREFIX.size:
            found.stopped_by = (
                "end of file" if not prefix else f"record header at offset {offset} cut"
            )
            break
        opcode, length = _RECORD_PREFIX.unpack(prefix)
        available = size - offset - _RECORD_PREFIX.size
        if length > available:
            found.stopped_by = (
                f"record 0x{opcode:02x} at offset {offset} cut after {available} of {length} bytes"
            )
            break
        body = source.read(length)
        try:
            done = _take(found, opcode, body, first)
        except (McapError, EOFError, struct.error, ValueError, zstandard.ZstdError) as exc:
            if first:
                raise RecoveryError(f"the MCAP header record is unreadable: {exc}") from None
            found.stopped_by = f"record 0x{opcode:02x} at offset {offset} is bad: {exc}"
            break
        except RuntimeError as exc:  # lz4 reports a damaged frame this way
            found.stopped_by = f"record 0x{opcode:02x} at offset {offset} is bad: {exc}"
            break
        first = False
        offset += _RECORD_PREFIX.size + length
        found.kept_bytes = offset
        if done:
            found.complete = True
            found.stopped_by = "footer"
            if source.read(len(MCAP0_MAGIC)) == MCAP0_MAGIC:
                found.kept_bytes += len(MCAP0_MAGIC)
            break
    if first:
        raise RecoveryError(f"cut inside the MCAP header record ({size} bytes)")
    return found


def _take(found: _Found, opcode: int, body: bytes, first: bool) -> bool:
    """Add one whole top-level record; True at the footer."""
    stream = ReadDataStream(io.BytesIO(body))
    if first:
        if opcode != _OP_HEADER:
            raise McapError(f"first record is 0x{opcode:02x}, not a header")
        Header.read(stream)
        return False
    if opcode == _OP_CHUNK:
        chunk = Chunk.read(stream)
        records = _chunk_records(chunk)  # all or nothing: raises before anything is added
        found.chunks += 1
        found.compression = found.compression or chunk.compression
        for record in records:
            _add(found, record)
    elif opcode in (_OP_SCHEMA, _OP_CHANNEL):
        _add(found, Schema.read(stream) if opcode == _OP_SCHEMA else Channel.read(stream))
    elif opcode == _OP_MESSAGE:
        _add(found, Message.read(stream, len(body)))
    elif opcode == _OP_METADATA:
        found.records.append(Metadata.read(stream))
    elif opcode == _OP_FOOTER:
        Footer.read(stream)
        return True
    # Data end, indexes, statistics: rebuilt by the writer, or not needed.
    return False


def _add(found: _Found, record: Schema | Channel | Message) -> None:
    if isinstance(record, Schema):
        found.schemas[record.id] = record
    elif isinstance(record, Channel):
        found.channels[record.id] = record
    elif record.channel_id in found.channels:
        found.records.append(record)


def recover(
    source: str | os.PathLike[str], output: str | os.PathLike[str], *, chunk_size: int = 64 * 1024
) -> RecoveryReport:
    """Rebuild `source` into `output` (a new, complete file); the report says what was lost."""
    source, output = Path(source), Path(output)
    if source.resolve() == output.resolve():
        raise RecoveryError("the output must be another file than the input")
    try:
        size = source.stat().st_size
        with open(source, "rb") as stream:
            found = scan(stream, size)
    except OSError as exc:
        raise RecoveryError(f"cannot read {source}: {exc}") from None
    report = RecoveryReport(
        input_bytes=size,
        kept_bytes=found.kept_bytes,
        lost_bytes=size - found.kept_bytes,
        chunks_kept=found.chunks,
        messages_kept=sum(isinstance(r, Message) for r in found.records),
        metadata_kept=sum(isinstance(r, Metadata) for r in found.records),
        complete=found.complete,
        stopped_by=found.stopped_by,
    )
    report.output_bytes = _write(found, output, chunk_size, report.messages_by_topic)
    log.info("recovered %s: %s", source, report.text())
    return report


def _write(found: _Found, output: Path, chunk_size: int, by_topic: dict[str, int]) -> int:
    with open(output, "wb") as stream:
        writer = Writer(
            stream,
            chunk_size=chunk_size,
            compression=_COMPRESSION.get(found.compression, CompressionType.ZSTD),
        )
        writer.start(profile="telesocial", library="telesocial recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for record in found.records:
            if isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                continue
            channel_id = channel_ids.get(record.channel_id)
            if channel_id is None:
                channel = found.channels[record.channel_id]
                schema_id = 0
                schema = found.schemas.get(channel.schema_id)
                if schema is not None:
                    schema_id = schema_ids.get(schema.id, 0)
                    if not schema_id:
                        schema_id = schema_ids[schema.id] = writer.register_schema(
                            schema.name, schema.encoding, schema.data
                        )
                channel_id = channel_ids[record.channel_id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
                )
            channel = found.channels[record.channel_id]
            by_topic[channel.topic] = by_topic.get(channel.topic, 0) + 1
            writer.add_message(
                channel_id,
                log_time=record.log_time,
                data=record.data,
                publish_time=record.publish_time,
                sequence=record.sequence,
            )
        writer.finish()
        return stream.tell()
