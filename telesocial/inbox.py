"""A bounded hand-off between Zenoh's callback thread and a worker thread.

zenoh-python runs each Python callback on a thread of its own, fed by a FIFO of
256 samples that blocks Zenoh's receiving thread, and so every subscriber of the
session, once it is full: a handler that takes 100 ms there stalls the whole
process after a few seconds of traffic, and a backlog of stale commands builds
up before that. So the callback only appends to an Inbox; the work happens
elsewhere. When the consumer falls behind, the oldest item is dropped and
counted (for commands and sensor frames the newest is the one that matters).

An inbox can also pass items through (`pass_through`): the callback then
handles them itself, with no thread hand-off, which telesocial/endpoints.py
does for handlers that have proved fast.

The queue is a `queue.SimpleQueue`: put and a blocking get are C code (no
Python-level Condition, no waiter lock allocated per wait), so the hand-off
costs a futex wake and little else. The producer drops the oldest item
itself (`get_nowait`) when the ring is full. A plain lock keeps the counters
and the capacity exact when more than one thread puts.
"""

from __future__ import annotations

import threading
from queue import Empty, SimpleQueue
from typing import Any, Generic, TypeVar

T = TypeVar("T")

#: Put by `close`: wakes a waiting consumer; never returned as an item.
_CLOSED: Any = object()


class Inbox(Generic[T]):
    """A ring of at most `capacity` items with a drop counter. Thread-safe."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"inbox capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._queue: SimpleQueue[T] = SimpleQueue()
        self._lock = threading.Lock()
        self._closed = False
        #: Pass-through: `put` queues nothing and tells its caller to handle the item.
        self._passing = False
        self.received = 0
        self.dropped = 0

    def put(self, item: T) -> bool:
        """Never blocks: safe on Zenoh's callback thread.

        True when the inbox is passing through (`pass_through`): the item was
        counted, not queued, and the caller handles it itself, now.
        """
        with self._lock:
            if self._closed:
                return False
            self.received += 1
            if self._passing:
                return True
            queue = self._queue
            if queue.qsize() >= self.capacity:
                try:
                    queue.get_nowait()
                    self.dropped += 1
                except Empty:  # the consumer took it meanwhile: room now
                    pass
            queue.put(item)
            return False

    def pass_through(self, on: bool) -> bool:
        """Start (or stop) passing items through; whether the inbox now passes them.

        Starting waits for nothing: it is refused while items are queued, so that
        an item handled at once never overtakes one still waiting.
        """
        with self._lock:
            self._passing = on and not self._closed and self._queue.qsize() == 0
            return self._passing

    @property
    def passing(self) -> bool:
        """Whether items pass through now. Without the lock: a single producer that
        sees True counts the item itself (`received += 1`) and handles it."""
        return self._passing

    def get(self, timeout: float | None = None) -> T | None:
        """The oldest item, waiting up to `timeout` s; None on timeout or close."""
        try:
            item = self._queue.get(timeout=timeout)
        except Empty:
            return None
        if item is _CLOSED:
            self._queue.put(_CLOSED)  # for the next waiter
            return None
        return item

    def drain(self) -> list[T]:
        """Everything queued, oldest first, without waiting."""
        items: list[T] = []
        for _ in range(self._queue.qsize()):
            try:
                item = self._queue.get_nowait()
            except Empty:
                break
            if item is _CLOSED:
                self._queue.put(_CLOSED)
                break
            items.append(item)
        return items

    def close(self) -> None:
        """Wake every waiter; later puts are ignored."""
        with self._lock:
            self._passing = False
            if not self._closed:
                self._closed = True
                self._queue.put(_CLOSED)

    @property
    def closed(self) -> bool:
        return self._closed

    def __len__(self) -> int:
        return max(0, self._queue.qsize() - self._closed)
