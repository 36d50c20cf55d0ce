"""Sustained throughput of the recorder's library path vs the bare mcap Writer.

.venv/bin/python bench/recorder_throughput.py [N]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from schemas.codec import encode
from schemas.messages import Header, Twist
from services.recorder.recording import RecorderConfig, Recording
from telesocial.endpoints import RawSample


def samples(n: int) -> list[RawSample]:
    enc = "application/json;telesocial.Twist"
    return [
        RawSample(
            "robot/pilot/cmd_vel",
            encode(Twist(header=Header(stamp=1e9 + i / 1e3, seq=i), v=0.1, omega=0.0, source="b")),
            enc,
            1e9 + i / 1e3,
        )
        for i in range(n)
    ]


def bare(items: list[RawSample], path: Path) -> float:
    started = time.perf_counter()
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
        writer.start()
        channel = writer.register_channel("robot/pilot/cmd_vel", "json", 0)
        for i, s in enumerate(items):
            t = int(s.received * 1e9)
            writer.add_message(channel, log_time=t, data=s.payload, publish_time=t, sequence=i)
        writer.finish()
    return time.perf_counter() - started


def ours(items: list[RawSample], folder: Path) -> float:
    started = time.perf_counter()
    rec = Recording("bench", RecorderConfig(directory=folder))
    for i, s in enumerate(items):
        rec.write(s)
        if i % 2000 == 0:  # ~1 s of a 2 kHz stream: the timer's flush
            rec.flush()
    rec.close()
    return time.perf_counter() - started


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    items = samples(n)
    mb = sum(len(s.payload) for s in items) / 1e6
    with tempfile.TemporaryDirectory() as tmp:
        for name, run in (
            ("bare mcap Writer", lambda: bare(items, Path(tmp) / "b.mcap")),
            ("recorder library", lambda: ours(items, Path(tmp) / "r")),
        ):
            dt = run()
            print(f"{name:<18} {n / dt:>10.0f} msg/s {mb / dt:>7.1f} MB/s (payload, {n} msgs)")


if __name__ == "__main__":
    main()
