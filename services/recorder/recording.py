"""The recorder's library: samples off Zenoh in, crash-safe rotated MCAP files out.

Nothing here knows Zenoh: a sample is anything with `key`, `payload`,
`encoding` and `received` (telesocial.endpoints.RawSample), so tests and
benchmarks drive it directly and the service only wires it to a subscription.

Choices, and why:

- **Channels.** One channel per key. Its schema is the topic table's type for
  a table topic, else the schema name the Zenoh encoding carries
  ("application/json;telesocial.Twist") when it is a known type, else none:
  a schema-less channel (schema id 0) whose message encoding is "json" for
  JSON samples and the Zenoh encoding string otherwise. The first sample of a
  key decides its channel for the whole recording, so a later odd sample is
  still recorded (as received: readers reject bad bytes, we keep the evidence).
- **Sequence numbers.** MCAP `sequence` is a per-key receive counter that runs
  on across the parts of a rotated recording (32-bit, wrapping), so a gap or
  repeat across a split is visible; the publisher's own `header.seq` stays in
  the payload, untouched. `log_time` is the receive time, `publish_time` the
  payload's `header.stamp` when it has one (else the receive time).
- **Crash safety.** Chunks are at most `chunk_size` (64 KiB) of records,
  compressed, and `flush_seconds` (default 0.5 s, at most 1 s) after the first
  unflushed message the chunk is ended and handed to the OS (fsync too with
  `fsync=True`), so a `kill -9` loses at most about that; `recover.py`
  rebuilds such a file from its complete chunks.
- **Rotation.** By size (`rotate_bytes`) and age (`rotate_seconds`), always
  between two messages: each message is in exactly one part. Parts are
  `NAME-000.mcap`, `NAME-001.mcap`, ...
- **A scene for Foxglove.** After each `perception/tracks` sample, a
  `foxglove.SceneUpdate` (protobuf, telesocial/scene.py: the robot, tracks,
  target, detections, the expert's goal) is written on `viz/scene`, so a
  recording opens in Foxglove with a 3D panel ready. It is drawn from the
  recorded samples that decode (a bad one is recorded, never drawn), it is
  not counted among the recorded messages (`counts`), and telesocial's readers
  pass over it (schemas/mcap_io.py VIEW_ENCODING). `scene=False` turns it off.
- **Drops.** A sample that finds the write queue full is dropped and counted
  per key; the service adds the drops of its subscription inbox. Whenever the
  counts change, a TrialEvent of kind "recorder.drops" is written on the
  channel `<robot>/recorder/drops` (data: "total", "queue", "inbox" and
  "key:<topic>" counts), and every part ends with a metadata record
  "telesocial.recorder" holding per-key message and drop counts as JSON.
"""

from __future__ import annotations

import json
import logging
import os
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import msgspec

from schemas.codec import decode, encode, type_for
from schemas.errors import SchemaError
from schemas.mcap_io import Compression, McapWriter
from schemas.messages import Header, TrialEvent
from schemas.topics import DEFAULT_ROBOT, TOPICS, validate_robot
from telesocial.errors import TelesocialError
from telesocial.scene import INPUTS, SCENE_TOPIC, SCHEMA_NAME, SceneBuilder, schema_data

log = logging.getLogger(__name__)

#: The channel (relative key) the recorder writes its drop counts to.
DROPS_TOPIC = "recorder/drops"
DROPS_KIND = "recorder.drops"
#: The metadata record at the end of every part.
SUMMARY_METADATA = "telesocial.recorder"
MAX_CHUNK = 64 * 1024
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
_SEQ_MASK = 2**32 - 1


class RecorderError(TelesocialError):
    """The recorder's one error type: a bad request or config, an unusable file.

    Control requests that fail reply {"error": str(exc)}; `recover` raises its
    subclass RecoveryError for inputs it cannot rebuild anything from.
    """


class Sample(Protocol):
    """What the recorder takes: a RawSample or anything shaped like it."""

    @property
    def key(self) -> str: ...
    @property
    def payload(self) -> bytes: ...
    @property
    def encoding(self) -> str: ...
    @property
    def received(self) -> float: ...


