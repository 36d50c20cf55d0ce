"""kill -9 of `telesocial up`: how long until the last service it started is gone.

Each round starts the repo's own stack (compose.yaml: sim, perception, policy,
safety, recorder) on a free port under a robot prefix of its own, waits until
every service is serving (its liveliness token), SIGKILLs the launcher, and
times until no service pid is left (30 s at most: then it kills them itself
and counts the round as failed). Before the lifeline (telesocial/lifeline.py)
no service ever went: they kept retrying the router.

    python bench/launcher_kill.py --rounds 20
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.helpers import free_port  # noqa: E402
from tests.test_launcher import pid_gone  # noqa: E402

SERVICES = {"sim", "perception", "policy", "safety", "recorder"}


def alive(port: int, robot: str, secrets: Path) -> set[str]:
    from telesocial.launcher import find_stack
    from telesocial.secrets import Secrets

    return set(find_stack([f"tcp/127.0.0.1:{port}"], robot, Secrets(secrets))) & SERVICES


def one_round(index: int, workdir: Path) -> float:
    port, robot = free_port(), f"kill{index}"
    log = (workdir / f"up-{index}.log").open("w+")
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "telesocial.cli", "up", str(REPO / "compose.yaml")]
        + ["--router-listen", f"tcp/127.0.0.1:{port}", "--robot", robot]
        + ["--secrets", str(workdir / "secrets")],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while alive(port, robot, workdir / "secrets") != SERVICES:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"round {index}: the stack did not come up; see {log.name}")
            time.sleep(0.2)
        log.flush()
        text = Path(log.name).read_text()
        pids = {int(p) for p in re.findall(r"started \w+(?: \(restart \d+\))?, pid (\d+)", text)}
        started = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        while not all(pid_gone(p) for p in pids):
            if time.monotonic() - started > 30:
                for p in pids:
                    if not pid_gone(p):
                        os.kill(p, signal.SIGKILL)
                return float("inf")
            time.sleep(0.01)
        return time.monotonic() - started
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        log.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--json", type=Path, default=None, help="also write the times here")
    ns = parser.parse_args()
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(ns.rounds):
            seconds = one_round(i, Path(tmp))
            times.append(seconds)
            print(f"round {i + 1}/{ns.rounds}: last service gone {seconds:.3f} s after kill -9")
    ordered = sorted(times)
    summary = {
        "rounds": len(times),
        "max_s": round(max(times), 3),
        "median_s": round(ordered[len(ordered) // 2], 3),
        "min_s": round(min(times), 3),
        "within_2_s": sum(t <= 2.0 for t in times),
    }
    print(json.dumps(summary))
    if ns.json is not None:
        ns.json.write_text(json.dumps({**summary, "times_s": times}, indent=2) + "\n")
    return 0 if summary["within_2_s"] == len(times) else 1


if __name__ == "__main__":
    sys.exit(main())
