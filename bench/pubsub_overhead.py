"""Per-message cost of Node.publish + Node.subscribe against raw zenoh-python put/subscribe.

Both run in this one process, through one in-process router on loopback, in
alternating rounds so that machine noise hits both alike. Reported:
- send cost: µs per publish call (ours validates and encodes; raw puts bytes);
- latency: publish → handler, p50/p99, at a paced rate (the control path case);
- burst: messages/s delivered when sent back to back.
Run: .venv/bin/python bench/pubsub_overhead.py [--messages N] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import threading
import time
from pathlib import Path

import msgspec
import zenoh

from schemas import Header, Twist
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def message(i: int) -> Twist:
    return Twist(
        header=Header(stamp=time.time()), v=0.001 * i, omega=0.0, source="bench", policy="x"
    )


class Sink:
    """Collects arrival times; `done` fires at the expected count."""

    def __init__(self, expected: int) -> None:
        self.expected = expected
        self.latencies: list[float] = []
        self.done = threading.Event()
        self.last = time.perf_counter()

    def arrive(self, sent: float) -> None:
        self.last = time.perf_counter()
        self.latencies.append(self.last - sent)
        if len(self.latencies) >= self.expected:
            self.done.set()

    def wait(self, quiet: float = 2.0) -> None:
        """Until all arrived, or nothing arrived for `quiet` s (some were lost)."""
        seen = -1
        while not self.done.wait(quiet) and len(self.latencies) != seen:
            seen = len(self.latencies)


def run_ours(pub: Node, sub: Node, n: int, pace: float) -> tuple[list[float], list[float], float]:
    sink = Sink(n)
    sent_at: dict[int, float] = {}
    subscription = sub.subscribe(
        "policy/cmd_vel", lambda m: sink.arrive(sent_at[m.header.seq]), capacity=n
    )
    publisher = pub.publisher("policy/cmd_vel")
    publisher.seq = 0
    time.sleep(0.3)
    send_costs = []
    started = time.perf_counter()
    for i in range(n):
        msg = message(i)
        t0 = time.perf_counter()
        sent_at[i] = t0
        publisher.publish(msg)
        send_costs.append(time.perf_counter() - t0)
        if pace:
            time.sleep(pace)
    sink.wait()
    elapsed = sink.last - started
    subscription.undeclare()
    return send_costs, sink.latencies, elapsed


def run_raw(
    pub: zenoh.Session, sub: zenoh.Session, n: int, pace: float
) -> tuple[list[float], list[float], float]:
    """The baseline: bytes encoded once up front, decoded by nobody."""
    sink = Sink(n)
    sent_at: dict[int, float] = {}
    key = "bench/raw/cmd_vel"
    payloads = [msgspec.json.encode(message(i)) for i in range(n)]
    index = {p: i for i, p in enumerate(payloads)}
    zsub = sub.declare_subscriber(key, lambda s: sink.arrive(sent_at[index[s.payload.to_bytes()]]))
    # The same QoS as ours on policy/cmd_vel, so only the wrapper differs.
    zpub = pub.declare_publisher(
        key,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )
    time.sleep(0.3)
    send_costs = []
    started = time.perf_counter()
    for i in range(n):
        t0 = time.perf_counter()
        sent_at[i] = t0
        zpub.put(payloads[i])
        send_costs.append(time.perf_counter() - t0)
        if pace:
            time.sleep(pace)
    sink.wait()
    elapsed = sink.last - started
    zsub.undeclare()
    zpub.undeclare()
    return send_costs, sink.latencies, elapsed


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--pace", type=float, default=0.001, help="s between paced sends")
    ns = parser.parse_args()

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router_cfg = ZenohArgs(mode="router", connect=[], listen=[endpoint]).zenoh_config()
    router = zenoh.open(router_cfg)
    # An open router of its own: no credentials, whatever ./.secrets holds.
    args = ZenohArgs(mode="client", connect=[endpoint], robot="bench", secrets=Path("none"))
    results: dict[str, dict[str, list[float]]] = {
        k: {"send": [], "lat": [], "rate": [], "burst_lost": []} for k in ("ours", "raw")
    }
    with Node("pub", args, handle_signals=False) as pub, Node("sub", args) as sub:
        raw_pub, raw_sub = zenoh.open(args.zenoh_config()), zenoh.open(args.zenoh_config())
        try:
            for r in range(ns.rounds):
                for name in ("ours", "raw") if r % 2 == 0 else ("raw", "ours"):
                    fn = run_ours if name == "ours" else run_raw
                    pair = (pub, sub) if name == "ours" else (raw_pub, raw_sub)
                    send, lat, _ = fn(*pair, ns.messages, ns.pace)  # type: ignore[arg-type]
                    _, burst_lat, burst_elapsed = fn(*pair, ns.messages, 0.0)  # type: ignore[arg-type]
                    results[name]["send"] += send
                    results[name]["lat"] += lat
                    results[name]["rate"].append(len(burst_lat) / burst_elapsed)
                    results[name]["burst_lost"].append(ns.messages - len(burst_lat))
        finally:
            raw_pub.close()
            raw_sub.close()
    router.close()

    summary = {}
    for name, res in results.items():
        summary[name] = {
            "send_us_p50": pct(res["send"], 0.5),
            "latency_us_p50": pct(res["lat"], 0.5),
            "latency_us_p99": pct(res["lat"], 0.99),
            "burst_msgs_per_s": statistics.median(res["rate"]),
            "delivered": len(res["lat"]),
            "burst_lost": sum(res["burst_lost"]),
        }
    ours, raw = summary["ours"], summary["raw"]
    print(f"{'':<22}{'ours':>12}{'raw zenoh':>12}{'ratio':>8}")
    for k in ("send_us_p50", "latency_us_p50", "latency_us_p99", "burst_msgs_per_s"):
        print(f"{k:<22}{ours[k]:>12.1f}{raw[k]:>12.1f}{ours[k] / raw[k]:>8.2f}")
    print(f"{'burst lost':<22}{ours['burst_lost']:>12}{raw['burst_lost']:>12}")
    overhead = ours["latency_us_p50"] - raw["latency_us_p50"]
    print(f"per-message overhead (latency p50, ours - raw): {overhead:.1f} µs")
    print(json.dumps({"messages": ns.messages, "rounds": ns.rounds, **summary}))


if __name__ == "__main__":
    main()