@dataclass(frozen=True)
class RecorderConfig:
    directory: Path = Path("recordings")
    robot: str = DEFAULT_ROBOT
    #: Start a new part when the file reaches this many bytes (0: never).
    rotate_bytes: int = 256 * 1024 * 1024
    #: Start a new part when the part is this old, seconds (0: never).
    rotate_seconds: float = 3600.0
    #: End the chunk and hand it to the OS this long after its first message.
    flush_seconds: float = 0.5
    chunk_size: int = MAX_CHUNK
    compression: Compression = "zstd"
    #: fsync after every flush: survives a power cut too, costs a disk sync each time.
    fsync: bool = False
    #: Samples waiting for the writer thread before new ones are dropped.
    queue_capacity: int = 65536
    #: Write the `viz/scene` Foxglove scene after each tracks message.
    scene: bool = True

    def __post_init__(self) -> None:
        validate_robot(self.robot)
        if not 0 < self.flush_seconds <= 1.0:
            raise RecorderError(f"flush_seconds must be in (0, 1], not {self.flush_seconds}")
        if not 0 < self.chunk_size <= MAX_CHUNK:
            raise RecorderError(f"chunk_size must be in (0, {MAX_CHUNK}], not {self.chunk_size}")
        if self.rotate_bytes < 0 or self.rotate_seconds < 0:
            raise RecorderError("rotate_bytes and rotate_seconds must be >= 0 (0: never)")
        if self.queue_capacity < 1:
            raise RecorderError(f"queue_capacity must be >= 1, not {self.queue_capacity}")


class _Stamped(msgspec.Struct):
    """Just enough of a message to find its header stamp, cheaply."""

    header: _Stamp


class _Stamp(msgspec.Struct):
    stamp: float


_stamp_decoder = msgspec.json.Decoder(_Stamped)


def _publish_ns(payload: bytes, fallback: int) -> int:
    try:
        stamp = _stamp_decoder.decode(payload).header.stamp
    except (msgspec.DecodeError, msgspec.ValidationError):
        return fallback
    if not 0 <= stamp < 1.8e10:  # NaN, negative, or past 2**64 ns: not a usable stamp
        return fallback
    return int(stamp * 1e9)


@dataclass(frozen=True)
class _ChannelKind:
    schema_name: str
    message_encoding: str


def channel_kind(relative: str, encoding: str) -> _ChannelKind:
    """The schema and message encoding of a key's channel (see the module doc)."""
    spec = TOPICS.get(relative)
    if spec is not None:
        return _ChannelKind(spec.type.schema_name, "json")
    mime, _, schema = encoding.partition(";")
    if schema:
        try:
            return _ChannelKind(type_for(schema).schema_name, "json")
        except SchemaError:
            pass
    return _ChannelKind("", "json" if mime in ("application/json", "text/json") else encoding)


class RecordingFile:
    """One MCAP file of a recording: opened exclusively, never overwriting."""

    def __init__(
        self, path: Path, config: RecorderConfig, metadata: dict[str, str], now: float
    ) -> None:
        self.path = path
        self.opened_at = now
        self._fsync = config.fsync
        try:
            self._stream: IO[bytes] = open(path, "xb")  # closed by close()
        except FileExistsError:
            raise RecorderError(f"{path} exists; recordings are never overwritten") from None
        except OSError as exc:
            raise RecorderError(f"cannot create {path}: {exc}") from None
        self.writer = McapWriter(
            self._stream,
            robot=config.robot,
            chunk_size=config.chunk_size,
            compression=config.compression,
            metadata=metadata,
            strict_chunks=True,
        )
        self.messages = 0
        self.unflushed_since: float | None = None

    def write(
        self, relative: str, kind: _ChannelKind, data: bytes, log_ns: int, pub_ns: int, seq: int
    ) -> None:
        self.writer.write_raw(
            relative,
            kind.schema_name,
            data,
            log_time_ns=log_ns,
            publish_time_ns=pub_ns,
            sequence=seq,
            message_encoding=kind.message_encoding,
        )
        self.messages += 1

    def flush(self) -> None:
        self.writer.flush()
        if self._fsync:
            os.fsync(self._stream.fileno())
        self.unflushed_since = None

    def close(self, summary: dict[str, str]) -> None:
        try:
            self.writer.add_metadata(SUMMARY_METADATA, summary)
            self.writer.close()
            self._stream.flush()
            if self._fsync:
                os.fsync(self._stream.fileno())
        finally:
            self._stream.close()

    @property
    def bytes_written(self) -> int:
        return self.writer.bytes_written


