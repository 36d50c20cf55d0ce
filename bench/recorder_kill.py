"""kill -9 the real recorder service again and again while it records; measure what is lost.

Each round: start `python -m services.recorder` on an in-process router, publish
numbered pilot/cmd_vel at ~200 Hz, SIGKILL the recorder at a random moment,
recover the file, and compare with what was sent. Prints, over all rounds, how
old the oldest lost message was (the issue's bound: nothing older than 1 s).
Run: .venv/bin/python bench/recorder_kill.py [--rounds 50]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from schemas import Header, Twist
from schemas.mcap_io import McapReader
from services.recorder.recover import recover
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def recording(node: Node) -> bool:
    replies = node.query("recorder/control", {"op": "status"}, timeout=0.5)
    return bool(replies and replies[0].data.get("recording"))


def one_round(node: Node, endpoint: str, folder: Path, rng: random.Random) -> tuple[float, int]:
    """(age in s of the oldest message lost, messages sent) for one kill."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--connect", endpoint, "--robot", "bench"]
        + ["--dir", str(folder), "--name", "k", "--log-level", "WARNING"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + 20
        while not recording(node):
            if time.monotonic() > deadline:
                raise RuntimeError("the recorder never started recording")
            time.sleep(0.05)
        publisher = node.publisher("pilot/cmd_vel")
        sent: dict[int, float] = {}
        kill_at = time.monotonic() + rng.uniform(1.2, 3.0)
        while time.monotonic() < kill_at:
            seq = publisher.seq
            publisher.publish(
                Twist(header=Header(stamp=time.time()), v=0.1, omega=0.0, source="bench")
            )
            sent[seq] = time.monotonic()
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    recover(folder / "k-000.mcap", folder / "out.mcap")
    with McapReader(folder / "out.mcap") as reader:
        got = {m.message.header.seq for m in reader.iter(["pilot/cmd_vel"])}
    lost = [killed - t for seq, t in sent.items() if seq not in got]
    return max(lost, default=0.0), len(sent)


def main() -> None:
    # Its own open router: no credentials, whatever ./.secrets holds (its services too).
    os.environ["TELESOCIAL_SECRETS"] = "none"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1)
    ns = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(ZenohArgs(mode="router", connect=[], listen=[endpoint]).zenoh_config())
    args = ZenohArgs(mode="client", connect=[endpoint], robot="bench")
    rng = random.Random(ns.seed)
    ages: list[float] = []
    sent_total = 0
    try:
        with Node("bench", args, handle_signals=False, announce=False) as node:
            with tempfile.TemporaryDirectory() as tmp:
                for i in range(ns.rounds):
                    age, sent = one_round(node, endpoint, Path(tmp) / f"r{i}", rng)
                    ages.append(age)
                    sent_total += sent
                    print(f"round {i + 1}/{ns.rounds}: oldest lost {age:.3f} s", file=sys.stderr)
    finally:
        router.close()
    ages.sort()
    over = sum(a > 1.0 for a in ages)
    print(
        f"kill -9 x{ns.rounds} ({sent_total} messages sent): oldest lost message "
        f"min {ages[0]:.3f} s, median {statistics.median(ages):.3f} s, "
        f"p95 {ages[int(0.95 * (len(ages) - 1))]:.3f} s, max {ages[-1]:.3f} s; "
        f"rounds losing anything older than 1 s: {over}"
    )


if __name__ == "__main__":
    main()
