"""Recordings back into the graph: a recording's messages, at their recorded pace.

The library behind `telesocial replay` (telesocial/replay_cli.py); it knows
nothing of Zenoh: a `Player` calls `publish(topic, message)` for each message
when it is due, and the CLI wires that to a Node.

Choices, and why:

- **What is due when.** Each message is due at its recorded *log time* (the
  recorder's arrival time; a lockstep collection's sim stamp), so a replay
  reproduces the order and the gaps the stack saw on the wire. Due times are
  absolute: `anchor_wall + (log_time - anchor_log) / speed` on the monotonic
  clock, so a late put never delays the ones after it (sleeping a gap per
  message would add each put's cost and each wake-up's lateness to all that
  follow). `lateness` keeps |actual - due| of every put, for the pacing figures.
- **Positions** are seconds from the first message of the selected topics
  (`--start`, `--end`, `seek`), not raw log times: a live recording's log
  times are epoch seconds, a lockstep one's start near 0.
- **Control** (pause, resume, seek, speed) comes from another thread (the
  `replay/control` queryable); a change wakes the player, which re-anchors the
  schedule at the next message, so a pause never becomes a burst on resume.
- **Bad records** are skipped and counted by the reader (schemas/mcap_io.py),
  per topic, each time they are read (a loop reads them again).
"""

from __future__ import annotations

import fnmatch
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.mcap_io import McapReader, RecordedMessage, channel_names
from schemas.messages import Message
from schemas.topics import COMMAND_TOPICS, TOPICS
from telesocial.errors import TelesocialError

#: Lateness samples kept (the newest), for the status's quantiles.
_LATENESS_KEPT = 100_000

PublishFn = Callable[[str, Message], None]


class ReplayError(TelesocialError, ValueError):
    """A recording or a request `telesocial replay` cannot play."""


@dataclass(frozen=True)
class Selection:
    """What a recording holds and which of its topics a replay plays."""

    robot: str
    topics: tuple[str, ...]
    #: Recorded topics not played, with why ("excluded", "not selected", "not a table topic").
    skipped: dict[str, str]
    first: float
    last: float


def select(
    path: str | Path,
    include: Iterable[str] | None = None,
    exclude: Iterable[str] = (),
    robot: str | None = None,
    commands: bool = False,
) -> Selection:
    """The topics of `path` to play: those matching an `include` pattern (fnmatch, on the
    relative name; all when None) and no `exclude` pattern, and in the topic table (a
    channel outside it, such as the recorder's drop counts or a Foxglove scene, has no
    type to publish as). The topics that steer the robot (`COMMAND_TOPICS`) only with
    `commands`: a recording's teleop must never drive a robot by surprise.
    ReplayError if nothing is left or the robot is ambiguous."""
    include = list(include) if include is not None else None
    exclude = list(exclude)
    with McapReader(path) as reader:
        summary = reader.summary()
        robots = sorted({channel_names(c)[0] for c in reader.channels})
    if robot is None:
        if len(robots) > 1:
            raise ReplayError(f"{path} holds robots {', '.join(robots)}: pass --from-robot")
        robot = robots[0] if robots else ""
    elif robot not in robots:
        raise ReplayError(f"{path} has no robot {robot!r}; it has {', '.join(robots) or 'none'}")
    recorded = {
        entry["topic"]: entry
        for entry in summary["topics"].values()
        if entry["robot"] == robot and entry["count"]
    }
    chosen: list[str] = []
    skipped: dict[str, str] = {}
    for name in sorted(recorded):
        if include is not None and not any(fnmatch.fnmatchcase(name, p) for p in include):
            skipped[name] = "not selected"
        elif any(fnmatch.fnmatchcase(name, p) for p in exclude):
            skipped[name] = "excluded"
        elif name not in TOPICS:
            skipped[name] = "not a table topic"
        elif name in COMMAND_TOPICS and not commands:
            skipped[name] = "a command: --commands plays it"
        else:
            chosen.append(name)
    if not chosen:
        raise ReplayError(
            f"nothing to replay in {path}: recorded {', '.join(sorted(recorded)) or 'nothing'}"
            f"; --topics {' '.join(include or ['(all)'])} --exclude {' '.join(exclude) or '-'}"
        )
    first = min(recorded[n]["first"] for n in chosen)
    last = max(recorded[n]["last"] for n in chosen)
    return Selection(robot, tuple(chosen), skipped, first, last)


