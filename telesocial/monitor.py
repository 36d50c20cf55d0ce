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
                    # The table's rate: a topic that is silent by design says so.
                    "expected": TOPICS[name].rate if name in TOPICS else "",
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
                # Since this monitor saw it come (or go); `uptime_s`: the service's own.
                "for_s": round(now - self.since[(name, instance)], 1),
                "uptime_s": self.nodes.get((name, instance), {}).get("uptime"),
                "pid": self.nodes.get((name, instance), {}).get("pid"),
                "wildcards": {
                    key: sub
                    for key, sub in self.nodes.get((name, instance), {})
                    .get("subscriptions", {})
                    .items()
                    if "*" in key and not key.startswith("alive/")
                },
                "counters": self.nodes.get((name, instance), {}).get("counters", {}),
                # Every message it refused (Node.stats), None until it answered its stats.
                "rejected": self.nodes.get((name, instance), {}).get("rejected"),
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
                # Liveliness, and wildcard subscriptions (the recorder's `**`): not a
                # topic row; a wildcard's counts show on its service's line.
                if name.startswith("alive/") or "*" in name:
                    continue
                total = totals.setdefault(name, {"rejected": 0, "dropped": 0})
                total["rejected"] += int(sub.get("rejected", 0))
                total["dropped"] += int(sub.get("dropped", 0))
        return totals


def _cut(text: str, width: int) -> str:
    return text if len(text) <= width else text[: max(0, width - 1)] + "…"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 60:
        return f"{seconds:.1f}s"
    if seconds < 3600:
        return f"{seconds // 60:.0f}m{seconds % 60:02.0f}s"
    return f"{seconds // 3600:.0f}h{seconds % 3600 // 60:02.0f}m"


def _count(value: int | None) -> str:
    """A count for a column: "-" where a service has not said (no stats yet)."""
    return "-" if value is None else str(value)


def _service_header() -> str:
    """The column names of the service lines, aligned with `render_top`'s rows."""
    return f"  {'SERVICE':<11} {'STATE':<5} {'UP':>7}  {'PID':<9} {'REJ':>5}  WILDCARDS; LOOPS"


def render_top(
    snapshot: dict[str, Any], color: bool = False, width: int = 80, height: int | None = None
) -> str:
    """The text screen of `telesocial top`, at most `width` columns (80 by default) and,
    given a `height`, that many lines: topics with no messages are then folded into one
    line, and the rest cut with a count. `color`: duplicates in red (a terminal)."""
    width = max(60, width)
    lines = [f"telesocial top — robot {snapshot['robot']}"]
    services = snapshot["services"]
    lines.append(
        f"SERVICES ({sum(s['alive'] for s in services.values())} alive)"
        "    UP = its uptime; REJ = messages it refused"
    )
    if not services:
        lines.append("  (none seen yet)")
    else:
        lines.append(_service_header())
    for name, svc in services.items():
        for instance in svc["by_instance"]:
            one = svc["by_instance"][instance]
            if not one["alive"] and svc["alive"]:
                continue  # an instance that went while another runs: not news
            state = "alive" if one["alive"] else "GONE "
            up = _duration(one.get("uptime_s") if one["alive"] else one["for_s"])
            loops = ", ".join(
                f"{loop} {info['ticks']} ticks {info['overruns']} over"
                for loop, info in one["loops"].items()
            )
            wild = ", ".join(
                f"{key} rej {sub.get('rejected', 0)} drop {sub.get('dropped', 0)}"
                for key, sub in one.get("wildcards", {}).items()
            )
            pid = f"pid {one['pid']}" if one["pid"] else ""
            rej = _count(one.get("rejected"))
            detail = "; ".join(x for x in (wild, loops) if x)  # drops first: they matter more
            line = f"  {name:<11} {state} {up:>7}  {pid:<9} {rej:>5}  {detail}"
            line = _cut(line.rstrip(), width)
            if svc["duplicate"] and one["alive"]:
                flag = f"DUPLICATE ({len(svc['instances'])}: {instance})"
                line = _cut(line, width - len(flag) - 2) + "  "
                line += f"\x1b[1;31m{flag}\x1b[0m" if color else flag
            lines.append(line)
    name_w = max(22, min(40, width - 57))
    lines.append(
        f"  {'TOPIC':<{name_w}} {'TYPE':<15} {'RATE':>7} {'AGE':>7} {'COUNT':>7}"
        f" {'BAD':>4} {'REJ':>4} {'DROP':>4}"
    )
    footer = "  BAD: not the topic's type, on the wire; REJ/DROP: by its subscribers"
    rows = []
    quiet = []
    for name, t in snapshot["topics"].items():
        kind = _cut(t["type"].removeprefix("telesocial.") or "?", 15)
        head = f"  {_cut(name, name_w):<{name_w}} {kind:<15} "
        expected = t.get("expected", "")
        if not t["count"] and not t["rejected"] and not t["dropped"]:
            # Nothing heard: say when this topic speaks (an e-stop only on an e-stop, the
            # pilot's commands only while a pilot drives), not a bare 0 Hz.
            quiet.append(f"{name} ({expected})" if expected else name)
            rows.append(_cut(head + f"none yet; {expected or 'not in the topic table'}", width))
            continue
        age = f"{t['age_s']:.2f}s" if t["age_s"] is not None else "-"
        rows.append(
            head + f"{t['rate_hz']:>5.1f}Hz {age:>7} "
            f"{t['count']:>7} {t['bad']:>4} {t['rejected']:>4} {t['dropped']:>4}"
        )
    if not rows:
        rows = ["  (no messages yet)"]
    if height is not None:
        room = height - len(lines) - 1  # the footer
        if len(rows) > room:
            # Fold the topics nothing was heard on into one line, then cut the rest.
            rows = [r for r in rows if "none yet; " not in r]
            if quiet:
                rows.append(_cut(f"  silent: {', '.join(quiet)}", width))
        if len(rows) > room:
            hidden = len(rows) - room + 1
            rows = rows[: room - 1] + [f"  … {hidden} more (a taller terminal, or top --json)"]
    lines += rows
    lines.append(footer)
    return "\n".join(lines)
