"""MCAP I/O: round trips, ordering, filters, the official reader, streams, bad records."""

from __future__ import annotations

import io
import json
import os
import random
import threading
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from schemas.codec import encode, json_schema
from schemas.errors import SchemaError
from schemas.mcap_io import (
    METADATA_NAME,
    PROFILE,
    McapReader,
    McapWriter,
    RecordedMessage,
    read_by_topic,
    read_messages,
    rejections_line,
    summarize,
)
from schemas.messages import Header, Message, Odometry, TrialEvent, Twist
from schemas.topics import TOPICS
from tests.strategies import message_strategy, random_message


def odom(stamp: float, x: float = 0.0) -> Odometry:
    return Odometry(header=Header(stamp=stamp), x=x, y=0.0, theta=0.0)


def twist(stamp: float, v: float = 0.1) -> Twist:
    return Twist(header=Header(stamp=stamp), v=v, omega=0.0, source="pilot")


def sample_recording(count: int, seed: int = 0) -> list[tuple[str, Message]]:
    """`count` messages spread over every topic of the table, with unique stamps."""
    rng = random.Random(seed)
    names = list(TOPICS)
    out = []
    for i in range(count):
        name = names[i % len(names)]
        message = random_message(TOPICS[name].type, rng)
        message.header.stamp = 100.0 + i * 0.01
        out.append((name, message))
    return out


def write_bytes(messages: list[tuple[str, Message]], **kwargs) -> bytes:
    buf = io.BytesIO()
    with McapWriter(buf, **kwargs) as writer:
        for name, message in messages:
            writer.write(name, message)
    return buf.getvalue()


