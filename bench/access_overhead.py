"""What access control and TLS cost: Node publish → subscribe through three routers.

Side by side in one run, in alternating rounds (machine noise hits all alike),
each router the one `telesocial up` runs, in a process of its own:
- open: `up --no-auth` (no users, no rules; loopback only);
- auth + ACL: users and passwords, the generated deny-by-default rules, plain TCP on loopback;
- auth + ACL + TLS: the same over TLS (what any listener off loopback must be).
The publisher logs in as `policy` and the subscriber as `safety`, on
`policy/cmd_vel`: the control path. Reported per router: µs per publish, latency
p50/p99 at a paced rate, and burst messages/s, with ratios against the open router.
Run: .venv/bin/python bench/access_overhead.py [--messages N] [--rounds R]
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
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.pubsub_overhead import free_port, pct, run_ours  # noqa: E402
from telesocial.node import Node  # noqa: E402
from telesocial.secrets import NONE  # noqa: E402
from telesocial.zenoh_config import ZenohArgs  # noqa: E402

ROBOT = "bench"


def start_router(endpoint: str, extra: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "telesocial.cli", "up", "--only", "", "--robot", ROBOT]
        + ["--router-listen", endpoint, *extra],
        cwd=ROOT,
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    deadline = time.monotonic() + 30
    while "zenoh router listening" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"router did not start: {log.read_text()}")
        time.sleep(0.1)
    return proc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--pace", type=float, default=0.001, help="s between paced sends")
    ns = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="access-bench-"))
    secrets = work / "secrets"
    configs = {
        "open": (f"tcp/127.0.0.1:{free_port()}", ["--no-auth"], Path(NONE)),
        "auth + ACL": (f"tcp/127.0.0.1:{free_port()}", ["--secrets", str(secrets)], secrets),
        "auth + ACL + TLS": (f"tls/127.0.0.1:{free_port()}", ["--secrets", str(secrets)], secrets),
    }
    routers = []
    nodes: dict[str, tuple[Node, Node]] = {}
    results = {k: {"send": [], "lat": [], "rate": []} for k in configs}
    try:
        for i, (name, (endpoint, extra, directory)) in enumerate(configs.items()):
            routers.append(start_router(endpoint, extra, work / f"router-{i}.log"))
            args = ZenohArgs(
                mode="client", connect=[endpoint], robot=ROBOT, secrets=directory, clock="wall"
            )
            pub = Node("policy", args, handle_signals=False).open()
            sub = Node("safety", args, handle_signals=False).open()
            nodes[name] = (pub, sub)
        for r in range(ns.rounds):
            order = list(configs) if r % 2 == 0 else list(reversed(configs))
            for name in order:
                pub, sub = nodes[name]
                send, lat, _ = run_ours(pub, sub, ns.messages, ns.pace)
                _, burst, elapsed = run_ours(pub, sub, ns.messages, 0.0)
                results[name]["send"] += send
                results[name]["lat"] += lat
                results[name]["rate"].append(len(burst) / elapsed)
            print(f"round {r + 1}/{ns.rounds} done", file=sys.stderr)
    finally:
        for pub, sub in nodes.values():
            pub.close()
            sub.close()
        for proc in routers:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=15)

    summary = {
        name: {
            "send_us_p50": pct(res["send"], 0.5),
            "latency_us_p50": pct(res["lat"], 0.5),
            "latency_us_p99": pct(res["lat"], 0.99),
            "burst_msgs_per_s": statistics.median(res["rate"]),
            "delivered": len(res["lat"]),
        }
        for name, res in results.items()
    }
    base = summary["open"]
    print(f"{'':<20}" + "".join(f"{n:>22}" for n in configs))
    for key in ("send_us_p50", "latency_us_p50", "latency_us_p99", "burst_msgs_per_s"):
        cells = "".join(
            f"{summary[n][key]:>13.1f} (x{summary[n][key] / base[key]:.2f})" for n in configs
        )
        print(f"{key:<20}{cells}")
    print(json.dumps({"messages": ns.messages, "rounds": ns.rounds, **summary}))


if __name__ == "__main__":
    main()
