"""What `telesocial top` knows: live services, and every topic's rate, age and rejections.

A plain class fed by a Node's raw subscription, liveliness watch and the
`node/*/stats` queries, so it is tested without a terminal and rendered by
`render_top` as text or by `snapshot` as JSON.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from schemas.codec import decode
from schemas.errors import SchemaError
from schemas.topics import TOPICS, relative

#: Rates are measured over this window (seconds).
RATE_WINDOW = 5.0


@dataclass
class TopicStats:
    count: int = 0
    rejected: int = 0  # seen by this monitor: bytes that do not decode as the topic's type
    last: float = 0.0
    last_error: str = ""
    arrivals: deque[float] = field(default_factory=deque)

    def rate(self, now: float) -> float:
        while self.arrivals and self.arrivals[0] < now - RATE_WINDOW:
            self.arrivals.popleft()
        if len(self.arrivals) < 2:
            return 0.0
        span = max(now - self.arrivals[0], self.arrivals[-1] - self.arrivals[0])
        return (len(self.arrivals) - 1) / span if span > 0 else 0.0


class TopModel:
    """Thread-safe tallies of one robot's topics and services."""

    def __init__(self, robot: str, clock: Any = time.time) -> None:
        self.robot = robot
        self._clock = clock
        self._lock = threading.Lock()
        self.topics: dict[str, TopicStats] = {}
        self.alive: dict[str, bool] = {}
        self.since: dict[str, float] = {}
        #: The last stats each service answered (node/<service>/stats).
        self.nodes: dict[str, dict[str, Any]] = {}

    def on_sample(self, key: str, payload: bytes, received: float | None = None) -> None:
        name = relative(self.robot, key)
        if name is None:
            return
        now = self._clock() if received is None else received
        with self._lock:
            stats = self.topics.setdefault(name, TopicStats())
            stats.count += 1
            stats.last = now
            stats.arrivals.append(now)
        spec = TOPICS.get(name)
        if spec is None:
            return  # not a table topic: counted, but there is no type to check
        try:
            decode(payload, spec.type)
        except SchemaError as exc:
            with self._lock:
                stats.rejected += 1
                stats.last_error = str(exc)

    def on_alive(self, service: str, alive: bool) -> None:
        with self._lock:
            self.alive[service] = alive
            self.since[service] = self._clock()

    def on_node_stats(self, service: str, stats: dict[str, Any]) -> None:
        with self._lock:
            self.nodes[service] = stats

    def snapshot(self) -> dict[str, Any]:
        """Everything, as plain data: what `top --json` prints."""
        now = self._clock()
        with self._lock:
            reported = self._reported_by_nodes()
            topics = {}
            for name in sorted(set(self.topics) | set(reported)):
                stats = self.topics.get(name, TopicStats())
                by_nodes = reported.get(name, {})
                topics[name] = {
                    "type": TOPICS[name].type.schema_name if name in TOPICS else "",
                    "count": stats.count,
                    "rate_hz": round(stats.rate(now), 2),
                    "age_s": round(now - stats.last, 3) if stats.count else None,
                    # On the wire: bytes that do not decode, as this monitor saw them.
                    "bad": stats.rejected,
                    # By the services: summed over every subscriber of the topic.
                    "rejected": by_nodes.get("rejected", 0),
                    "dropped": by_nodes.get("dropped", 0),
                    "last_error": stats.last_error,
                }
            services = {
                name: {
                    "alive": alive,
                    "for_s": round(now - self.since[name], 1),
                    "pid": self.nodes.get(name, {}).get("pid"),
                    "counters": self.nodes.get(name, {}).get("counters", {}),
                    "loops": self.nodes.get(name, {}).get("loops", {}),
                }
                for name, alive in sorted(self.alive.items())
            }
        return {"robot": self.robot, "time": now, "services": services, "topics": topics}

    def _reported_by_nodes(self) -> dict[str, dict[str, int]]:
        """Rejections and drops the services counted on their own subscriptions."""
        totals: dict[str, dict[str, int]] = {}
        for service, stats in self.nodes.items():
            if not self.alive.get(service, False):
                continue
            for name, sub in stats.get("subscriptions", {}).items():
                if name.startswith("alive/"):
                    continue
                total = totals.setdefault(name, {"rejected": 0, "dropped": 0})
                total["rejected"] += int(sub.get("rejected", 0))
                total["dropped"] += int(sub.get("dropped", 0))
        return totals


def render_top(snapshot: dict[str, Any]) -> str:
    """The text screen of `telesocial top`."""
    lines = [f"telesocial top — robot {snapshot['robot']}", ""]
    services = snapshot["services"]
    lines.append(f"SERVICES ({sum(s['alive'] for s in services.values())} alive)")
    if not services:
        lines.append("  (none seen yet)")
    for name, svc in services.items():
        state = "alive" if svc["alive"] else "GONE "
        loops = ", ".join(
            f"{loop}: {info['ticks']} ticks {info['overruns']} overruns"
            for loop, info in svc["loops"].items()
        )
        pid = f"pid {svc['pid']}" if svc["pid"] else ""
        lines.append(f"  {name:<16} {state} {svc['for_s']:>7.1f}s  {pid:<10} {loops}".rstrip())
    lines.append("")
    lines.append(
        f"  {'TOPIC':<26} {'TYPE':<20} {'RATE':>8} {'AGE':>8} {'COUNT':>8}"
        f" {'BAD':>5} {'REJ':>5} {'DROP':>5}"
    )
    if not snapshot["topics"]:
        lines.append("  (no messages yet)")
    for name, t in snapshot["topics"].items():
        age = f"{t['age_s']:.2f}s" if t["age_s"] is not None else "-"
        lines.append(
            f"  {name:<26} {t['type'].removeprefix('telesocial.'):<20} {t['rate_hz']:>6.1f}Hz "
            f"{age:>8} {t['count']:>8} {t['bad']:>5} {t['rejected']:>5} {t['dropped']:>5}"
        )
    lines.append("")
    lines.append(
        "  BAD: seen on the wire not matching the topic's type; REJ/DROP: rejected by, or"
        " dropped from the full queues of, the services subscribed (summed)"
    )
    return "\n".join(lines)
