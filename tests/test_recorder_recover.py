"""Recovery of truncated recordings: exactly the complete chunks, one documented error."""

from __future__ import annotations

import io
import random
from pathlib import Path

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from services.recorder.recording import RecorderConfig, RecorderError, Recording
from services.recorder.recover import RecoveryError, recover
from telesocial.cli import main
from tests.test_recorder import event, official, twist


def chunk_messages(data: bytes) -> list[tuple[int, set[tuple[str, int]]]]:
    """(end offset, {(topic, sequence)}) of every chunk, from the full file's index."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for index in summary.chunk_indexes:
        end = index.chunk_start_offset + index.chunk_length
        body = data[index.chunk_start_offset + 9 : end]  # past opcode and length
        records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
        keys = {(topics[r.channel_id], r.sequence) for r in records if isinstance(r, Message)}
        out.append((end, keys))
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    folder = tmp_path_factory.mktemp("rec")
    rec = Recording("t", RecorderConfig(directory=folder, chunk_size=2 * 1024))
    for i in range(500):
        rec.write(twist(i, 1.0 + i / 100) if i % 4 else event(i, 1.0 + i / 100))
        if i % 100 == 0:
            rec.flush()
    rec.close()
    return rec.parts[0].read_bytes()


def test_1000_random_truncations_recover_exactly_the_complete_chunks(
    recording: bytes, tmp_path: Path
) -> None:
    chunks = chunk_messages(recording)
    assert len(chunks) > 30
    rng = random.Random(7)
    cut_file, out = tmp_path / "cut.mcap", tmp_path / "out.mcap"
    hopeless = 0
    for _ in range(1000):
        cut = rng.randrange(0, len(recording) + 1)
        cut_file.write_bytes(recording[:cut])
        expected = set().union(*(keys for end, keys in chunks if end <= cut))
        try:
            report = recover(cut_file, out)
        except RecoveryError:
            hopeless += 1
            assert cut < 200, cut  # only a file cut inside its magic or header
            continue
        got = {(t, s) for t, s, _ in official(out)}
        assert got == expected, cut
        assert report.messages_kept == len(expected)
        assert report.kept_bytes + report.lost_bytes == cut
    assert hopeless < 20


@pytest.mark.parametrize(
    "data", [b"", b"\x89MCA", b"not an mcap file at all", b"\x89MCAP0\r\n\x01\x05\x00"]
)
def test_hopeless_inputs_raise_only_recovery_error(tmp_path: Path, data: bytes) -> None:
    (tmp_path / "in.mcap").write_bytes(data)
    with pytest.raises(RecoveryError) as info:
        recover(tmp_path / "in.mcap", tmp_path / "out.mcap")
    assert isinstance(info.value, RecorderError)


def test_cli_recover_reports_what_was_kept_and_lost(
    recording: bytes, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "in.mcap").write_bytes(recording[: len(recording) // 2])
    assert main(["recover", str(tmp_path / "in.mcap"), str(tmp_path / "out.mcap")]) == 0
    text = capsys.readouterr().out
    assert "kept" in text and "lost" in text and "chunks" in text
    (tmp_path / "bad.mcap").write_bytes(b"nope")
    assert main(["recover", str(tmp_path / "bad.mcap"), str(tmp_path / "o2.mcap")]) == 1
