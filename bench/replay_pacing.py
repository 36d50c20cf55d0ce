"""Replay pacing over Zenoh: |actual - scheduled| send time of every message, at 1x and 10x.

.venv/bin/python bench/replay_pacing.py [STEPS]

A lockstep recording of STEPS ticks (default 300: 30 s of sim, ten topics at
10 Hz, about 3000 messages) is played through a real Node and router onto a
subscriber, as `telesocial replay` does; each message's send time is compared
with its due time on the absolute schedule (telesocial/replay.py). The baseline
beside it is the naive way, one `sleep(gap / speed)` per message, whose error
grows with every put it waits behind.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from evaluation.collect import collect
from schemas.codec import encode
from schemas.mcap_io import read_messages
from schemas.messages import Message
from telesocial.node import Node
from telesocial.replay import Player, select
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port, open_router


def quantiles(values: list[float]) -> str:
    v = sorted(values)
    p50, p99 = v[len(v) // 2], v[min(len(v) - 1, int(0.99 * len(v)))]
    return f"p50 {p50 * 1e3:6.3f} ms  p99 {p99 * 1e3:6.3f} ms  max {v[-1] * 1e3:6.3f} ms"


def naive(path: Path, topics: tuple[str, ...], node: Node, speed: float) -> list[float]:
    """Sleep each recorded gap, then put: the error of each sleep and put accumulates."""
    messages = list(read_messages(path, topics))
    errors = []
    began, first = time.monotonic(), messages[0].log_time
    previous = first
    for m in messages:
        time.sleep(max(0.0, (m.log_time - previous) / speed))
        previous = m.log_time
        errors.append(abs(time.monotonic() - (began + (m.log_time - first) / speed)))
        node.publisher(m.topic).put_encoded(encode(m.message))
    return errors


def main(steps: int) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    args = ZenohArgs(mode="client", connect=[endpoint], robot="bench", clock="wall")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        collect("group", steps, 0, path, progress=False, perception="tracker")
        selection = select(path)
        try:
            with (
                Node("replay", args, handle_signals=False, announce=False) as node,
                Node("sink", args, handle_signals=False, announce=False) as sink,
            ):
                subs = [sink.subscribe(t, capacity=100_000) for t in selection.topics]
                for t in selection.topics:  # as `telesocial replay` does, before the clock starts
                    node.publisher(t)
                time.sleep(0.5)

                def publish(topic: str, message: Message) -> None:
                    node.publisher(topic).put_encoded(encode(message))

                n = sum(1 for _ in read_messages(path, selection.topics))
                print(f"{n} messages on {len(selection.topics)} topics, {steps / 10:.0f} s")
                for speed in (1.0, 10.0):
                    player = Player(path, selection, publish, speed=speed)
                    status = player.run()
                    assert status["sent"] == n, status
                    print(f"replay {speed:4.0f}x  {quantiles(list(player.lateness))}")
                    slept = naive(path, selection.topics, node, speed)
                    print(f"sleep  {speed:4.0f}x  {quantiles(slept)}")
                time.sleep(0.5)
                received = sum(s.stats()["received"] for s in subs)
                print(f"received {received} of {4 * n} sent")
        finally:
            router.close()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 300)