class Recording:
    """A named recording: parts rotated by size and age, counters across them.

    Not thread-safe by itself; `Recorder` serialises access. `clock` is wall
    time (seconds, the log times), injectable for tests; `stamps` is the stack's
    time for the header stamps of the recorder's own messages (default: `clock`).
    """

    def __init__(
        self,
        name: str,
        config: RecorderConfig,
        metadata: dict[str, str] | None = None,
        *,
        clock: Any = time.time,
        stamps: Any = None,
    ) -> None:
        if not _NAME.match(name):
            raise RecorderError(f"recording name {name!r}: letters, digits, . _ - only")
        self.name = name
        self.config = config
        self._clock = clock
        self._stamps = stamps or clock
        self._metadata = {**(metadata or {}), "recording": name}
        self.parts: list[Path] = []
        self.sequences: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.queue_drops: dict[str, int] = {}
        self.inbox_drops = 0
        self._drops_written = 0
        self._kinds: dict[str, _ChannelKind] = {}
        self._prefix = f"{config.robot}/"
        self._scene = SceneBuilder() if config.scene else None
        self._scene_schema = schema_data() if config.scene else b""
        config.directory.mkdir(parents=True, exist_ok=True)
        self.file = self._open_part()

    # -- writing ----------------------------------------------------------

    def write(self, sample: Sample) -> None:
        """Record one sample; may rotate first, so it lands in exactly one part."""
        relative = self._relative(sample.key)
        kind = self._kinds.get(relative)
        if kind is None:
            kind = self._kinds[relative] = channel_kind(relative, sample.encoding)
        now = self._clock()
        self.maybe_rotate(now)
        log_ns = max(0, int(sample.received * 1e9))
        seq = self.sequences.get(relative, 0)
        self.file.write(
            relative, kind, sample.payload, log_ns, _publish_ns(sample.payload, log_ns), seq
        )
        self.sequences[relative] = (seq + 1) & _SEQ_MASK
        self.counts[relative] = self.counts.get(relative, 0) + 1
        if self.file.unflushed_since is None:
            self.file.unflushed_since = now
        if self._scene is not None and relative in INPUTS:
            self._draw(relative, sample.payload, log_ns)

    def _draw(self, relative: str, payload: bytes, log_ns: int) -> None:
        """Take a scene input; after tracks, write the scene at their log time."""
        assert self._scene is not None
        try:
            message = decode(payload, TOPICS[relative].type)
        except SchemaError:
            return  # recorded as received above; a bad message is not drawn
        self._scene.update(relative, message)
        if relative == "perception/tracks":
            self.file.writer.write_view(
                SCENE_TOPIC,
                SCHEMA_NAME,
                self._scene_schema,
                self._scene.encode(message.header.stamp),
                log_time_ns=log_ns,
                publish_time_ns=_publish_ns(payload, log_ns),
            )

    def due(self, now: float) -> bool:
        """Whether the chunk in progress has waited its `flush_seconds`."""
        since = self.file.unflushed_since
        return since is not None and now - since >= self.config.flush_seconds

    def tick(self, now: float | None = None) -> None:
        """The timer: record changed drop counts, flush when due, rotate by age."""
        now = self._clock() if now is None else now
        if self.dropped != self._drops_written:
            self._write_drops(now)
        if self.due(now):
            self.file.flush()
        self.maybe_rotate(now)

    def flush(self) -> None:
        if self.dropped != self._drops_written:
            self._write_drops(self._clock())
        self.file.flush()

    def maybe_rotate(self, now: float) -> bool:
        cfg = self.config
        by_size = cfg.rotate_bytes and self.file.bytes_written >= cfg.rotate_bytes
        by_age = cfg.rotate_seconds and now - self.file.opened_at >= cfg.rotate_seconds
        if (by_size or by_age) and self.file.messages:
            self.split()
            return True
        return False

    def split(self) -> Path:
        """Close the current part and open the next; returns the closed one."""
        closed = self.file
        if self.dropped != self._drops_written:
            self._write_drops(self._clock())
        nxt = self._path(len(self.parts))
        closed.close(self._summary(next_part=nxt.name))
        self.file = self._open_part()
        log.info("recording %s: %s closed, %s opened", self.name, closed.path.name, nxt.name)
        return closed.path

    def close(self) -> None:
        if self.dropped != self._drops_written:
            self._write_drops(self._clock())
        self.file.close(self._summary(next_part=""))

    def add_inbox_drops(self, total: int) -> None:
        """The subscription inbox's cumulative drop count, as the service reads it."""
        self.inbox_drops = max(self.inbox_drops, total)

    def drop(self, key: str) -> None:
        relative = self._relative(key)
        self.queue_drops[relative] = self.queue_drops.get(relative, 0) + 1

    @property
    def dropped(self) -> int:
        return self.inbox_drops + sum(self.queue_drops.values())

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    # -- internals --------------------------------------------------------

    def _relative(self, key: str) -> str:
        return key[len(self._prefix) :] if key.startswith(self._prefix) else key

    def _path(self, index: int) -> Path:
        return self.config.directory / f"{self.name}-{index:03d}.mcap"

    def _open_part(self) -> RecordingFile:
        path = self._path(len(self.parts))
        part = RecordingFile(
            path, self.config, {**self._metadata, "part": str(len(self.parts))}, self._clock()
        )
        self.parts.append(path)
        return part

    def _write_drops(self, now: float) -> None:
        self._drops_written = self.dropped
        data: dict[str, int | str] = {
            "total": self.dropped,
            "queue": sum(self.queue_drops.values()),
            "inbox": self.inbox_drops,
        }
        data.update({f"key:{k}"[:256]: n for k, n in sorted(self.queue_drops.items())})
        event = TrialEvent(
            header=Header(stamp=self._stamps(), frame="recorder"), kind=DROPS_KIND, data=data
        )
        sample = _Internal(self._prefix + DROPS_TOPIC, encode(event), now)
        self.write(sample)

    def _summary(self, next_part: str) -> dict[str, str]:
        return {
            "recording": self.name,
            "part": str(len(self.parts) - 1),
            "next_part": next_part,
            "messages": str(self.file.messages),
            "counts": json.dumps(self.counts, sort_keys=True),
            "dropped": str(self.dropped),
            "queue_drops": json.dumps(self.queue_drops, sort_keys=True),
            "inbox_drops": str(self.inbox_drops),
            "closed_at": f"{self._clock():.6f}",
        }


