"""The stack's one time base: sim time when a simulator runs, the wall clock otherwise.

Every header stamp a service writes comes from its node's `StackClock`, so one
recording holds one time base and anything that joins messages by stamp
(render, evaluation) lines them up. The simulator publishes `clock` every tick
(schemas.messages.Clock, as ROS's `/clock`); the mode says how a node uses it:

- `sim`: stamps are the newest clock message's sim time (0.0 before the first
  one, as ROS's `use_sim_time`), so the stack's stamps are the simulator's
  ticks. Timing (freshness, ramps) runs on sim time too, which is what makes
  `--speed 10` run the whole stack ten times faster alike; between two clock
  messages it moves on at the clock's speed, up to one period past the
  newest, so a command that arrives mid-tick is ramped towards at once, not
  held until the next tick (a step clock would add a tick of delay to the
  control path), and a stopped simulator still stops it.
- `wall`: stamps are `time.time()`; timing is `time.monotonic()` (an NTP
  step must not make a stale command look fresh).
- `auto`: stamps as `sim` once a clock message has been heard, as `wall`
  before; timing is always monotonic (mixing the two clocks in one freshness
  check would be wrong). For tools that join a running stack.

A dead or paused simulator freezes sim time, and a timeout measured in sim
time then never expires; `age()` is how long (wall, monotonic) since the
clock last moved, the watchdog that a dead simulator cannot freeze.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Literal

from schemas.messages import Clock

ClockMode = Literal["sim", "wall", "auto"]
CLOCK_MODES: tuple[ClockMode, ...] = ("sim", "wall", "auto")
CLOCK_ENV = "TELESOCIAL_CLOCK"


def default_clock_mode() -> ClockMode:
    """$TELESOCIAL_CLOCK, else "auto"; ValueError naming a bad value."""
    mode = os.environ.get(CLOCK_ENV, "auto")
    if mode not in CLOCK_MODES:
        raise ValueError(f"${CLOCK_ENV}={mode!r} is not one of {', '.join(CLOCK_MODES)}")
    return mode  # type: ignore[return-value]


class StackClock:
    """Stamps and timing for one node; fed by `on_clock` in sim and auto modes. Thread-safe."""

    def __init__(
        self,
        mode: ClockMode = "wall",
        *,
        wall: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if mode not in CLOCK_MODES:
            raise ValueError(f"clock mode {mode!r} is not one of {', '.join(CLOCK_MODES)}")
        self.mode: ClockMode = mode
        self._wall = wall
        self._monotonic = monotonic
        self._lock = threading.Lock()
        self._sim: float | None = None  # newest sim time heard
        self._moved: float | None = None  # monotonic time it last moved forward
        self.speed = 1.0
        self.period = 0.1
        self.paused = False
        #: Times the sim clock jumped back (a simulator restarted): timing restarts too.
        self.resets = 0

    def on_clock(self, message: Clock) -> None:
        stamp = message.header.stamp
        with self._lock:
            if self._sim is not None and stamp < self._sim:
                self.resets += 1
            if self._sim is None or stamp != self._sim:
                self._moved = self._monotonic()
            self._sim = stamp
            self.speed, self.period, self.paused = message.speed, message.period, message.paused

    @property
    def heard(self) -> bool:
        """Whether a clock message has arrived."""
        return self._sim is not None

    @property
    def uses_sim_time(self) -> bool:
        return self.mode == "sim" or (self.mode == "auto" and self._sim is not None)

    def now(self) -> float:
        """The stamp for a message written now."""
        sim = self._sim
        if self.mode == "sim":
            return 0.0 if sim is None else sim
        if self.mode == "auto" and sim is not None:
            return sim
        return self._wall()

    def timing(self) -> float:
        """Seconds for freshness and ramps: sim time in sim mode, monotonic otherwise.

        In sim mode it runs on from the newest tick at the clock's speed, for at most
        one period (the next tick is due then), and stands still while paused.
        """
        if self.mode != "sim":
            return self._monotonic()
        with self._lock:
            sim, moved = self._sim, self._moved
            if sim is None or moved is None or self.paused:
                return 0.0 if sim is None else sim
            ahead = (self._monotonic() - moved) * self.speed
            return sim + min(max(ahead, 0.0), self.period)

    def age(self) -> float:
        """Wall seconds since sim time last moved (inf before it ever did; 0 in wall mode)."""
        if self.mode == "wall":
            return 0.0
        moved = self._moved
        return float("inf") if moved is None else self._monotonic() - moved

    def wall_period(self, sim_period: float) -> float:
        """Wall seconds that `sim_period` of this clock takes at its current speed."""
        if self.mode != "sim":
            return sim_period
        return sim_period / self.speed
