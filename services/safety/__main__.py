"""`python -m services.safety`: the SafetyLimiter live, the only path to the base.

Subscribes pilot/cmd_vel, policy/cmd_vel, perception/tracks, sensors/laser and
safety/estop; publishes base/cmd_vel on its own 20 Hz timer every tick (zeros
when idle: the base always hears from safety) and safety/status at 5 Hz and on
every change. A fresh pilot or policy command ticks at once (`RateLoop.nudge`)
and the 20 Hz grid starts again from there, so a command reaches the base when
it arrives, not up to 50 ms later, and the output stays at 20 Hz while the
commands keep pace (no sooner than `period / 4` after the last tick, whatever
arrives; the ramps run on the real time between ticks). Answers safety/control:

    {"op": "status"}                               the limiter's state and counters
    {"op": "estop", "reason": ..., "origin": ...}  engage the latch (also: an EStop put)
    {"op": "reset", "reason": ..., "origin": ...}  release it: the one reset path

Inputs are timed on arrival, not by their header stamps, on the stack's timing
clock (telesocial/clock.py): with a simulator (`--clock sim`, as compose.yaml
runs it) that is sim time, so freshness, ramps and the 20 Hz output all run in
sim time and `--speed K` changes nothing but how fast it all goes; without
one it is the monotonic clock. Sim time can be frozen by a dead or paused
simulator, so a watchdog on the wall clock stands beside it: sim time that
has not moved for `clock_timeout` stops the base at once ("clock_stale", or
"sim_paused" when the clock says so). Every output is stamped in the stack's
time.
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path
from typing import Any

from schemas.messages import Detections, EStop, SafetyStatus, Tracks, Twist
from services.safety.config import SafetyConfig
from services.safety.limiter import SafetyLimiter
from telesocial.config import load_file
from telesocial.node import Node
from telesocial.service import service_main

#: safety/status goes out every this many ticks (20 Hz / 4 = 5 Hz), and on change.
STATUS_EVERY = 4


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--safety-config", type=Path, help="SafetyConfig overrides, JSON or YAML")


class SafetyService:
    """The limiter wired to a node; one lock keeps base/cmd_vel in tick order."""

    def __init__(self, node: Node, limiter: SafetyLimiter) -> None:
        self.node = node
        self.limiter = limiter
        self.clock = node.clock
        self._lock = threading.Lock()
        self._ticks = 0
        self._last_status: tuple[object, ...] | None = None
        self._clock_resets = 0

    def now(self) -> float:
        """The limiter's time: sim time with a simulator, monotonic without."""
        return self.clock.timing()

    def halt_reason(self) -> str | None:
        """Why sim time cannot be trusted now (the wall-clock watchdog), or None."""
        clock = self.clock
        if clock.mode != "sim":
            return None
        timeout = max(self.limiter.config.clock_timeout, 3 * clock.wall_period(clock.period))
        if clock.age() <= timeout:
            return None
        return "sim_paused" if clock.paused else "clock_stale"

    def tick(self) -> None:
        with self._lock:
            if self.clock.resets != self._clock_resets:
                # The simulator started again: what came before is from another time line.
                self._clock_resets = self.clock.resets
                self.limiter.reset()
            twist, status = self.limiter.tick(
                self.now(), stamp=self.clock.now(), halt=self.halt_reason()
            )
            twist.instance = self.node.instance  # the base obeys one limiter: say which
            self.node.publish("base/cmd_vel", twist)
            self._ticks += 1
            self._maybe_status(status)

    def _maybe_status(self, status: SafetyStatus) -> None:
        # Reasons flicker tick to tick (accel, alpha); a change of state is news.
        summary = (status.state, status.source, status.estop_latched)
        if summary != self._last_status or self._ticks % STATUS_EVERY == 0:
            self._last_status = summary
            self.node.publish("safety/status", status)

    def on_estop(self, message: EStop) -> None:
        self.limiter.on_estop(message, self.now())
        if message.engage:
            self.tick()  # the zero goes out now, not at the next tick

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        op = request.get("op", "status")
        reason = str(request.get("reason", ""))
        origin = str(request.get("origin", "control"))
        if op == "estop":
            self.limiter.engage_estop(reason or "estop query", origin, self.now())
            self.tick()
        elif op == "reset":
            self.limiter.reset_estop(reason, origin, self.now())
            self.tick()
        elif op != "status":
            raise ValueError(f"unknown op {op!r}; known: status, estop, reset")
        return {"op": op, **self.limiter.status_dict()}


def start(node: Node, ns: argparse.Namespace) -> None:
    config = load_file(SafetyConfig, ns.safety_config) if ns.safety_config else SafetyConfig()
    limiter = SafetyLimiter(config)
    service = SafetyService(node, limiter)

    loops = []

    def nudge() -> None:
        if not config.tick_on_command:
            return
        for loop in loops:  # a command now ticks now (the module docstring)
            loop.nudge()

    def on_pilot(twist: Twist) -> None:
        if limiter.on_pilot(twist, service.now()):
            nudge()

    def on_policy(twist: Twist) -> None:
        if limiter.on_policy(twist, service.now()):
            nudge()

    def on_tracks(tracks: Tracks) -> None:
        limiter.on_tracks(tracks, service.now())

    def on_laser(laser: Detections) -> None:
        limiter.on_laser(laser, service.now())

    # Small queues: only the newest command or frame matters; an e-stop is never dropped.
    node.subscribe("pilot/cmd_vel", on_pilot, capacity=4)
    node.subscribe("policy/cmd_vel", on_policy, capacity=4)
    node.subscribe("perception/tracks", on_tracks, capacity=2)
    node.subscribe("sensors/laser", on_laser, capacity=2)
    node.subscribe("safety/estop", service.on_estop, capacity=64)
    node.queryable("safety/control", service.control)

    def tick() -> None:
        service.tick()
        # 20 Hz of the stack's time: at --speed K the output runs K times as often.
        for loop in loops:  # empty on a first tick that beats the append below
            loop.period = node.clock.wall_period(config.period)

    loops.append(node.every(config.period, tick, name="safety"))


if __name__ == "__main__":
    sys.exit(service_main("safety", start, description=__doc__ or "", add_args=add_args))