@dataclass(frozen=True)
class _Internal:
    key: str
    payload: bytes
    received: float
    encoding: str = "application/json;telesocial.TrialEvent"


@dataclass
class _Totals:
    received: int = 0
    ignored: int = 0
    write_errors: int = 0
    last_error: str = ""
    closed_parts: list[str] = field(default_factory=list)


class Recorder:
    """A bounded write queue, a writer thread, and start/stop/split/status.

    `offer()` is called by whoever receives samples (the service's subscription
    worker); it never touches the disk. The writer thread drains the queue into
    the current `Recording` and runs its timer, so flushing and rotation also
    happen while no traffic comes.
    """

    def __init__(
        self,
        config: RecorderConfig,
        metadata: dict[str, str] | None = None,
        *,
        clock: Any = time.time,
        stamps: Any = None,
    ) -> None:
        self.config = config
        self._metadata = dict(metadata or {})
        self._clock = clock
        self._stamps = stamps
        self._queue: deque[Sample] = deque()
        lock = threading.Lock()
        self._ready = threading.Condition(lock)  # the writer waits for samples
        self._room = threading.Condition(lock)  # offer() waits for queue room
        # Held while a batch is written or the recording changes: a stop or split
        # never interleaves with a half-written batch.
        self._file_lock = threading.Lock()
        self._recording: Recording | None = None
        self._closed = False
        self._inbox_drops = 0
        self._inbox_base = 0  # the inbox count when this recording started
        self.totals = _Totals()
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    # -- intake -------------------------------------------------------------

    def offer(self, sample: Sample, timeout: float | None = 0.0) -> bool:
        """Queue a sample for writing; False if it was not taken.

        `timeout=0` drops at once on a full queue; a positive or None timeout
        waits for room (the service waits, so that its subscription inbox
        absorbs bursts and counts what it drops). A drop while recording is
        counted per key and written to the file.
        """
        with self._ready:
            if self._closed or self._recording is None:
                self.totals.ignored += 1
                return False
            if len(self._queue) >= self.config.queue_capacity and timeout != 0:
                self._room.wait_for(
                    lambda: len(self._queue) < self.config.queue_capacity or self._closed,
                    timeout,
                )
            if len(self._queue) >= self.config.queue_capacity or self._recording is None:
                if self._recording is not None:
                    self._recording.drop(sample.key)
                return False
            self.totals.received += 1
            self._queue.append(sample)
            if len(self._queue) == 1:
                self._ready.notify()
            return True

    def note_inbox_drops(self, total: int) -> None:
        """Cumulative drops of the subscription inbox in front of `offer()`."""
        self._inbox_drops = total

    # -- control ------------------------------------------------------------

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """The `recorder/control` queryable: {"op": start|stop|split|status, "name"}."""
        op = request.get("op", "status")
        if op == "start":
            name = request.get("name")
            if name is not None and not isinstance(name, str):
                raise RecorderError(f"name must be a string, not {name!r}")
            return self.start(name or None)
        if op == "stop":
            return self.stop()
        if op == "split":
            return self.split()
        if op == "status":
            return self.status()
        raise RecorderError(f"unknown op {op!r}; known: start, stop, split, status")

    def start(self, name: str | None = None) -> dict[str, Any]:
        with self._file_lock:
            if self._recording is not None:
                raise RecorderError(
                    f"already recording {self._recording.name} (the recorder starts one by "
                    "itself unless run with --no-autostart): `record stop` first, or "
                    "`record split` to go on in a new file"
                )
            name = name or time.strftime("rec-%Y%m%dT%H%M%S", time.localtime(self._clock()))
            recording = Recording(
                name, self.config, self._metadata, clock=self._clock, stamps=self._stamps
            )
            recording.add_inbox_drops(0)
            self._inbox_base = self._inbox_drops
            with self._ready:
                self._recording = recording
        log.info("recording %s to %s", name, recording.file.path)
        return self.status()

    def stop(self) -> dict[str, Any]:
        with self._file_lock:
            recording = self._recording
            if recording is None:
                raise RecorderError("not recording")
            with self._ready:
                batch, self._queue = self._queue, deque()
                self._recording = None
                self._room.notify_all()
            self._write(recording, batch)
            recording.add_inbox_drops(self._inbox_drops - self._inbox_base)
            self._close_recording(recording)
            reply = self._describe(recording)
        log.info("recording %s stopped: %d messages", recording.name, recording.message_count)
        return {**reply, "recording": False}

    def split(self) -> dict[str, Any]:
        with self._file_lock:
            if self._recording is None:
                raise RecorderError("not recording")
            self._write(self._recording, self._take())
            closed = self._recording.split()
            return {**self._describe(self._recording), "closed": str(closed)}

    def status(self) -> dict[str, Any]:
        with self._file_lock:
            recording = self._recording
            reply = {"recording": False} if recording is None else self._describe(recording)
        with self._ready:
            queued = len(self._queue)
        return {
            **reply,
            "queued": queued,
            "received": self.totals.received,
            "ignored": self.totals.ignored,
            "write_errors": self.totals.write_errors,
            "last_error": self.totals.last_error,
            "closed_parts": list(self.totals.closed_parts),  # of stopped recordings
        }

    def close(self, timeout: float = 5.0) -> None:
        """Write what is queued, close the file, stop the thread."""
        if self._recording is not None:
            try:
                self.stop()
            except RecorderError:
                pass
        with self._ready:
            self._closed = True
            self._ready.notify_all()
            self._room.notify_all()
        self._thread.join(timeout)

    @property
    def recording(self) -> Recording | None:
        return self._recording

    # -- the writer thread -----------------------------------------------------

    def _run(self) -> None:
        period = min(0.1, self.config.flush_seconds / 4)
        while True:
            with self._ready:
                if not self._queue and not self._closed:
                    self._ready.wait(period)
                if self._closed:
                    return
            with self._file_lock:
                recording = self._recording
                batch = self._take()
                if recording is None:
                    continue
                self._write(recording, batch)
                try:
                    recording.add_inbox_drops(self._inbox_drops - self._inbox_base)
                    recording.tick(self._clock())
                except (OSError, ValueError) as exc:
                    self._failed(recording, exc)

    def _take(self) -> deque[Sample]:
        with self._ready:
            batch, self._queue = self._queue, deque()
            self._room.notify_all()
        return batch

    def _write(self, recording: Recording, batch: deque[Sample]) -> None:
        for sample in batch:
            try:
                recording.write(sample)
            except (SchemaError, ValueError) as exc:
                # One bad sample (a key that is not a valid topic name): count it, go on.
                recording.drop(sample.key)
                self.totals.write_errors += 1
                self.totals.last_error = str(exc)
                log.warning("recording %s: %s: %s", recording.name, sample.key, exc)
            except OSError as exc:
                self._failed(recording, exc)
                return

    def _failed(self, recording: Recording, exc: Exception) -> None:
        """The disk failed us: keep the process up, report it, stop recording."""
        self.totals.write_errors += 1
        self.totals.last_error = f"{type(exc).__name__}: {exc}"
        log.error("recording %s failed, stopped: %s", recording.name, exc)
        with self._ready:
            self._recording = None
        try:
            recording.close()
        except (OSError, ValueError):
            pass

    def _close_recording(self, recording: Recording) -> None:
        recording.close()
        self.totals.closed_parts.extend(
            str(p) for p in recording.parts if str(p) not in self.totals.closed_parts
        )

    def _describe(self, recording: Recording) -> dict[str, Any]:
        return {
            "recording": True,
            "name": recording.name,
            "file": str(recording.file.path),
            "parts": [str(p) for p in recording.parts],
            "bytes": recording.file.bytes_written,
            "messages": recording.message_count,
            "dropped": recording.dropped,
            "counts": dict(recording.counts),
        }
