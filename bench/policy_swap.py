"""Hot-swap under a live 10 Hz stream: swap latency, gaps, missed ticks; and warm-up vs cap.

    .venv/bin/python bench/policy_swap.py [--swaps 200] [--rate 10]
    .venv/bin/python bench/policy_swap.py --deviation [--steps 3000] [--artifact DIR]

Live mode runs an in-process Zenoh router on loopback and the real policy service
(`python -m services.policy`, a subprocess) over a temporary model directory that
holds a DBSoC and an LSTM artifact (untrained, seeded weights: the cost of a step
does not depend on training). This process publishes perception/tracks at
`--rate` Hz on its own timer thread and asks policy/control to cycle
hardcoded → dbsoc → lstm → … `--swaps` times, one swap 0.2–0.5 s after the last
one's reply. It reports:

- swap latency: from sending the `use` query to receiving the first policy/cmd_vel
  of the new policy (p50, p99, max), first-time loads and kept-warm swaps apart;
- gaps: the largest interval between consecutive policy/cmd_vel, and how many
  exceed 1.5 periods;
- missed ticks: tracks messages (matched by header stamp) that got no command.

Deviation mode (no Zenoh) runs DBSoC on one synthetic stream of `--steps` messages
all along, and again warmed up on only the last K messages before the final one
(what a swap does once the history ring of `warmup_max` = K has overflowed), and
prints max |Δv|, |Δω| of the final command for several K.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from schemas.messages import Header, Track, Tracks, Twist  # noqa: E402
from telesocial.node import Node  # noqa: E402
from telesocial.zenoh_config import ZenohArgs  # noqa: E402


def synthetic_tracks(i: int, stamp: float | None = None) -> Tracks:
    """Message i of a deterministic scene: a target and a bystander drifting around."""
    tracks = []
    for pid, (r0, p0) in enumerate(((1.6, 0.3), (2.4, -0.8)), start=1):
        rho = r0 + 0.4 * math.sin(i / 9 + pid)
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
                age=0.1 * i,
                is_target=pid == 1,
            )
        )
    return Tracks(
        header=Header(stamp=0.1 * i if stamp is None else stamp, seq=i), tracks=tracks, target_id=1
    )


def write_untrained_artifact(
    name: str,
    out: Path,
    task: str = "group",
    edit: Callable[[dict[str, np.ndarray]], None] | None = None,
    created: str = "2000-01-01T00:00:00+00:00",
) -> str:
    """An artifact of an untrained (seeded) `name` policy; its content hash. `edit` may
    change the weights in place before they are written (tests make broken policies)."""
    from services.policy.artifact import write_artifact
    from services.policy.base import LearnedPolicy
    from services.policy.registry import create

    policy = create(name)
    assert isinstance(policy, LearnedPolicy)
    arrays, normalisation = policy.export()
    if edit is not None:
        edit(arrays)
    manifest = {
        "policy": name,
        "task": task,
        "config": policy.config_dict(),
        "normalisation": normalisation,
        "created": created,
    }
    return write_artifact(out, manifest, arrays)


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")


def open_router(endpoint: str) -> Any:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def start_service(router: str, robot: str, model_dir: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.policy",
            "--connect",
            router,
            "--robot",
            robot,
            "--model-dir",
            str(model_dir),
            *extra,
        ],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_until_serving(node: Node, proc: subprocess.Popen[str], timeout: float = 30.0) -> None:
    """Until the service answers a status query; RuntimeError if it exits or takes longer."""
    deadline = time.monotonic() + timeout
    while not [r for r in node.query("policy/control", {"op": "status"}) if r.ok]:
        if time.monotonic() > deadline or proc.poll() is not None:
            raise RuntimeError("the policy service did not come up")
        time.sleep(0.2)


def stop_service(proc: subprocess.Popen[str]) -> str:
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.stderr.read() if proc.stderr else ""


@dataclass
class LiveResult:
    period: float
    latencies: list[tuple[str, bool, float]] = field(default_factory=list)  # (to, cold, s)
    commands: list[tuple[float, float, str]] = field(default_factory=list)  # (recv, stamp, pol)
    sent: list[float] = field(default_factory=list)  # tracks stamps
    #: When each tracks stamp was published (monotonic): the input's own jitter.
    sent_at: dict[float, float] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)

    def gaps(self) -> np.ndarray:
        times = np.array([c[0] for c in self.commands])
        return np.diff(times) if len(times) > 1 else np.zeros(0)

    def delays(self) -> np.ndarray:
        """Per command: tracks published -> command received (s)."""
        return np.array([c[0] - self.sent_at[c[1]] for c in self.commands if c[1] in self.sent_at])

    def policy_gaps(self) -> np.ndarray:
        """How much each command gap exceeds the gap between the tracks it answers: the part
        of a gap the service added. On a loaded machine the publisher's own timer slips
        too, and a gap it caused says nothing about the service."""
        rows = [(c[0], self.sent_at[c[1]]) for c in self.commands if c[1] in self.sent_at]
        return np.array([(r2 - r1) - (s2 - s1) for (r1, s1), (r2, s2) in itertools.pairwise(rows)])

    def missed(self, grace: float = 0.5) -> int:
        got = {c[1] for c in self.commands}
        last = self.sent[-1] if self.sent else 0.0
        return sum(1 for s in self.sent if s not in got and s < last - grace)

    def summary(self) -> dict[str, Any]:
        lat = np.array([x[2] for x in self.latencies]) * 1000
        warm = np.array([x[2] for x in self.latencies if not x[1]]) * 1000
        cold = np.array([x[2] for x in self.latencies if x[1]]) * 1000
        gaps = self.gaps()

        def pct(a: np.ndarray) -> dict[str, float]:
            if len(a) == 0:
                return {}
            p50, p99 = np.percentile(a, [50, 99])
            return {"n": len(a), "p50_ms": p50, "p99_ms": p99, "max_ms": float(a.max())}

        return {
            "swaps": len(self.latencies),
            "latency": pct(lat),
            "latency_kept_warm": pct(warm),
            "latency_first_load": pct(cold),
            "commands": len(self.commands),
            "tracks_sent": len(self.sent),
            "max_gap_ms": float(gaps.max() * 1000) if len(gaps) else 0.0,
            "gaps_over_1.5_periods": int((gaps > 1.5 * self.period).sum()),
            # A gap of more than 1.5 periods that the input did not have: the service's own.
            "service_gaps_over_1.5_periods": int((self.policy_gaps() > 0.5 * self.period).sum()),
            "delay": pct(self.delays() * 1000),
            "missed_ticks": self.missed(),
            "errors": self.errors,
        }


def run_live(
    router: str,
    model_dir: Path,
    swaps: int,
    rate: float = 10.0,
    robot: str = "swapbot",
    cycle: tuple[str, ...] = ("dbsoc", "lstm", "hardcoded"),
    pause: tuple[float, float] = (0.2, 0.5),
    seed: int = 0,
) -> LiveResult:
    """Swap `swaps` times through `cycle` while tracks flow at `rate` Hz."""
    period = 1.0 / rate
    result = LiveResult(period)
    proc = start_service(router, robot, model_dir)
    args = ZenohArgs(mode="client", connect=[router], robot=robot)
    lock = threading.Lock()
    rng = random.Random(seed)
    try:
        with Node("swap-bench", args, handle_signals=False, announce=False) as node:

            def on_cmd(twist: Twist) -> None:
                with lock:
                    result.commands.append((time.monotonic(), twist.header.stamp, twist.policy))

            node.subscribe("policy/cmd_vel", on_cmd, capacity=1024)
            counter = [0]

            def publish_tracks() -> None:
                i = counter[0]
                counter[0] += 1
                stamp = round(1000.0 + i * period, 6)
                with lock:
                    result.sent.append(stamp)
                    result.sent_at[stamp] = time.monotonic()
                node.publish("perception/tracks", synthetic_tracks(i, stamp))

            wait_until_serving(node, proc)  # before the clock starts
            node.every(period, publish_tracks, name="tracks")
            time.sleep(2.0)
            with lock:
                result.commands.clear()  # measure from steady state
                result.sent.clear()
                result.sent_at.clear()
            seen: set[str] = set()
            for k in range(swaps):
                target = cycle[k % len(cycle)]
                cold = target not in seen
                seen.add(target)
                with lock:
                    mark = len(result.commands)
                sent = time.monotonic()
                replies = node.query("policy/control", {"op": "use", "policy": target}, 30.0)
                if not replies or not replies[0].ok or "error" in replies[0].data:
                    result.errors.append(
                        f"swap {k} to {target}: {replies[0].data if replies else 'no reply'}"
                    )
                    continue
                while True:
                    with lock:
                        new = [c for c in result.commands[mark:] if c[2] == target]
                    if new:
                        result.latencies.append((target, cold, new[0][0] - sent))
                        break
                    if time.monotonic() - sent > 30:
                        result.errors.append(f"swap {k} to {target}: no command in 30 s")
                        break
                    time.sleep(0.002)
                time.sleep(rng.uniform(*pause))
            time.sleep(1.0)
    finally:
        stderr = stop_service(proc)
        if proc.returncode not in (0, None):
            result.errors.append(f"service exit {proc.returncode}: {stderr[-2000:]}")
    return result


def deviation(steps: int, caps: list[int], artifact: str | None) -> list[dict[str, Any]]:
    import torch

    from services.policy.registry import create, load_artifact

    torch.set_num_threads(1)
    messages = [synthetic_tracks(i) for i in range(steps)]

    def fresh() -> Any:
        return load_artifact(artifact) if artifact else create("dbsoc")

    policy = fresh()
    for m in messages[:-1]:
        policy.act(m)
    reference = np.array(policy.act(messages[-1]))
    rows = []
    for cap in caps:
        policy = fresh()
        for m in messages[-cap - 1 : -1]:
            policy.act(m)
        out = np.array(policy.act(messages[-1]))
        delta = np.abs(out - reference)
        rows.append({"cap": cap, "max_dv": float(delta[0]), "max_domega": float(delta[1])})
    return rows


def main() -> int:
    # Its own open router: no credentials, whatever ./.secrets holds (its services too).
    os.environ["TELESOCIAL_SECRETS"] = "none"
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--swaps", type=int, default=200)
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--deviation", action="store_true", help="warm-up vs cap, no Zenoh")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--artifact", default=None, help="a trained DBSoC artifact (deviation)")
    ns = parser.parse_args()
    if ns.deviation:
        caps = [c for c in (20, 50, 100, 200, 500, 1000, 2000) if c < ns.steps]
        print(f"DBSoC ({ns.artifact or 'untrained, seeded'}), {ns.steps} steps all along vs")
        print("warmed on the last K only; |delta| of the final command:")
        print(f"{'K':>6} {'dv':>10} {'domega':>10}")
        for row in deviation(ns.steps, caps, ns.artifact):
            print(f"{row['cap']:>6} {row['max_dv']:>10.2e} {row['max_domega']:>10.2e}")
        return 0
    from tests.helpers import free_port

    router = f"tcp/127.0.0.1:{free_port()}"
    session = open_router(router)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            model_dir = Path(tmp)
            for name in ("dbsoc", "lstm"):
                write_untrained_artifact(name, model_dir / f"{name}-group")
            result = run_live(router, model_dir, ns.swaps, ns.rate)
    finally:
        session.close()
    print(json.dumps(result.summary(), indent=2, default=float))
    return 0 if not result.errors else 1


if __name__ == "__main__":
    sys.exit(main())