class WriteOnlyPipe(io.RawIOBase):
    """A stream that cannot seek or tell, like a socket or stdout."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def tell(self) -> int:
        raise io.UnsupportedOperation("tell")

    def write(self, data) -> int:  # type: ignore[override]
        # Like a socket, take at most 1000 bytes a call: the writer must cope.
        taken = bytes(data[:1000])
        self.chunks.append(taken)
        return len(taken)


class ReadOnlyPipe(io.RawIOBase):
    """A stream to read that cannot seek."""

    def __init__(self, data: bytes) -> None:
        self._data = io.BytesIO(data)

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readinto(self, buffer) -> int:  # type: ignore[override]
        chunk = self._data.read(min(len(buffer), 777))
        buffer[: len(chunk)] = chunk
        return len(chunk)


# --- round trip -----------------------------------------------------------------------------


def test_round_trip_of_many_messages_over_every_topic(tmp_path: Path) -> None:
    per_topic = 40
    messages = sample_recording(per_topic * len(TOPICS))
    path = tmp_path / "run.mcap"
    with McapWriter(path, chunk_size=4096) as writer:
        for name, message in messages:
            writer.write(name, message)
        assert writer.message_count == per_topic * len(TOPICS)
        assert writer.counts == {name: per_topic for name in TOPICS}
    read = list(read_messages(path))
    assert [(r.topic, r.message) for r in read] == messages
    assert all(r.key == f"robot/{r.topic}" for r in read)
    assert all(r.log_time == r.publish_time == r.message.header.stamp for r in read)
    by_topic = read_by_topic(str(path))
    assert set(by_topic) == set(TOPICS)
    assert [r.sequence for r in by_topic["base/odom"]] == list(range(40))


_pairs = st.sampled_from(list(TOPICS)).flatmap(
    lambda name: st.tuples(
        st.just(name),
        message_strategy(
            TOPICS[name].type,
            header=message_strategy(Header, stamp=st.floats(0, 1e6, allow_nan=False)),
        ),
    )
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_pairs, max_size=30), st.sampled_from(["zstd", "lz4", "none"]))
def test_any_messages_round_trip_in_log_time_order(
    pairs: list[tuple[str, Message]], compression: str
) -> None:
    data = write_bytes(pairs, chunk_size=512, compression=compression)  # type: ignore[arg-type]
    read = list(read_messages(io.BytesIO(data)))
    stamps = [r.log_time for r in read]
    assert stamps == sorted(stamps)
    # Ties keep write order; sort the input the same way to compare.
    expected = sorted(pairs, key=lambda p: round(p[1].header.stamp * 1e9))
    assert [(r.topic, r.message) for r in read] == expected


def test_log_time_order_across_channels_written_out_of_order() -> None:
    rng = random.Random(7)
    stamps = [i * 0.5 for i in range(300)]
    rng.shuffle(stamps)
    buf = io.BytesIO()
    with McapWriter(buf, chunk_size=256) as writer:  # many chunks, overlapping in time
        for i, stamp in enumerate(stamps):
            writer.write(["base/odom", "pilot/cmd_vel", "trial/event"][i % 3], make(i, stamp))
    read = list(read_messages(io.BytesIO(buf.getvalue())))
    assert [r.log_time for r in read] == sorted(stamps)
    assert len({r.topic for r in read}) == 3
    # The same order from a stream that cannot seek (scanned, then sorted).
    streamed = list(read_messages(ReadOnlyPipe(buf.getvalue())))  # type: ignore[arg-type]
    assert [(r.topic, r.message) for r in streamed] == [(r.topic, r.message) for r in read]


def make(i: int, stamp: float) -> Message:
    kind = i % 3
    if kind == 0:
        return odom(stamp, x=i)
    if kind == 1:
        return twist(stamp)
    return TrialEvent(header=Header(stamp=stamp), kind="note", data={"i": i})


def test_explicit_times_and_sequence_override_the_defaults() -> None:
    buf = io.BytesIO()
    with McapWriter(buf) as writer:
        writer.write("base/odom", odom(5.0), log_time=1.25, publish_time=1.0, sequence=42)
        writer.write("base/odom", odom(6.0))
    first, second = read_messages(io.BytesIO(buf.getvalue()))
    assert (first.log_time, first.publish_time, first.sequence) == (1.25, 1.0, 42)
    assert first.message.header.stamp == 5.0
    assert (second.log_time, second.publish_time, second.sequence) == (6.0, 6.0, 1)


# --- filters --------------------------------------------------------------------------------


#: Ten messages of every topic in the table, whatever it holds.
PER_TOPIC = 10


@pytest.fixture(scope="module")
def recording() -> bytes:
    return write_bytes(sample_recording(PER_TOPIC * len(TOPICS)), chunk_size=1024)


def test_topic_filter_uses_relative_names(recording: bytes) -> None:
    wanted = {"base/odom", "perception/tracks"}
    read = list(read_messages(io.BytesIO(recording), wanted))
    assert {r.topic for r in read} == wanted
    assert len(read) == 2 * PER_TOPIC
    assert [r.topic for r in read_messages(io.BytesIO(recording), "base/odom")] == [
        "base/odom"
    ] * PER_TOPIC
    assert list(read_messages(io.BytesIO(recording), ["no/such"])) == []
    # A full key is not a relative name.
    assert list(read_messages(io.BytesIO(recording), ["robot/base/odom"])) == []


def test_topic_filter_on_a_stream_that_cannot_seek(recording: bytes) -> None:
    read = list(read_messages(ReadOnlyPipe(recording), ["sim/truth"]))  # type: ignore[arg-type]
    assert [r.topic for r in read] == ["sim/truth"] * PER_TOPIC


def test_start_is_inclusive_and_end_exclusive(recording: bytes) -> None:
    all_times = [r.log_time for r in read_messages(io.BytesIO(recording))]
    start, end = all_times[20], all_times[60]
    read = list(read_messages(io.BytesIO(recording), start=start, end=end))
    assert [r.log_time for r in read] == all_times[20:60]
    assert len(list(read_messages(io.BytesIO(recording), start=all_times[-1]))) == 1
    assert list(read_messages(io.BytesIO(recording), end=all_times[0])) == []
    with pytest.raises(ValueError, match="before start"):
        list(read_messages(io.BytesIO(recording), start=2.0, end=1.0))


def two_robot_file() -> bytes:
    """A file from another tool: two robots, no "key" metadata on the channels."""
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start()
    schema = writer.register_schema(
        "telesocial.Odometry", "jsonschema", json.dumps(json_schema(Odometry)).encode()
    )
    for robot_index, robot in enumerate(("r1", "r2")):
        channel = writer.register_channel(f"{robot}/base/odom", "json", schema)
        for i in range(5):
            ns = (i * 2 + robot_index) * 10**9
            writer.add_message(channel, ns, encode(odom(ns / 1e9, x=robot_index)), ns, i)
    writer.finish()
    return buf.getvalue()


def test_robot_filter_and_channels_without_key_metadata() -> None:
    data = two_robot_file()
    both = list(read_messages(io.BytesIO(data)))
    assert [r.log_time for r in both] == [float(i) for i in range(10)]
    assert {r.topic for r in both} == {"base/odom"}
    r2 = list(read_messages(io.BytesIO(data), ["base/odom"], robot="r2"))
    assert [r.key for r in r2] == ["r2/base/odom"] * 5
    assert all(r.message.x == 1 for r in r2)
    assert list(read_messages(io.BytesIO(data), robot="r3")) == []
    with pytest.raises(ValueError, match="several robots"):
        read_by_topic(io.BytesIO(data))
    assert len(read_by_topic(io.BytesIO(data), robot="r1")["base/odom"]) == 5


def test_writer_robot_prefix_and_full_keys() -> None:
    buf = io.BytesIO()
    with McapWriter(buf, robot="r9") as writer:
        writer.write("base/odom", odom(1.0))
        writer.write("r9/base/odom", odom(2.0))  # already a full key: kept
        assert writer.counts == {"base/odom": 2}
    read = list(read_messages(io.BytesIO(buf.getvalue()), robot="r9"))
    assert [(r.topic, r.key) for r in read] == [("base/odom", "r9/base/odom")] * 2
    with pytest.raises(ValueError):
        McapWriter(io.BytesIO(), robot="a/b")


# --- the official reader --------------------------------------------------------------------


def test_official_reader_sees_profile_channels_and_json_schemas(recording: bytes) -> None:
    reader = make_reader(io.BytesIO(recording))
    assert reader.get_header().profile == PROFILE
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == PER_TOPIC * len(TOPICS)
    assert len(summary.channels) == len(TOPICS)
    assert len(summary.schemas) == len({t.type for t in TOPICS.values()})  # one per type
    for channel in summary.channels.values():
        name = channel.metadata["key"]
        assert channel.topic == f"robot/{name}"
        assert channel.message_encoding == "json"
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        assert schema.name == TOPICS[name].type.schema_name
        assert json.loads(schema.data) == json_schema(TOPICS[name].type)
    count = 0
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    for schema, channel, message in make_reader(io.BytesIO(recording)).iter_messages():
        assert schema is not None
        if schema.id not in validators:
            validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        # What a generic tool like Foxglove does: plain JSON checked by the JSON Schema.
        validators[schema.id].validate(json.loads(message.data))
        assert channel.topic.startswith("robot/")
        count += 1
    assert count == PER_TOPIC * len(TOPICS)
    metadata = list(make_reader(io.BytesIO(recording)).iter_metadata())
    assert [m.name for m in metadata] == [METADATA_NAME]
    assert metadata[0].metadata["robot"] == "robot"


@pytest.mark.parametrize(
    ("compression", "stored"), [("zstd", "zstd"), ("lz4", "lz4"), ("none", "")]
)
def test_compression(compression: str, stored: str) -> None:
    messages = sample_recording(200)
    data = write_bytes(messages, compression=compression, chunk_size=2048)  # type: ignore[arg-type]
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 1
    assert {c.compression for c in summary.chunk_indexes} == {stored}
    assert [(r.topic, r.message) for r in read_messages(io.BytesIO(data))] == messages


def test_bad_compression_and_chunk_size_fail_at_construction() -> None:
    with pytest.raises(ValueError, match="compression"):
        McapWriter(io.BytesIO(), compression="gzip")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="chunk_size"):
        McapWriter(io.BytesIO(), chunk_size=0)


# --- streams --------------------------------------------------------------------------------


def test_write_to_a_non_seekable_stream() -> None:
    pipe = WriteOnlyPipe()
    messages = sample_recording(120)
    with McapWriter(pipe, chunk_size=1024) as writer:  # type: ignore[arg-type]
        for name, message in messages:
            writer.write(name, message)
        writer.add_metadata("trial", {"id": "7"})
    assert not pipe.closed  # the caller's stream stays open
    data = b"".join(pipe.chunks)
    assert writer.bytes_written == len(data)
    # Seekable reading uses the summary and indexes: their offsets must be right.
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 120
    assert [(r.topic, r.message) for r in read_messages(io.BytesIO(data))] == messages
    assert [m.name for m in reader.iter_metadata()] == [METADATA_NAME, "trial"]


def test_write_through_an_os_pipe_and_read_from_one() -> None:
    messages = sample_recording(300)
    read_fd, write_fd = os.pipe()
    received: list[bytes] = []
    drain = threading.Thread(target=lambda: received.append(os.fdopen(read_fd, "rb").read()))
    drain.start()
    with os.fdopen(write_fd, "wb") as out, McapWriter(out) as writer:
        for name, message in messages:
            writer.write(name, message)
    drain.join(timeout=10)
    data = received[0]
    assert [(r.topic, r.message) for r in read_messages(io.BytesIO(data))] == messages

    read_fd, write_fd = os.pipe()
    feeder = threading.Thread(target=lambda: _feed(write_fd, data))
    feeder.start()
    with os.fdopen(read_fd, "rb") as stream:
        streamed = [(r.topic, r.message) for r in read_messages(stream)]
    feeder.join(timeout=10)
    assert streamed == messages


def _feed(fd: int, data: bytes) -> None:
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def test_paths_as_str_and_pathlike(tmp_path: Path) -> None:
    for path in (str(tmp_path / "a.mcap"), tmp_path / "b.mcap"):
        with McapWriter(path) as writer:
            writer.write("base/odom", odom(1.0))
        assert [r.message for r in read_messages(path)] == [odom(1.0)]


def test_flush_makes_a_crashed_recording_readable() -> None:
    buf = io.BytesIO()
    writer = McapWriter(buf, chunk_size=1 << 20)
    for i in range(50):
        writer.write("base/odom", odom(i * 0.1, x=i))
    writer.flush()
    writer.write("base/odom", odom(99.0))  # still in the open chunk at the "crash"
    crashed = buf.getvalue()
    with McapReader(io.BytesIO(crashed)) as reader:
        read = list(reader.iter())
        assert reader.truncated
        assert reader.summary()["truncated"]
    assert [r.message.x for r in read] == list(range(50))
    # A tail torn in the middle of a chunk loses that chunk only.
    before = writer.bytes_written
    for i in range(50, 60):
        writer.write("base/odom", odom(i * 0.1, x=i))
    writer.flush()
    torn = buf.getvalue()[: before + 60]  # inside the chunk's compressed data
    assert [r.message.x for r in read_messages(io.BytesIO(torn))] == list(range(50))
    writer.close()
    with McapReader(io.BytesIO(buf.getvalue())) as reader:
        assert len(list(reader.iter())) == 61
        assert not reader.truncated


def test_writer_closes_the_file_when_the_block_raises(tmp_path: Path) -> None:
    path = tmp_path / "boom.mcap"
    with pytest.raises(RuntimeError), McapWriter(path) as writer:
        writer.write("base/odom", odom(1.0))
        raise RuntimeError("boom")
    assert writer.closed
    assert len(list(read_messages(path))) == 1
    with pytest.raises(ValueError, match="closed"):
        writer.write("base/odom", odom(2.0))
    writer.close()  # twice is fine


def test_writes_from_several_threads() -> None:
    buf = io.BytesIO()
    with McapWriter(buf, chunk_size=512) as writer:

        def work(offset: int) -> None:
            for i in range(200):
                writer.write("base/odom", odom(offset + i * 1e-3, x=offset))
                if i % 50 == 0:
                    writer.flush()

        threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert writer.message_count == 800
    read = list(read_messages(io.BytesIO(buf.getvalue())))
    assert len(read) == 800
    assert sorted(r.sequence for r in read) == list(range(800))


# --- write_raw ------------------------------------------------------------------------------


def test_write_raw_records_the_bytes_as_received() -> None:
    raw = b'{"header":{"stamp":2.5,"seq":3},"v":0.2,"omega":0.1,"source":"pilot"}'
    buf = io.BytesIO()
    with McapWriter(buf) as writer:
        writer.write_raw(
            "robot/pilot/cmd_vel",
            "telesocial.Twist",
            raw,
            log_time_ns=2_600_000_000,
            publish_time_ns=2_500_000_000,
            sequence=3,
        )
        writer.write_raw(
            "pilot/cmd_vel", "telesocial.Twist", raw, log_time_ns=1, publish_time_ns=1, sequence=4
        )
        assert writer.counts == {"pilot/cmd_vel": 2}
    records = list(make_reader(io.BytesIO(buf.getvalue())).iter_messages())
    assert [m.data for _, _, m in records] == [raw, raw]
    last = list(read_messages(io.BytesIO(buf.getvalue())))[-1]
    assert last == RecordedMessage(
        topic="pilot/cmd_vel",
        key="robot/pilot/cmd_vel",
        message=Twist(header=Header(stamp=2.5, seq=3), v=0.2, omega=0.1, source="pilot"),
        log_time=2.6,
        publish_time=2.5,
        sequence=3,
    )


def test_write_raw_rejects_unknown_schemas_and_bad_times() -> None:
    writer = McapWriter(io.BytesIO())
    ok = {"log_time_ns": 1, "publish_time_ns": 1, "sequence": 0}
    with pytest.raises(SchemaError, match="unknown schema"):
        writer.write_raw("x/y", "telesocial.Nope", b"{}", **ok)
    for bad in (
        {**ok, "log_time_ns": -1},
        {**ok, "publish_time_ns": 2**64},
        {**ok, "log_time_ns": 1.5},
        {**ok, "sequence": 2**32},
    ):
        with pytest.raises(ValueError):
            writer.write_raw("x/y", "telesocial.Twist", b"{}", **bad)  # type: ignore[arg-type]
    with pytest.raises(SchemaError, match=r"carries telesocial\.Twist"):
        writer.write_raw("base/cmd_vel", "telesocial.Tracks", b"{}", **ok)
    writer.close()


# --- bad values and bad records -------------------------------------------------------------


def test_write_validates_the_message_and_its_times() -> None:
    writer = McapWriter(io.BytesIO())
    with pytest.raises(SchemaError, match="`v`"):
        writer.write("pilot/cmd_vel", twist(1.0, v=float("nan")))
    with pytest.raises(SchemaError, match=r"header\.stamp"):
        writer.write("pilot/cmd_vel", twist(1e12))  # a valid stamp, past MCAP's 2**64 ns
    with pytest.raises(ValueError, match="log_time"):
        writer.write("pilot/cmd_vel", twist(1.0), log_time=-1.0)
    with pytest.raises(ValueError, match="sequence"):
        writer.write("pilot/cmd_vel", twist(1.0), sequence=-1)
    with pytest.raises(ValueError, match="topic"):
        writer.write("/pilot/cmd_vel", twist(1.0))
    assert writer.message_count == 0
    writer.close()


def test_channel_type_mismatch_raises() -> None:
    writer = McapWriter(io.BytesIO())
    writer.write("custom/thing", twist(1.0))
    with pytest.raises(SchemaError, match=r"already carries telesocial\.Twist"):
        writer.write("custom/thing", odom(2.0))
    with pytest.raises(SchemaError, match=r"carries telesocial\.Tracks"):
        writer.write("perception/tracks", odom(2.0))  # the topic table says Tracks
    assert writer.counts == {"custom/thing": 1}
    writer.close()


def recording_with_bad_records() -> bytes:
    buf = io.BytesIO()
    with McapWriter(buf) as writer:
        for i in range(10):
            writer.write("base/odom", odom(float(i), x=i))
        bad = [b"not json", b'{"header":{"stamp":-1},"x":0,"y":0,"theta":0}', b'{"header":{}}']
        for i, data in enumerate(bad):
            writer.write_raw(
                "base/odom",
                "telesocial.Odometry",
                data,
                log_time_ns=(3 + 2 * i) * 10**9 + 500_000_000,
                publish_time_ns=0,
                sequence=100 + i,
            )
    return buf.getvalue()


def test_a_bad_record_raises_naming_topic_log_time_and_field() -> None:
    data = recording_with_bad_records()
    seen: list[RecordedMessage] = []
    with pytest.raises(SchemaError) as caught:
        seen.extend(read_messages(io.BytesIO(data), errors="raise"))
    assert len(seen) == 4  # everything before the first bad record, at 3.5 s
    text = str(caught.value)
    assert "robot/base/odom" in text and "3.500000000 s" in text
    assert caught.value.type_name == "telesocial.Odometry"
    # The second bad record names its field.
    with pytest.raises(SchemaError) as caught:
        list(read_messages(io.BytesIO(data), start=4.0, errors="raise"))
    assert caught.value.field == "header.stamp"
    assert "5.500000000 s" in str(caught.value)


def test_skip_drops_bad_records_and_counts_them() -> None:
    with McapReader(io.BytesIO(recording_with_bad_records())) as reader:  # skip: the default
        read = list(reader.iter())
        assert [r.message.x for r in read] == list(range(10))
        assert reader.rejected == 3
        assert reader.rejected_by_topic == {"base/odom": 3}
        assert reader.last_error is not None and reader.last_error.field == "x"
        # A second pass counts again: the counter is per reader, over all its passes.
        assert len(list(reader.iter(start=5.0))) == 5
        assert reader.rejected == 5
    stream = read_messages(io.BytesIO(recording_with_bad_records()))
    assert len(list(stream)) == 10
    assert stream.rejected_by_topic == {"base/odom": 3}
    by_topic = read_by_topic(io.BytesIO(recording_with_bad_records()))
    assert len(by_topic["base/odom"]) == 10
    assert by_topic.rejected_by_topic == {"base/odom": 3}
    assert rejections_line(by_topic.rejected_by_topic) == (
        "skipped 3 undecodable messages (base/odom 3); --strict fails"
    )
    assert rejections_line({}) == "no undecodable messages"
    with pytest.raises(ValueError, match="errors"):
        McapReader(io.BytesIO(recording_with_bad_records()), errors="ignore")  # type: ignore[arg-type]


def test_channels_a_telesocial_type_cannot_decode() -> None:
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start()
    unknown = writer.register_schema("other.Thing", "jsonschema", b"{}")
    no_schema = writer.register_channel("robot/raw/json", "json", 0)
    cbor = writer.register_channel("robot/other/cbor", "cbor", unknown)
    other = writer.register_channel("robot/other/thing", "json", unknown)
    for i, channel in enumerate((no_schema, cbor, other)):
        writer.add_message(channel, i, b"{}", i)
    writer.finish()
    data = buf.getvalue()
    with pytest.raises(SchemaError, match="has no schema"):
        list(read_messages(io.BytesIO(data), errors="raise"))
    with pytest.raises(SchemaError, match="not json"):
        list(read_messages(io.BytesIO(data), ["other/cbor"], errors="raise"))
    with pytest.raises(SchemaError, match="unknown schema"):
        list(read_messages(io.BytesIO(data), ["other/thing"], errors="raise"))
    with McapReader(io.BytesIO(data)) as reader:
        assert list(reader.iter()) == []
        assert reader.rejected == 3


def test_not_an_mcap_file_fails_on_open(tmp_path: Path) -> None:
    path = tmp_path / "not.mcap"
    path.write_bytes(b"hello, this is not mcap")
    with pytest.raises(Exception, match="magic"):
        McapReader(path)


# --- summary --------------------------------------------------------------------------------


def test_summarize_counts_schemas_times_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with McapWriter(path, metadata={"task": "following", "robot": "ignored"}) as writer:
        for i in range(10):
            writer.write("base/odom", odom(1.0 + i))
        writer.write("pilot/cmd_vel", twist(0.5))
        writer.write("pilot/cmd_vel", twist(20.0))
        writer.add_metadata("policy", {"name": "dbsoc", "artifact": "abc123"})
    summary = summarize(path)
    assert summary["profile"] == PROFILE
    assert summary["message_count"] == 12
    assert (summary["start"], summary["end"]) == (0.5, 20.0)
    assert summary["topics"]["robot/base/odom"] == {
        "topic": "base/odom",
        "robot": "robot",
        "schema": "telesocial.Odometry",
        "message_encoding": "json",
        "count": 10,
        "first": 1.0,
        "last": 10.0,
    }
    assert summary["topics"]["robot/pilot/cmd_vel"]["count"] == 2
    assert summary["metadata"] == [
        {"name": METADATA_NAME, "data": {"task": "following", "robot": "robot"}},
        {"name": "policy", "data": {"name": "dbsoc", "artifact": "abc123"}},
    ]
    assert summary["truncated"] is False
    # The same from a stream that cannot seek.
    streamed = summarize(ReadOnlyPipe(path.read_bytes()))  # type: ignore[arg-type]
    assert streamed == summary
    json.dumps(summary)  # plain data, ready for a report


def test_add_metadata_wants_str_to_str() -> None:
    writer = McapWriter(io.BytesIO())
    with pytest.raises(ValueError, match="str"):
        writer.add_metadata("bad", {"n": 1})  # type: ignore[dict-item]
    writer.close()


def test_reader_reads_a_file_several_times(tmp_path: Path) -> None:
    path = tmp_path / "again.mcap"
    with McapWriter(path) as writer:
        for i in range(5):
            writer.write("base/odom", odom(float(i)))
    with McapReader(path) as reader:
        assert len(list(reader.iter())) == 5
        assert len(list(reader.iter(["base/odom"], start=2.0))) == 3
        assert reader.summary()["message_count"] == 5
        assert [c.topic for c in reader.channels] == ["robot/base/odom"]


def test_a_lockstep_run_reads_back_as_its_own_bytes_and_as_training_data(
    tmp_path: Path,
) -> None:
    """A real lockstep run's file: our reader gives what the official reader sees, and
    the dataset pairs each frame with the label of the same tick."""
    from evaluation.lockstep import LockstepRunner
    from services.policy.dataset import load_dataset

    path = tmp_path / "demo.mcap"
    with McapWriter(path, metadata={"task": "follow"}) as writer:
        LockstepRunner("follow", seed=1, writer=writer).run(30)
    raw: dict[str, list[dict]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            raw.setdefault(channel.topic.split("/", 1)[1], []).append(json.loads(message.data))
    topics = read_by_topic(path, ["perception/tracks", "pilot/cmd_vel"])
    for name in ("perception/tracks", "pilot/cmd_vel"):
        assert len(topics[name]) == len(raw[name]) == 30, name
        assert [json.loads(encode(m.message)) for m in topics[name]] == raw[name], name
    stamps = [m.message.header.stamp for m in topics["perception/tracks"]]
    assert stamps == [m.message.header.stamp for m in topics["pilot/cmd_vel"]]
    assert stamps == pytest.approx([0.1 * k for k in range(30)])
    assert any(m.message.tracks for m in topics["perception/tracks"])  # people were seen
    (episode,) = load_dataset([path]).episodes
    assert len(episode) == 30
    labels = [(m.message.v, m.message.omega) for m in topics["pilot/cmd_vel"]]
    assert (episode.actions == np.asarray(labels, dtype=np.float32)).all()
    assert [t.header.stamp for t in episode.tracks] == stamps


def test_an_empty_recording_reads_as_empty(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    McapWriter(path).close()
    assert list(read_messages(path)) == []
    summary = summarize(path)
    assert (summary["message_count"], summary["start"], summary["topics"]) == (0, None, {})
    assert not summary["truncated"]
    assert summary["metadata"] == [{"name": METADATA_NAME, "data": {"robot": "robot"}}]


def test_read_messages_opens_the_source_at_the_call(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_messages(tmp_path / "missing.mcap")
    path = tmp_path / "one.mcap"
    with McapWriter(path) as writer:
        writer.write("base/odom", odom(1.0))
    with pytest.raises(ValueError, match="before start"):
        read_messages(path, start=2.0, end=1.0)
