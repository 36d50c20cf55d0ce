"""What `telesocial top` knows: live services, and every topic's rate, age and rejections.

A plain class fed by a Node's raw subscription, liveliness watch and the
`node/*/stats` queries, so it is tested without a terminal and rendered by
`render_top` as text or by `snapshot` as JSON.

Services are counted by instance (`<host>:<pid>`, telesocial/instances.py): two
live instances of one service under one robot is a fault, and `top` flags it
(DUPLICATE, in red on a terminal) rather than showing one live service.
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
        #: service -> instance -> alive, and since when (this monitor's clock).
        self.alive: dict[str, dict[str, bool]] = {}
        self.since: dict[tuple[str, str], float] = {}
        #: The last stats each instance answered (node/<service>/stats), by (service, instance).
        self.nodes: dict[tuple[str, str], dict[str, Any]] = {}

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

    def on_alive(self, service: str, instance: str, alive: bool) -> None:
        with self._lock:
            self.alive.setdefault(service, {})[instance] = alive
            self.since[(service, instance)] = self._clock()

    def on_node_stats(self, service: str, stats: dict[str, Any]) -> None:
        with self._lock:
            self.nodes[(service, str(stats.get("instance", "")))] = stats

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
                name: self._service(name, instances, now)
                for name, instances in sorted(self.alive.items())
            }
        return {"robot": self.robot, "time": now, "services": services, "topics": topics}

    def _service(self, name: str, instances: dict[str, bool], now: float) -> dict[str, Any]:
        """One service's entry: alive if any instance is, every instance, duplicates flagged."""
        live = sorted(i for i, alive in instances.items() if alive)
        by_instance = {
            instance: {
                "alive": alive,
                "for_s": round(now - self.since[(name, instance)], 1),
                "pid": self.nodes.get((name, instance), {}).get("pid"),
                "counters": self.nodes.get((name, instance), {}).get("counters", {}),
                "loops": self.nodes.get((name, instance), {}).get("loops", {}),
            }
            for instance, alive in sorted(instances.items())
        }
        shown = by_instance[live[0] if live else sorted(instances)[-1]]
        return {
            **shown,
            "alive": bool(live),
            "instances": live,
            "duplicate": len(live) > 1,
            "by_instance": by_instance,
        }

    def _reported_by_nodes(self) -> dict[str, dict[str, int]]:
        """Rejections and drops the services counted on their own subscriptions."""
        totals: dict[str, dict[str, int]] = {}
        for (service, instance), stats in self.nodes.items():
            if not self.alive.get(service, {}).get(instance, False):
                continue
            for name, sub in stats.get("subscriptions", {}).items():
                if name.startswith("alive/"):
                    continue
                total = totals.setdefault(name, {"rejected": 0, "dropped": 0})
                total["rejected"] += int(sub.get("rejected", 0))
                total["dropped"] += int(sub.get("dropped", 0))
        return totals


def render_top(snapshot: dict[str, Any], color: bool = False) -> str:
    """The text screen of `telesocial top`; `color`: duplicates in red (a terminal)."""
    lines = [f"telesocial top — robot {snapshot['robot']}", ""]
    services = snapshot["services"]
    lines.append(f"SERVICES ({sum(s['alive'] for s in services.values())} alive)")
    if not services:
        lines.append("  (none seen yet)")
    for name, svc in services.items():
        for instance in svc["by_instance"]:
            one = svc["by_instance"][instance]
            if not one["alive"] and svc["alive"]:
                continue  # an instance that went while another runs: not news
            state = "alive" if one["alive"] else "GONE "
            loops = ", ".join(
                f"{loop}: {info['ticks']} ticks {info['overruns']} overruns"
                for loop, info in one["loops"].items()
            )
            pid = f"pid {one['pid']}" if one["pid"] else ""
            line = f"  {name:<16} {state} {one['for_s']:>7.1f}s  {pid:<10} {loops}".rstrip()
            if svc["duplicate"] and one["alive"]:
                flag = f"DUPLICATE ({len(svc['instances'])} instances: {instance})"
                line += "  " + (f"\x1b[1;31m{flag}\x1b[0m" if color else flag)
            lines.append(line)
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
