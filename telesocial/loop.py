"""Fixed-rate loops on their own thread, with an overrun counter.

Ticks are scheduled on a monotonic grid (start + k·period), so a slow tick does
not shift every later one. A tick that ends past the next deadline is an
overrun; the loop then skips to the next future grid point instead of firing a
burst of late ticks, because a burst of stale control outputs helps no one.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from telesocial.logs import worth_logging

log = logging.getLogger(__name__)


class RateLoop:
    """Calls `fn()` every `period` seconds until `stop` is set."""

    def __init__(
        self,
        name: str,
        period: float,
        fn: Callable[[], object],
        stop: threading.Event,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not period > 0:
            raise ValueError(f"loop {name!r}: period must be > 0 s, got {period}")
        self.name = name
        self.period = period
        self._fn = fn
        self._stop = stop
        self._clock = clock
        self.ticks = 0
        self.overruns = 0
        self.errors = 0
        self.skipped = 0
        self.max_duration = 0.0
        self._thread = threading.Thread(target=self._run, name=f"loop-{name}", daemon=True)

    def start(self) -> RateLoop:
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        deadline = self._clock()
        while not self._stop.is_set():
            started = self._clock()
            try:
                self._fn()
            except Exception:
                self.errors += 1
                if worth_logging(self.errors):
                    log.exception("loop %s: tick failed (%d errors so far)", self.name, self.errors)
            self.ticks += 1
            finished = self._clock()
            self.max_duration = max(self.max_duration, finished - started)
            deadline += self.period
            if finished > deadline:
                self.overruns += 1
                missed = int((finished - deadline) // self.period) + 1
                self.skipped += missed
                deadline += missed * self.period
            self._stop.wait(max(0.0, deadline - self._clock()))

    def stats(self) -> dict[str, float | int]:
        return {
            "period": self.period,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped": self.skipped,
            "errors": self.errors,
            "max_duration": round(self.max_duration, 6),
        }
