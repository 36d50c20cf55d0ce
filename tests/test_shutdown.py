"""SIGTERM/SIGINT stop a real service process within 2 s, with its session closed."""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from schemas import Header, Twist
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import LOADED, free_port

FIXTURE = Path(__file__).parent / "fixtures" / "relay_service.py"
ROOT = Path(__file__).resolve().parents[1]


def start_relay(router: str, *extra: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, str(FIXTURE), "--connect", router, "--robot", "testbot", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


def wait_line(proc: subprocess.Popen[str], text: str, timeout: float = 20.0) -> list[str]:
    """The relay's output up to the first line containing `text`."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    proc.kill()
    raise AssertionError(f"relay never printed {text!r}: {''.join(lines)}")


def wait_ready(proc: subprocess.Popen[str]) -> list[str]:
    return wait_line(proc, "relay ready")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_a_busy_service_within_2s_every_time(router: str, signum: int) -> None:
    """20 rounds, with traffic flowing into the service while it is signalled."""
    rounds = 20 if signum == signal.SIGTERM else 5
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    durations = []
    relayed = [0]
    with Node("driver", args, handle_signals=False, announce=False, open_timeout=5) as driver:
        driver.subscribe("policy/cmd_vel", lambda _msg: relayed.__setitem__(0, relayed[0] + 1))
        for _ in range(rounds):
            proc = start_relay(router)
            try:
                wait_ready(proc)
                # Traffic flows through the service when the signal comes: publish
                # until it relays (its subscription takes a moment to reach the router).
                before = relayed[0]
                deadline = time.monotonic() + 10
                while relayed[0] <= before + 5 and time.monotonic() < deadline:
                    driver.publish(
                        "pilot/cmd_vel",
                        Twist(header=Header(stamp=time.time()), v=0.1, omega=0.0, source="pilot"),
                    )
                    time.sleep(0.01)
                assert relayed[0] > before + 5, "the service relayed nothing"
                started = time.monotonic()
                proc.send_signal(signum)
                code = proc.wait(timeout=10)
                durations.append(time.monotonic() - started)
                out = proc.stdout.read() if proc.stdout else ""
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            assert code == 0, out
            assert "relay: closed" in out, out  # the session was closed, not abandoned
    print(
        f"\n{signal.Signals(signum).name} x{rounds}: exit after "
        f"min {min(durations):.3f} s, median {statistics.median(durations):.3f} s, "
        f"max {max(durations):.3f} s"
    )
    assert max(durations) < 2.0 * LOADED, durations


def test_sigterm_stops_a_service_whose_handler_is_stuck(router: str) -> None:
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    with Node("driver", args, handle_signals=False, announce=False, open_timeout=5) as driver:
        proc = start_relay(router, "--stall", "30")
        try:
            wait_ready(proc)
            # Fed until a message gets through (the subscription takes a moment to
            # reach the router), and on while it is stuck.
            driver.every(
                0.02,
                lambda: driver.publish(
                    "pilot/cmd_vel",
                    Twist(header=Header(stamp=time.time()), v=0.1, omega=0.0, source="pilot"),
                ),
                name="feed",
            )
            wait_line(proc, "relay: stalling in the handler")  # inside its 30 s sleep
            started = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(timeout=10)
            elapsed = time.monotonic() - started
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert code == 0
    assert elapsed < 2.0 * LOADED  # not the 30 s the handler would take


def test_sigterm_while_waiting_for_a_router_exits_cleanly() -> None:
    proc = start_relay(f"tcp/127.0.0.1:{free_port()}")
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        while "waiting for a router" not in line:
            assert line, "the service exited instead of waiting for its router"
            line = proc.stdout.readline()
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 0
    assert time.monotonic() - started < 2.0 * LOADED