class Player:
    """Plays the selected topics of a recording through `publish`; see the module doc.

    `run()` blocks until the end (or forever with `loop`) or `stop()`; `control`
    is safe from any thread. `start` and `end` are positions (s from the first
    message); `end` is exclusive.
    """

    def __init__(
        self,
        path: str | Path,
        selection: Selection,
        publish: PublishFn,
        *,
        speed: float = 1.0,
        loop: bool = False,
        start: float = 0.0,
        end: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.selection = selection
        self.duration = selection.last - selection.first
        self._check_speed(speed)
        if start < 0 or (end is not None and end <= start):
            raise ReplayError(f"--start {start} --end {end}: need 0 <= start < end")
        self._reader = McapReader(path)
        self._publish = publish
        self._clock = clock
        self._cond = threading.Condition()
        self.speed = speed
        self.loop = loop
        self.start = start
        self.end = end
        self.paused = False
        self.finished = False
        self._stopped = False
        self._seek_to: float | None = None
        #: Position of the last message put (s from the first), and of the next one due.
        self.position = start
        self._anchor_wall = 0.0
        self._anchor_log = 0.0
        self.passes = 0
        self.sent: Counter[str] = Counter()
        self.lateness: deque[float] = deque(maxlen=_LATENESS_KEPT)

    @staticmethod
    def _check_speed(speed: object) -> float:
        if not isinstance(speed, int | float) or isinstance(speed, bool) or not 0 < speed <= 1e3:
            raise ReplayError(f"speed must be a number in (0, 1000], not {speed!r}")
        return float(speed)

    # -- control (any thread) ------------------------------------------------

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """{"op": "status" | "pause" | "resume" | "seek" (with "to": s) | "speed" (with
        "speed": K)}; the reply is the status. ReplayError on a bad request."""
        op = request.get("op", "status")
        with self._cond:
            if op == "pause":
                self.paused = True
            elif op == "resume":
                self.paused = False
            elif op == "seek":
                to = request.get("to")
                if not isinstance(to, int | float) or isinstance(to, bool):
                    raise ReplayError(f'seek needs "to": seconds from the start, not {to!r}')
                if not 0 <= to <= self.duration:
                    raise ReplayError(f"seek to {to}: the recording is 0..{self.duration:.3f} s")
                self._seek_to = float(to)
            elif op == "speed":
                self.speed = self._check_speed(request.get("speed"))
            elif op != "status":
                raise ReplayError(f"unknown op {op!r}; ops: status, pause, resume, seek, speed")
            self._cond.notify_all()
            return self._status()

    def status(self) -> dict[str, Any]:
        """Where the replay is and how it went (call it holding no lock, or the player's)."""
        with self._cond:
            return self._status()

    def _status(self) -> dict[str, Any]:
        late = sorted(self.lateness)
        return {
            "position": round(self.position, 6),
            "duration": round(self.duration, 6),
            "speed": self.speed,
            "paused": self.paused,
            "finished": self.finished,
            "loop": self.loop,
            "passes": self.passes,
            "sent": sum(self.sent.values()),
            "sent_by_topic": dict(self.sent),
            "skipped": self._reader.rejected,
            "skipped_by_topic": dict(self._reader.rejected_by_topic),
            "lateness_p50": _quantile(late, 0.5),
            "lateness_p99": _quantile(late, 0.99),
        }

    # -- playing -------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Play until the end (every pass with `loop`) or `stop()`; the final status."""
        try:
            position = self.start
            while True:
                self._play_from(position)
                with self._cond:
                    if self._stopped:
                        break
                    if self._seek_to is not None:
                        position, self._seek_to = self._seek_to, None
                        continue
                self.passes += 1
                if not self.loop:
                    break
                position = self.start
            with self._cond:
                self.finished = True
                return self._status()
        finally:
            self._reader.close()

    def _play_from(self, position: float) -> None:
        """One pass from `position`, until the end, a stop or a seek."""
        first = self.selection.first
        end = None if self.end is None else first + self.end
        messages = self._reader.iter(self.selection.topics, start=first + position, end=end)
        with self._cond:
            self._anchor(first + position)
        for recorded in messages:
            if not self._wait_until_due(recorded):
                return
            sent_at = self._clock()
            self._publish(recorded.topic, recorded.message)
            with self._cond:  # status() reads these from the control thread
                self.lateness.append(abs(sent_at - self._due(recorded.log_time)))
                self.sent[recorded.topic] += 1
                self.position = recorded.log_time - first

    def _anchor(self, log_time: float) -> None:
        """`log_time` is due now: the schedule starts (or starts again) here."""
        self._anchor_wall = self._clock()
        self._anchor_log = log_time

    def _due(self, log_time: float) -> float:
        return self._anchor_wall + (log_time - self._anchor_log) / self.speed

    def _wait_until_due(self, recorded: RecordedMessage) -> bool:
        """Sleep until `recorded` is due, obeying pause and speed changes on the way;
        False if a stop or a seek came first."""
        with self._cond:
            speed = self.speed
            while True:
                if self._stopped or self._seek_to is not None:
                    return False
                if self.paused:
                    self._cond.wait()
                    if not self.paused:  # resumed: the next message is due now
                        self._anchor(recorded.log_time)
                    continue
                if self.speed != speed:  # keep the position, change the pace from here
                    self._anchor_log += (self._clock() - self._anchor_wall) * speed
                    self._anchor_wall = self._clock()
                    speed = self.speed
                remaining = self._due(recorded.log_time) - self._clock()
                if remaining <= 0:
                    return True
                self._cond.wait(remaining)


def _quantile(values: list[float], q: float) -> float | None:
    """The q-quantile of sorted `values` (nearest rank), None if empty."""
    if not values:
        return None
    return values[min(len(values) - 1, int(q * len(values)))]
