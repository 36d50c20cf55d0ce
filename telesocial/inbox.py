"""A bounded hand-off between Zenoh's callback thread and a worker thread.

Zenoh runs every callback of a session on a few shared threads: a handler that
takes 100 ms there delays every other subscriber of the process. So the
callback only appends to an Inbox; the work happens elsewhere. When the
consumer falls behind, the oldest item is dropped and counted (for commands
and sensor frames the newest is the one that matters).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class Inbox(Generic[T]):
    """A ring of at most `capacity` items with a drop counter. Thread-safe."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"inbox capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._items: deque[T] = deque()
        self._ready = threading.Condition(threading.Lock())
        self._closed = False
        self.received = 0
        self.dropped = 0

    def put(self, item: T) -> None:
        """Never blocks: safe on Zenoh's callback thread."""
        with self._ready:
            if self._closed:
                return
            self.received += 1
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._ready.notify()

    def get(self, timeout: float | None = None) -> T | None:
        """The oldest item, waiting up to `timeout` s; None on timeout or close."""
        with self._ready:
            if not self._items and not self._closed:
                self._ready.wait(timeout)
            return self._items.popleft() if self._items else None

    def drain(self) -> list[T]:
        """Everything queued, oldest first, without waiting."""
        with self._ready:
            items = list(self._items)
            self._items.clear()
            return items

    def close(self) -> None:
        """Wake every waiter; later puts are ignored."""
        with self._ready:
            self._closed = True
            self._ready.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        return len(self._items)
