"""State that late joiners get: the target survives a late perception, its restart, and
a router restart (real services, a real router on loopback).

The simulator's pilot chooses the interaction target once; `pilot/target` is a state
topic (an advanced publisher with a cache, refreshed each tick with where the chosen
person is now), so a perception that was not there when the choice was made learns it
at once. "Known" is a `perception/tracks` message with a `target_id`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from schemas.messages import Tracks
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port, open_router, wait_for

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "statebot"
#: The issue's bar: the target is known within this long of perception being able to know it.
KNOWN_WITHIN = 1.0


class Service:
    """`python -m services.<name>` as a subprocess of the test, stopped by its pid."""

    def __init__(self, name: str, endpoint: str, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", f"services.{name}", "--connect", endpoint, "--robot", ROBOT]
            + ["--clock", "sim", *args],
            cwd=ROOT,
            env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1"),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class Watcher:
    """Every perception/tracks message, with when it arrived."""

    def __init__(self, node: Node) -> None:
        self._lock = threading.Lock()
        self.seen: list[tuple[float, Tracks]] = []
        node.subscribe("perception/tracks", self._on, capacity=1024)

    def _on(self, tracks: Tracks) -> None:
        with self._lock:
            self.seen.append((time.monotonic(), tracks))

    def since(self, t: float) -> list[tuple[float, Tracks]]:
        with self._lock:
            return [(at, m) for at, m in self.seen if at >= t]

    def first_known(self, after: float, timeout: float = 20.0) -> tuple[Tracks, Tracks]:
        """The first tracks that arrived after `after` (monotonic), and the first with a target.

        Their stamps tell how long the target took in the robot's (sim) time, which a
        loaded test machine does not stretch.
        """
        assert wait_for(lambda: any(m.target_id is not None for _, m in self.since(after)), timeout)
        messages = [m for _, m in self.since(after)]
        return messages[0], next(m for m in messages if m.target_id is not None)


def took(first: Tracks, known: Tracks) -> float:
    return known.header.stamp - first.header.stamp


@pytest.fixture
def stack():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    state = {"router": open_router(endpoint), "services": []}

    def start(name: str, *args: str) -> Service:
        service = Service(name, endpoint, *args)
        state["services"].append(service)
        return service

    try:
        yield endpoint, state, start
    finally:
        for service in state["services"]:
            service.stop()
        state["router"].close()


def _observer(endpoint: str) -> Node:
    args = ZenohArgs(mode="client", connect=[endpoint], robot=ROBOT, clock="sim")
    return Node("observer", args, handle_signals=False, announce=False, open_timeout=10)


def _sim_is_up(node: Node) -> bool:
    replies = node.query("sim/control", {"op": "status"}, timeout=1.0)
    return bool(replies) and replies[0].ok


def test_a_late_and_a_restarted_perception_know_the_target_at_once(stack) -> None:
    endpoint, _, start = stack
    with _observer(endpoint) as node:
        watcher = Watcher(node)
        start("sim", "--task", "follow", "--seed", "2", "--pilot-target-only")
        assert wait_for(lambda: _sim_is_up(node), timeout=30)
        # The pilot chose at t = 0; the perception comes seconds later.
        time.sleep(3.0)
        perception = start("perception")
        late = took(*watcher.first_known(time.monotonic()))
        assert late <= KNOWN_WITHIN, f"late perception knew the target after {late:.2f} s"

        # Mid-episode, perception dies and comes back.
        perception.stop()
        stopped = time.monotonic()
        start("perception")
        restarted = took(*watcher.first_known(stopped))
        assert restarted <= KNOWN_WITHIN, f"restarted perception: {restarted:.2f} s"
        print(f"target known {late:.2f} s after a late start, {restarted:.2f} s after a restart")


def test_after_a_router_restart_the_target_is_known_again(stack) -> None:
    endpoint, state, start = stack
    start("sim", "--task", "group", "--seed", "4", "--pilot-target-only")
    start("perception")
    with _observer(endpoint) as node:
        watcher = Watcher(node)
        assert wait_for(lambda: _sim_is_up(node), timeout=30)
        watcher.first_known(time.monotonic(), timeout=30)
        state["router"].close()
        time.sleep(2.0)  # every client loses its router; the sim's clock runs on
        state["router"] = open_router(endpoint)
        back = time.monotonic()
        first, known = watcher.first_known(back, timeout=30)
        again = watcher.since(back)[0][0] - back
        assert took(first, known) <= KNOWN_WITHIN, f"after the router: {took(first, known):.2f} s"
        print(
            f"router back: tracks again after {again:.2f} s (wall), "
            f"the target {took(first, known):.2f} s (sim) after that"
        )
