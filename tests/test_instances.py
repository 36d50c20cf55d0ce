"""One instance per service and robot, and services that die with their launcher.

Real processes on a real router: `telesocial up` killed with SIGKILL leaves no
service behind; a second `up` over a live stack is refused and the first goes on;
a stray safety limiter started by hand is refused, and one forced in anyway is
not obeyed by the base, and `top` flags it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from telesocial.instances import instance_id, parse_alive, split_instance
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port, open_router, wait_for
from tests.test_launcher import Up, assert_all_gone, pid_gone

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(120)


def test_instance_ids_and_keys() -> None:
    me = instance_id()
    host, pid = split_instance(me)
    assert pid == os.getpid() and host
    assert instance_id(pid=7, host="lab*pc/1") == "lab_pc_1:7"  # safe in one key chunk
    assert parse_alive("robot/alive/safety/pc:12") == ("safety", "pc:12")
    assert parse_alive("robot/alive/router") == ("router", "")


def _service(name: str, endpoint: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", f"services.{name}", "--connect", endpoint, "--robot", "dupbot"]
        + ["--clock", "sim", *args],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_a_second_limiter_is_refused_and_a_forced_one_is_not_obeyed() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    procs: list[subprocess.Popen[str]] = []
    try:
        args = ZenohArgs(mode="client", connect=[endpoint], robot="dupbot", clock="wall")
        with Node("tester", args, handle_signals=False, announce=False, open_timeout=10) as node:
            procs.append(_service("sim", endpoint, "--task", "group", "--pilot-target-only"))
            first = _service("safety", endpoint)
            procs.append(first)

            def instances(service: str) -> list[str]:
                from telesocial.instances import live_instances

                return live_instances(node.session, "dupbot", service).get(service, [])

            assert wait_for(lambda: len(instances("safety")) == 1, timeout=30)
            (obeyed,) = instances("safety")

            stray = _service("safety", endpoint)
            out, _ = stray.communicate(timeout=60)
            assert stray.returncode == 1, out
            assert "safety is already running" in out and obeyed in out
            assert instances("safety") == [obeyed]  # the first goes on

            forced = _service("safety", endpoint, "--allow-duplicate")
            procs.append(forced)
            assert wait_for(lambda: len(instances("safety")) == 2, timeout=30)

            def status() -> dict:
                replies = node.query("sim/control", {"op": "status"})
                return replies[0].data if replies and replies[0].ok else {}

            assert wait_for(lambda: sum(status().get("foreign_commands", {}).values()) > 20, 20)
            state = status()
            assert state["limiter"] == obeyed
            assert list(state["foreign_commands"]) == [
                i for i in instances("safety") if i != obeyed
            ]

            top = subprocess.run(
                [sys.executable, "-m", "telesocial.cli", "top", "--once", "2", "--json"]
                + ["--connect", endpoint, "--robot", "dupbot"],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=60,
            )
            snap = json.loads(top.stdout)
            safety = snap["services"]["safety"]
            assert safety["duplicate"] and sorted(safety["instances"]) == instances("safety")
            text = subprocess.run(
                [sys.executable, "-m", "telesocial.cli", "top", "--once", "2"]
                + ["--connect", endpoint, "--robot", "dupbot"],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=60,
            ).stdout
            assert text.count("DUPLICATE") == 2, text  # both safety rows flagged
    finally:
        for proc in procs:
            _stop(proc)
        router.close()


RELAY = ROOT / "tests" / "fixtures" / "relay_service.py"
#: Two small real services (Nodes) under a launcher; restarted if they exit.
COMPOSE = f"""services:
  zenoh:
    image: eclipse/zenoh:1.10.2
  relay:
    command: [python, {RELAY}]
    restart: unless-stopped
  other:
    command: [python, {RELAY}, --name, other]
    restart: unless-stopped
"""


def _compose(tmp_path: Path) -> Path:
    path = tmp_path / "compose.yaml"
    path.write_text(COMPOSE)
    return path


def _children(up: Up) -> set[int]:
    """The services' pids (not the launcher's)."""
    return {int(m.group(1)) for m in up.matching(r"up +\| started .*, pid (\d+):.*")}


@pytest.mark.parametrize("round_", range(2))
def test_kill_9_of_the_launcher_leaves_no_service(tmp_path: Path, round_: int) -> None:
    up = Up(_compose(tmp_path), "--robot", f"kill{round_}")
    try:
        up.wait_for(r".*relay ready pid=\d+", timeout=60, count=2)
        pids = _children(up)
        assert len(pids) == 2
        started = time.monotonic()
        os.kill(up.proc.pid, signal.SIGKILL)
        assert_all_gone(pids, timeout=2.0)
        print(f"round {round_}: last service gone {time.monotonic() - started:.2f} s after")
    finally:
        up.cleanup()


def test_a_second_up_over_a_live_stack_is_refused_and_the_first_goes_on(tmp_path: Path) -> None:
    compose = _compose(tmp_path)
    first = Up(compose, "--robot", "twice")
    second = None
    try:
        first.wait_for(r".*relay ready pid=\d+", timeout=60, count=2)
        pids = _children(first)
        # Same port: the router is taken; another port with --no-router onto the first's.
        second = Up(compose, "--robot", "twice", port=first.port)
        assert second.wait(timeout=30) == 1
        assert "already running" in second.output and "router" in second.output
        third = Up(
            compose, "--robot", "twice", "--no-router", "--connect", f"tcp/127.0.0.1:{first.port}"
        )
        assert third.wait(timeout=30) == 1 and "already running" in third.output
        assert all(not pid_gone(p) for p in pids) and first.proc.poll() is None
        # --replace stops the old stack first, then starts its own.
        second = Up(compose, "--robot", "twice", "--replace", port=first.port)
        second.wait_for(r".*relay ready pid=\d+", timeout=60, count=2)
        assert first.wait(timeout=15) == 0
        assert_all_gone(pids)
        assert second.signal()[0] == 0
    finally:
        first.cleanup()
        if second is not None:
            second.cleanup()
