"""One browser's outbox: the newest message per topic, sent at most 20 times a second.

A browser on a slow link or a busy laptop must never slow the robot, nor grow
a backlog in the console. Zenoh's workers `offer` every sample here and move
on; a stream message replaces the one of its topic still waiting (counted as
`coalesced`: only the newest pose or track list is worth drawing), while
events that each matter (a swap on the timeline, a press of the button, the
reply to a request) wait in a bounded queue whose oldest entry is dropped and
counted when it is full. The sender takes everything pending as one batch at
most `rate` times a second, whatever the rate of the topics.

No asyncio and no Zenoh here: `wake` is how the sender is told something is
pending; the WebSocket side (app.py) makes it set an asyncio event.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

#: At most this many batches a second to a browser: a screen draws 60, a person reads 5.
MAX_RATE = 20.0


class Outbox:
    """Thread-safe: any thread offers, one sender takes."""

    def __init__(
        self,
        rate: float = MAX_RATE,
        capacity: int = 256,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 < rate <= MAX_RATE:
            raise ValueError(f"rate must be in (0, {MAX_RATE:g}] Hz, got {rate!r}")
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity!r}")
        self.period = 1.0 / rate
        self._clock = clock
        self._lock = threading.Lock()
        #: topic -> (JSON text of its newest message, when it arrived (time.time())).
        self._latest: dict[str, tuple[str, float]] = {}
        self._events: deque[str] = deque(maxlen=capacity)
        self._last_sent = -float("inf")
        self.wake: Callable[[], None] = lambda: None
        self.counters = {"offered": 0, "coalesced": 0, "dropped": 0, "batches": 0, "sent": 0}

    def offer(self, topic: str, message: str, received: float) -> None:
        """A stream or state message (JSON text): it replaces its topic's pending one."""
        with self._lock:
            self.counters["offered"] += 1
            if topic in self._latest:
                self.counters["coalesced"] += 1
            self._latest[topic] = (message, received)
        self.wake()

    def event(self, item: dict[str, Any]) -> None:
        """Something that must arrive as itself (never merged): dropped oldest-first when
        `capacity` of them wait."""
        text = json.dumps(item, separators=(",", ":"))
        with self._lock:
            self.counters["offered"] += 1
            if len(self._events) == self._events.maxlen:
                self.counters["dropped"] += 1
            self._events.append(text)
        self.wake()

    def pending(self) -> bool:
        with self._lock:
            return bool(self._latest or self._events)

    def delay(self) -> float:
        """Seconds the sender must wait before the next batch may go (0: now)."""
        with self._lock:
            return max(0.0, self._last_sent + self.period - self._clock())

    def take(self) -> str | None:
        """Everything pending as one JSON batch, or None if nothing is (or it is too soon):
        `{"t": "batch", "topics": {topic: [message, received]}, "events": [...]}`."""
        with self._lock:
            now = self._clock()
            if now < self._last_sent + self.period or not (self._latest or self._events):
                return None
            latest, self._latest = self._latest, {}
            events = list(self._events)
            self._events.clear()
            self._last_sent = now
            self.counters["batches"] += 1
            self.counters["sent"] += len(latest) + len(events)
        # The messages are JSON already (they came off the wire as JSON and were checked
        # against their type): spliced in as they are, not decoded and encoded again.
        topics = ",".join(f"{json.dumps(k)}:[{m},{r:.6f}]" for k, (m, r) in latest.items())
        return f'{{"t":"batch","topics":{{{topics}}},"events":[{",".join(events)}]}}'

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counters)
