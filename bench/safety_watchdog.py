"""The safety watchdog under a dying policy: `kill -9` and `SIGSTOP`, N times each.

    .venv/bin/python bench/safety_watchdog.py [--rounds 100] [--accel 0.6]

Runs an in-process Zenoh router on loopback, the real safety service and a
policy process (tests/fixtures/policy_publisher.py, policy/cmd_vel at 10 Hz,
v = 0.5) per round, while this process publishes empty sensors/laser frames at
10 Hz (so only the command goes stale) and listens to base/cmd_vel. Each round
waits for the base command to reach 0.5 m/s, signals the policy, and measures
the time from the signal to the first base/cmd_vel with v == 0. The kill -9
and SIGSTOP series run side by side under two robot prefixes. The next policy
process is started while the current one runs, so a process start is never
in the measured path. Prints min / median / p95 / max per signal and the bound
(fresh time + ramp from 0.5 m/s + one period + 0.1 s transport margin).

tests/test_safety_service.py uses the same harness with 20 rounds each.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from schemas.codec import decode  # noqa: E402
from schemas.messages import Detections, Header, Twist  # noqa: E402
from services.safety.config import SafetyConfig  # noqa: E402
from telesocial.config import from_dict  # noqa: E402
from telesocial.node import Node, RawSample  # noqa: E402
from telesocial.zenoh_config import ZenohArgs  # noqa: E402

POLICY = ROOT / "tests" / "fixtures" / "policy_publisher.py"
POLICY_V = 0.5
#: Loopback transport and scheduling on a busy 2-core machine.
MARGIN = 0.1


def bound(config: SafetyConfig, v: float = POLICY_V) -> float:
    """The latest a zero may come: fresh time, the decel ramp from v, a period, a margin."""
    return config.fresh_time + v / config.decel + config.period + MARGIN


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")


def _wait_line(proc: subprocess.Popen[str], marker: str, timeout: float = 30.0) -> None:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if marker in line:
            return
    proc.kill()
    proc.wait()
    raise RuntimeError(f"no {marker!r} from pid {proc.pid}: {''.join(seen)[-2000:]}")


@dataclass
class Harness:
    """One safety service under one robot prefix, and the policies it outlives."""

    endpoint: str
    robot: str
    overrides: dict[str, object] = field(default_factory=dict)
    latencies: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.config = from_dict(SafetyConfig, self.overrides)
        self._samples: list[tuple[float, float]] = []  # (receipt wall time, v)
        self._cond = threading.Condition()
        self._procs: list[subprocess.Popen[str]] = []
        self._cfg_file = tempfile.NamedTemporaryFile("w", suffix=".json", delete=False)
        json.dump(self.overrides, self._cfg_file)
        self._cfg_file.close()
        args = ZenohArgs(mode="client", connect=[self.endpoint], robot=self.robot)
        self.node = Node("watchdog-bench", args, handle_signals=False, announce=False)

    def _flags(self) -> list[str]:
        return ["--connect", self.endpoint, "--robot", self.robot]

    def _spawn(self, argv: list[str]) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            [sys.executable, *argv, *self._flags()],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=_env(),
            cwd=ROOT,
        )
        self._procs.append(proc)
        return proc

    def _on_base(self, raw: RawSample) -> None:
        twist = decode(raw.payload, Twist)
        with self._cond:
            self._samples.append((raw.received, twist.v))
            self._cond.notify_all()

    def _wait(self, predicate: object, timeout: float) -> tuple[float, float] | None:
        """The first sample (from the last `start` index) that satisfies predicate."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for sample in self._samples[self._scan :]:
                    if predicate(sample):  # type: ignore[operator]
                        return sample
                self._scan = len(self._samples)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def open(self) -> Harness:
        self.node.open()
        self.node.subscribe_raw(self.node.key("base/cmd_vel"), self._on_base)
        laser = Detections(header=Header(), sensor="laser")
        self.node.every(0.1, lambda: self.node.publish("sensors/laser", laser), name="laser")
        self.safety = self._spawn(["-m", "services.safety", "--safety-config", self._cfg_file.name])
        self._scan = 0
        if self._wait(lambda s: True, 30.0) is None:
            raise RuntimeError(f"the safety service never published: {self._drain(self.safety)}")
        self._next = self._spawn(self._policy_argv())
        return self

    @staticmethod
    def _policy_argv() -> list[str]:
        # The next round's policy starts while this round's runs, waiting on its stdin:
        # two instances of one service under one robot, on purpose (telesocial/instances.py).
        return [str(POLICY), "--v", str(POLICY_V), "--allow-duplicate"]

    def _drain(self, proc: subprocess.Popen[str]) -> str:
        if proc.poll() is None:
            proc.kill()
        out, _ = proc.communicate(timeout=5)
        return (out or "")[-2000:]

    def round(self, signum: int) -> float:
        """One policy process: run it up to speed, signal it, time the stop."""
        proc = self._next
        _wait_line(proc, "policy ready")
        self._next = self._spawn(self._policy_argv())  # overlaps this round
        with self._cond:
            self._scan = len(self._samples)
        assert proc.stdin is not None
        proc.stdin.write("go\n")
        proc.stdin.flush()
        if self._wait(lambda s: s[1] >= POLICY_V - 1e-9, 10.0) is None:
            raise RuntimeError("the base command never reached the policy's speed")
        signalled = time.time()
        os.kill(proc.pid, signum)
        with self._cond:
            self._scan = len(self._samples)
        zero = self._wait(lambda s: s[0] >= signalled and s[1] == 0.0, 10.0)
        if signum == signal.SIGSTOP:
            os.kill(proc.pid, signal.SIGCONT)
        proc.kill()
        proc.wait()
        if zero is None:
            raise RuntimeError("base/cmd_vel never reached zero")
        latency = zero[0] - signalled
        self.latencies.append(latency)
        return latency

    def close(self) -> None:
        for proc in self._procs:
            if proc.poll() is None:
                if proc is self.safety:
                    proc.send_signal(signal.SIGTERM)
                    try:
                        proc.wait(timeout=5)
                        continue
                    except subprocess.TimeoutExpired:
                        pass
                proc.kill()
                proc.wait()
        self.node.close()
        os.unlink(self._cfg_file.name)


