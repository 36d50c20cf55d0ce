"""The recorder service for real: a subprocess on a Zenoh router, kill -9, 10^5 messages."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from schemas import Header, Twist
from schemas.mcap_io import McapReader
from services.recorder.recover import recover
from telesocial.cli import main
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import wait_for

ROOT = Path(__file__).resolve().parents[1]


def start_recorder(router: str, folder: Path, *extra: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "services.recorder", "--connect", router, "--robot", "testbot"]
    return subprocess.Popen(
        [*cmd, "--dir", str(folder), "--log-level", "WARNING", *extra],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        cwd=ROOT,
    )


def recording_status(node: Node) -> dict:
    replies = node.query("recorder/control", {"op": "status"}, timeout=0.5)
    return replies[0].data if replies else {}


def publish(node: Node, n: int, v: float = 0.1) -> None:
    node.publish(
        "pilot/cmd_vel", Twist(header=Header(stamp=time.time(), seq=n), v=v, omega=0.0, source="t")
    )


def seqs(path: Path) -> list[int]:
    with McapReader(path) as reader:
        return [m.message.header.seq for m in reader.iter(["pilot/cmd_vel"])]


def test_kill_9_twenty_times_loses_nothing_older_than_1_s(router: str, tmp_path: Path) -> None:
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    rng = random.Random(3)
    worst = 0.0
    with Node("driver", args, handle_signals=False, announce=False, open_timeout=5) as driver:
        for round_ in range(20):
            folder = tmp_path / f"r{round_}"
            proc = start_recorder(router, folder, "--name", "k")
            try:
                assert wait_for(lambda: recording_status(driver).get("recording"), 20, 0.05)
                sent: list[tuple[int, float]] = []
                kill_at = time.monotonic() + rng.uniform(1.2, 2.0)
                n = driver.publisher("pilot/cmd_vel").seq
                while time.monotonic() < kill_at:  # ~200 Hz
                    publish(driver, n)
                    sent.append((n, time.monotonic()))
                    n += 1
                    time.sleep(0.005)
                proc.send_signal(signal.SIGKILL)
                killed = time.monotonic()
                proc.wait(10)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            report = recover(folder / "k-000.mcap", folder / "out.mcap")
            got = set(seqs(folder / "out.mcap"))
            old = {s for s, t in sent if killed - t > 1.0}
            missing = old - got
            assert not missing, (round_, sorted(missing)[:10], report.text())
            lost = [killed - t for s, t in sent if s not in got]
            worst = max([worst, *lost])
    print(f"\nkill -9 x20: the oldest message lost was sent {worst:.3f} s before the kill")


def test_100k_numbered_messages_are_each_recorded_once_or_counted_as_dropped(
    router: str, tmp_path: Path, capsys
) -> None:
    # Sent as fast as up to 4 kHz allows; the drop branch itself is exercised
    # deterministically in test_recorder.py (a full queue), here it must add up.
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    total = 100_000
    proc = start_recorder(router, tmp_path, "--name", "big", "--rotate-size", "0.5")
    try:
        with Node("driver", args, handle_signals=False, announce=False, open_timeout=5) as driver:
            assert wait_for(lambda: recording_status(driver).get("recording"), 20, 0.05)
            first = driver.publisher("pilot/cmd_vel").seq
            started = time.monotonic()
            for i in range(total):
                publish(driver, first + i)
                if i % 100 == 99:  # pace at ~4 kHz
                    ahead = started + (i + 1) / 4000 - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
            rate = total / (time.monotonic() - started)

            def accounted() -> bool:
                # Each message either in the file or in the drop count; the file's
                # message count alone also holds the drop records, so it is not this.
                status = recording_status(driver)
                recorded = status.get("counts", {}).get("pilot/cmd_vel", 0)
                return recorded + status.get("dropped", 0) >= total

            assert wait_for(accounted, 60, 0.2)
            connect = ["--connect", router, "--robot", "testbot", "--open-timeout", "5"]
            assert main(["record", "stop", *connect]) == 0
            assert main(["record", "stop", *connect]) == 1  # not recording: an error reply
            stopped = capsys.readouterr().out
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    parts = sorted(tmp_path.glob("big-*.mcap"))
    assert len(parts) >= 2, stopped
    got: list[int] = []
    dropped = 0
    for part in parts:
        got += seqs(part)
        with McapReader(part) as reader:
            drops = [m.message for m in reader.iter(["recorder/drops"])]
        dropped = max([dropped, *(d.data["total"] for d in drops)])
    assert len(got) == len(set(got))  # no duplicate across the splits
    assert len(got) + dropped == total, (len(got), dropped)
    print(f"\n10^5 at {rate:.0f} Hz: recorded {len(got)}, dropped {dropped}, {len(parts)} parts")
