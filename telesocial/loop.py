"""Fixed-rate loops on their own thread, with an overrun counter.

Ticks are scheduled on a monotonic grid (start + k·period), so a slow tick does
not shift every later one. A tick that ends past the next deadline is an
overrun; the loop then skips to the next future grid point instead of firing a
burst of late ticks, because a burst of stale control outputs helps no one.

`nudge()` asks for a tick now, on the loop's own thread, and moves the grid
to start there: safety ticks the moment a fresh command arrives instead of up
to a period later, and the next tick comes a full period after it, so the
rate stays the grid's while commands keep pace with it. Nudges closer together
than `min_gap` wait for it: a flood of commands cannot drive the loop faster
than 1/min_gap.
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
        *,
        min_gap: float | None = None,
        sleep: Callable[[float], bool] | None = None,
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
        self.nudged = 0
        self._min_gap = min_gap
        self._wake = threading.Event()
        #: How the loop waits: True when woken early (a nudge). Tests pass a fake clock's.
        self._sleep = sleep or self._wait
        self._thread = threading.Thread(target=self._run, name=f"loop-{name}", daemon=True)

    def start(self) -> RateLoop:
        self._thread.start()
        return self

    def join(self, timeout: float | None = None) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def min_gap(self) -> float:
        """The shortest time between two ticks that a nudge may make (default period / 4,
        of the period now: a loop whose period follows the sim's speed keeps the ratio)."""
        return self.period / 4 if self._min_gap is None else self._min_gap

    def nudge(self) -> None:
        """Tick now (no sooner than `min_gap` after the last one), then a period on."""
        self._wake.set()

    def _wait(self, timeout: float) -> bool:
        # In slices, so that a stop is seen within 0.1 s even with no nudge to wake us.
        return self._wake.wait(min(timeout, 0.1))

    def _pause_until(self, deadline: float, started: float) -> float:
        """Sleep to `deadline`, or less for a nudge; the deadline of the next tick."""
        while not self._stop.is_set():
            remaining = deadline - self._clock()
            if remaining <= 0:
                return deadline
            if self._sleep(remaining) and self._wake.is_set():
                self._wake.clear()
                self.nudged += 1
                earliest = started + self.min_gap
                while self._clock() < earliest and not self._stop.is_set():
                    self._sleep_plain(earliest - self._clock())
                return min(deadline, self._clock())  # the grid starts again here
        return deadline

    def _sleep_plain(self, timeout: float) -> None:
        self._stop.wait(max(0.0, timeout))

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
            deadline = self._pause_until(deadline, started)

    def stats(self) -> dict[str, float | int]:
        return {
            "period": self.period,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped": self.skipped,
            "errors": self.errors,
            "nudged": self.nudged,
            "max_duration": round(self.max_duration, 6),
        }