def summary(name: str, latencies: list[float], limit: float) -> str:
    ordered = sorted(latencies)
    p95 = ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))]
    return (
        f"{name} x{len(ordered)}: signal -> base v == 0 after "
        f"min {ordered[0]:.3f} s, median {statistics.median(ordered):.3f} s, "
        f"p95 {p95:.3f} s, max {ordered[-1]:.3f} s (bound {limit:.3f} s)"
    )


def run_series(
    endpoint: str, rounds: int, overrides: dict[str, object] | None = None
) -> dict[str, list[float]]:
    """kill -9 and SIGSTOP series side by side; their latencies by signal name."""
    harnesses = {
        "SIGKILL": Harness(endpoint, "wdkill", dict(overrides or {})),
        "SIGSTOP": Harness(endpoint, "wdstop", dict(overrides or {})),
    }
    errors: list[BaseException] = []

    def series(name: str, harness: Harness) -> None:
        try:
            for _ in range(rounds):
                harness.round(getattr(signal, name))
        except BaseException as exc:  # reported by the caller
            errors.append(exc)

    try:
        for harness in harnesses.values():
            harness.open()
        threads = [
            threading.Thread(target=series, args=item, name=item[0]) for item in harnesses.items()
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        for harness in harnesses.values():
            harness.close()
    if errors:
        raise errors[0]
    return {name: h.latencies for name, h in harnesses.items()}


def open_router(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def main() -> int:
    # Its own open router: no credentials, whatever ./.secrets holds (its services too).
    os.environ["TELESOCIAL_SECRETS"] = "none"
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--accel", type=float, default=None, help="override SafetyConfig.accel")
    ns = parser.parse_args()
    from tests.helpers import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    overrides: dict[str, object] = {} if ns.accel is None else {"accel": ns.accel}
    router = open_router(endpoint)
    try:
        started = time.monotonic()
        results = run_series(endpoint, ns.rounds, overrides)
    finally:
        router.close()
    limit = bound(from_dict(SafetyConfig, overrides))
    for name, latencies in results.items():
        print(summary(name, latencies, limit))
        print(f"  over the bound: {sum(x > limit for x in latencies)}")
    print(f"wall {time.monotonic() - started:.1f} s")
    return 0 if all(max(x) <= limit for x in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
