"""Small helpers shared by tests (importable as `tests.helpers`)."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from schemas.messages import Header, Track, Tracks

#: Wall-clock bounds in tests are the spec's figure times this: a loaded 2-core
#: machine (a CPU hog beside the suite) runs a Python process at half speed or
#: worse. The tests still catch what they guard (a hang, a 30 s stall, a missed
#: deadline by seconds); bench/ and the tests' printed figures measure the speed.
LOADED = 2.5


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def open_router(endpoint: str) -> zenoh.Session:
    """A Zenoh router in this process, listening on `endpoint`, multicast scouting off."""
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def wait_for(predicate: Callable[[], bool], timeout: float = 5.0, step: float = 0.01) -> bool:
    """Poll `predicate` until it holds or `timeout` s pass; the last answer."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


def collect_short_episodes(
    path: Path, task: str, steps: int, seed: int, episode_seconds: float
) -> Path:
    """A real lockstep recording of `steps` steps in episodes of `episode_seconds`."""
    from evaluation.collect import collect
    from services.sim.stepper import SimConfig
    from telesocial.config import with_overrides

    config = with_overrides(SimConfig(), {"world": {"duration": {task: episode_seconds}}})
    collect(task, steps, seed, path, config=config, progress=False)  # type: ignore[arg-type]
    return path


def terminate(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    """SIGTERM to a process we started, SIGKILL if it has not exited within `timeout`."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def track_stream(n: int, seed: int = 0) -> list[Tracks]:
    """Two people drifting around the robot, the first one the target."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        tracks = []
        for pid, (r0, p0) in enumerate(((1.6, 0.3), (2.4, -0.8)), start=1):
            rho = r0 + 0.4 * math.sin(i / 9 + pid) + 0.02 * rng.standard_normal()
            phi = p0 + 0.5 * math.cos(i / 13 + pid)
            tracks.append(
                Track(
                    id=pid,
                    rho=rho,
                    phi=phi,
                    rho_dot=0.0,
                    phi_dot=0.0,
                    x=rho * math.cos(phi),
                    y=rho * math.sin(phi),
                    vx=0.2 * math.cos(i / 5),
                    vy=0.2 * math.sin(i / 7),
                    confidence=0.9,
                    age=i * 0.1,
                    is_target=pid == 1,
                )
            )
        out.append(Tracks(header=Header(stamp=0.1 * i, seq=i), tracks=tracks, target_id=1))
    return out
