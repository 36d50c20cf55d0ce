"""A service's own code on raw zenoh-python: the floor of bench/control_path.py.

`RawNode` offers what the perception, policy and safety `start()` functions use
of a Node (publish, subscribe, queryable, every, count, clock, instance), with
nothing of the Node's in between: no validation on publish, no bounded inbox
or worker thread (handlers run on Zenoh's callback thread), no liveliness.
The computation is the services' own, unchanged; only the plumbing differs.

    python bench/raw_node.py perception|policy|safety --connect EP --robot R [service flags]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from schemas.codec import decode, encode
from schemas.messages import Header, Message
from schemas.topics import TOPICS
from telesocial.clock import StackClock
from telesocial.endpoints import _PRIORITY
from telesocial.loop import RateLoop


class RawNode:
    def __init__(self, session: zenoh.Session, robot: str, service: str) -> None:
        self.session = session
        self.robot = robot
        self.service = service
        self.clock = StackClock("wall")
        self.instance = f"raw:{os.getpid()}"
        self.stop = threading.Event()
        self._publishers: dict[str, Any] = {}
        self._keep: list[Any] = []

    def _key(self, name: str) -> str:
        return f"{self.robot}/{name}"

    def header(self) -> Header:
        return Header(stamp=self.clock.now())

    def publish(self, name: str, message: Message) -> None:
        pub = self._publishers.get(name)
        if pub is None:
            qos = TOPICS[name].qos
            pub = self.session.declare_publisher(
                self._key(name),
                priority=_PRIORITY[qos.priority],
                express=qos.express,
                congestion_control=zenoh.CongestionControl.BLOCK
                if qos.block_when_congested
                else zenoh.CongestionControl.DROP,
            )
            self._publishers[name] = pub
        pub.put(encode(message, check=False))

    def subscribe(self, name: str, handler: Callable[[Any], object], capacity: int = 0) -> None:
        kind = TOPICS[name].type
        self._keep.append(
            self.session.declare_subscriber(
                self._key(name), lambda s: handler(decode(s.payload.to_bytes(), kind))
            )
        )

    def queryable(self, name: str, handler: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
        def answer(query: zenoh.Query) -> None:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            query.reply(self._key(name), json.dumps(handler(json.loads(raw) if raw else {})))

        self._keep.append(self.session.declare_queryable(self._key(name), answer))

    def every(self, period: float, fn: Callable[[], object], name: str | None = None) -> RateLoop:
        return RateLoop(name or "loop", period, fn, self.stop).start()

    def count(self, _name: str, _n: int = 1) -> None:
        pass


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    service, rest = argv[0], argv[1:]
    module = importlib.import_module(f"services.{service}.__main__")
    parser = argparse.ArgumentParser(prog=f"raw_node {service}")
    parser.add_argument("--connect", required=True)
    parser.add_argument("--robot", required=True)
    module.add_args(parser) if hasattr(module, "add_args") else None
    ns = parser.parse_args(rest)
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([ns.connect]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    node = RawNode(session, ns.robot, service)
    signal.signal(signal.SIGTERM, lambda *_: node.stop.set())
    signal.signal(signal.SIGINT, lambda *_: node.stop.set())
    module.start(node, ns)
    print(f"raw {service} ready", flush=True)
    node.stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
