"""The recorder library: chunks, flushing, rotation, drops, control, readers."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from schemas.codec import encode
from schemas.mcap_io import McapReader
from schemas.messages import Header, TrialEvent, Twist
from services.recorder.recording import (
    DROPS_KIND,
    DROPS_TOPIC,
    SUMMARY_METADATA,
    Recorder,
    RecorderConfig,
    RecorderError,
    Recording,
)
from telesocial.endpoints import RawSample
from tests.helpers import wait_for

JS = Path(__file__).parent / "js"
TWIST = "application/json;telesocial.Twist"


class Clock:
    def __init__(self, now: float = 1000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def twist(i: int, t: float, pad: str = "") -> RawSample:
    msg = Twist(header=Header(stamp=t, seq=i), v=0.1, omega=0.0, source="pilot", policy=pad)
    return RawSample("robot/pilot/cmd_vel", encode(msg), TWIST, t)


def event(i: int, t: float) -> RawSample:
    msg = TrialEvent(header=Header(stamp=t, seq=i), kind="mark", data={"i": i})
    return RawSample("robot/trial/event", encode(msg), "application/json", t)


def official(path: Path) -> list[tuple[str, int, int]]:
    """(topic, sequence, header.seq) of every message, by the official mcap reader."""
    with open(path, "rb") as f:
        out = []
        for _, channel, message in make_reader(f).iter_messages():
            seq = json.loads(message.data).get("header", {}).get("seq", -1)
            out.append((channel.topic, message.sequence, seq))
        return out


@pytest.fixture(scope="session")
def node_reader() -> Path:
    """tests/js with @mcap/core installed (npm ci on first use)."""
    npm = shutil.which("npm")
    if npm is None or shutil.which("node") is None:
        pytest.skip("node/npm not on PATH: the independent (@mcap/core) reader cannot run")
    if not (JS / "node_modules" / "@mcap" / "core").is_dir():
        subprocess.run(
            [npm, "ci", "--no-audit", "--no-fund"], cwd=JS, check=True, capture_output=True
        )
    return JS / "read.mjs"


def js_read(reader: Path, path: Path) -> dict:
    done = subprocess.run(
        ["node", str(reader), str(path)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_chunks_are_at_most_64_kib_compressed_and_flushed_on_the_timer(tmp_path: Path) -> None:
    clock = Clock()
    rec = Recording("c", RecorderConfig(directory=tmp_path), clock=clock)
    path = rec.file.path
    rec.write(twist(0, clock.now))
    rec.tick()
    assert rec.file.unflushed_since is not None  # not yet due
    clock.now += 0.5
    rec.tick()  # due: the chunk is ended and in the file, readable by a crash reader
    with McapReader(path) as reader:
        assert reader.truncated and reader.summary()["message_count"] == 1
    for i in range(1, 3000):  # bodies of varied size, up to several KiB
        rec.write(twist(i, clock.now, pad="x" * (i % 250)))
    rec.close()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 5
    for index in summary.chunk_indexes:
        assert index.uncompressed_size <= 64 * 1024
        assert index.compression == "zstd"
        assert index.compressed_size < index.uncompressed_size
    assert [m[1] for m in official(path)] == list(range(3000))


@pytest.mark.parametrize("by", ["size", "duration"])
def test_rotation_splits_at_a_message_boundary(tmp_path: Path, by: str, node_reader: Path) -> None:
    clock = Clock()
    config = (
        RecorderConfig(directory=tmp_path, rotate_bytes=60_000, rotate_seconds=0)
        if by == "size"
        else RecorderConfig(directory=tmp_path, rotate_bytes=0, rotate_seconds=2.0)
    )
    rec = Recording("r", config, clock=clock)
    n = 4000
    for i in range(n):
        clock.now += 0.003
        rec.write(twist(i, clock.now) if i % 2 else event(i, clock.now))
        if i % 100 == 0:
            rec.tick()
    rec.close()
    assert len(rec.parts) >= 3
    seen: list[tuple[str, int, int]] = []
    for part in rec.parts:
        messages = official(part)
        seen += messages
        counts = js_read(node_reader, part)
        assert counts["complete"] and counts["messages"] == counts["indexed"] == len(messages)
        with McapReader(part) as reader:
            meta = {m["name"]: m["data"] for m in reader.summary()["metadata"]}
        assert meta[SUMMARY_METADATA]["messages"] == str(len(messages))
    # Every message once, in order, and the per-key sequence runs on across parts.
    assert sorted(s for _, _, s in seen) == list(range(n))
    for topic in ("robot/pilot/cmd_vel", "robot/trial/event"):
        sequences = [q for t, q, _ in seen if t == topic]
        assert sequences == list(range(n // 2))


def test_untyped_keys_get_a_schemaless_channel_and_known_schemas_are_kept(
    tmp_path: Path,
) -> None:
    rec = Recording("u", RecorderConfig(directory=tmp_path))
    rec.write(RawSample("robot/lab/note", b'{"text": "hi"}', "application/json", 1.0))
    rec.write(RawSample("robot/lab/blob", b"\x00\xff", "zenoh/bytes", 1.0))
    odd = encode(Twist(header=Header(stamp=1.0), v=0.0, omega=0.0, source="lab"))
    rec.write(RawSample("robot/lab/twist", odd, TWIST, 1.0))
    rec.close()
    with open(rec.parts[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    kinds = {
        c.topic: (summary.schemas[c.schema_id].name if c.schema_id else "", c.message_encoding)
        for c in summary.channels.values()
    }
    assert kinds == {
        "robot/lab/note": ("", "json"),
        "robot/lab/blob": ("", "zenoh/bytes"),
        "robot/lab/twist": ("telesocial.Twist", "json"),
    }
    with McapReader(rec.parts[0], errors="skip") as reader:
        assert [m.topic for m in reader.iter()] == ["lab/twist"]
        assert reader.rejected == 2  # untyped: kept in the file, not decodable as types


def test_drops_are_counted_and_written_to_the_file(tmp_path: Path) -> None:
    recorder = Recorder(RecorderConfig(directory=tmp_path, queue_capacity=8))
    recorder.start("d")
    t = time.time()
    taken = sum(recorder.offer(twist(i, t)) for i in range(5000))
    recorder.note_inbox_drops(7)
    assert wait_for(lambda: recorder.status()["queued"] == 0)
    time.sleep(0.7)  # a timer tick writes the drop record
    reply = recorder.stop()
    recorder.close()
    dropped = 5000 - taken
    assert dropped > 0 and reply["dropped"] == dropped + 7
    messages = list(McapReader(reply["parts"][0]).iter())
    assert sum(m.topic == "pilot/cmd_vel" for m in messages) == taken
    drops = [m.message for m in messages if m.topic == DROPS_TOPIC]
    assert drops and all(d.kind == DROPS_KIND for d in drops)
    assert drops[-1].data["total"] == dropped + 7
    assert drops[-1].data["key:pilot/cmd_vel"] == dropped
    assert drops[-1].data["inbox"] == 7


def test_control_start_split_stop_status_and_errors(tmp_path: Path) -> None:
    recorder = Recorder(RecorderConfig(directory=tmp_path))
    try:
        assert recorder.control({"op": "status"})["recording"] is False
        assert recorder.offer(twist(0, 1.0)) is False  # not recording: ignored
        with pytest.raises(RecorderError, match="not recording"):
            recorder.control({"op": "stop"})
        started = recorder.control({"op": "start", "name": "trial-1"})
        assert started["file"].endswith("trial-1-000.mcap")
        with pytest.raises(RecorderError, match="already recording"):
            recorder.control({"op": "start"})
        for i in range(10):
            recorder.offer(twist(i, 1.0 + i))
        assert wait_for(lambda: recorder.status()["messages"] == 10)
        split = recorder.control({"op": "split"})
        assert split["closed"].endswith("-000.mcap") and split["file"].endswith("-001.mcap")
        recorder.offer(event(10, 20.0))
        stopped = recorder.control({"op": "stop"})
        assert stopped["messages"] == 11 and len(stopped["parts"]) == 2
        with pytest.raises(RecorderError, match="unknown op"):
            recorder.control({"op": "rewind"})
        with pytest.raises(RecorderError, match="never overwritten"):
            recorder.control({"op": "start", "name": "trial-1"})
        with pytest.raises(RecorderError, match="name"):
            recorder.control({"op": "start", "name": "../etc"})
    finally:
        recorder.close()


def test_lz4_and_zstd_files_read_by_the_independent_reader(
    tmp_path: Path, node_reader: Path
) -> None:
    for compression in ("lz4", "zstd"):
        config = RecorderConfig(directory=tmp_path / compression, compression=compression)
        rec = Recording("j", config)
        for i in range(2000):
            rec.write(twist(i, 1.0 + i / 100) if i % 3 else event(i, 1.0 + i / 100))
        rec.close()
        counts = js_read(node_reader, rec.parts[0])
        assert counts == {
            "topics": {"robot/pilot/cmd_vel": 1333, "robot/trial/event": 667},
            "messages": 2000,
            "complete": True,
            "indexed": 2000,
        }
        assert len(official(rec.parts[0])) == 2000
