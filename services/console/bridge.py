"""The console's one edge to Zenoh: a Node, and the browsers it feeds.

One raw subscription on `<robot>/**` (undecoded: the wire's JSON goes to the
browsers as it is, after it has been checked against its topic's type), the
liveliness watch and the `node/*/stats` poll of `telesocial top` (the same
TopModel, telesocial/monitor.py), and a slow poll of the control queryables'
status, which only the operator role may ask: the console asks as itself and
shows the answer to the people whose panels show it. Each browser is a
Client: its Outbox and its role's topics. A slow browser costs its own
outbox only; the Zenoh workers never wait for one.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from schemas.codec import decode
from schemas.errors import SchemaError
from schemas.messages import Header, Message
from schemas.topics import TOPICS, relative
from services.console.outbox import Outbox
from services.console.views import EVENT_TOPICS, sees_health, topics_for
from telesocial.endpoints import QueryReply
from telesocial.monitor import TopModel
from telesocial.node import Node, RawSample

log = logging.getLogger(__name__)

#: How often health (top's snapshot) and the services' status go to the browsers.
HEALTH_PERIOD = 1.0
#: Events a browser that connects later still finds on its timeline.
TIMELINE = 50
#: The control queryables' status, polled as the console (only operators may ask).
STATUS_QUERIES = ("recorder/control", "safety/control")


@dataclass
class Client:
    user: str
    role: str
    outbox: Outbox
    topics: frozenset[str]


class Bridge:
    """Zenoh in, browsers out; also the Edge (actions.py) requests go out through."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.model = TopModel(node.robot)
        self._lock = threading.Lock()
        self._clients: list[Client] = []
        #: The newest message of every state topic and scene stream, for a new browser.
        self._latest: dict[str, tuple[str, float]] = {}
        self._status: dict[str, Any] = {}
        self._events: deque[dict[str, Any]] = deque(maxlen=TIMELINE)
        self.counters = {"samples": 0, "bad": 0, "forwarded": 0}

    def start(self) -> None:
        self.node.subscribe_raw(self.node.key("**"), self.on_sample, capacity=4096)
        self.node.watch_alive(self.model.on_alive)
        self.node.every(HEALTH_PERIOD, self.push_health, name="console-health")

    # -- Edge ------------------------------------------------------------

    def query(self, name: str, request: dict[str, Any], timeout: float) -> list[QueryReply]:
        return self.node.query(name, request, timeout=timeout)

    def publish(self, name: str, message: Message) -> None:
        self.node.publish(name, message)

    def header(self) -> Header:
        return self.node.header()

    # -- browsers --------------------------------------------------------

    def connect(self, user: str, role: str, outbox: Outbox) -> Client:
        client = Client(user, role, outbox, topics_for(role))
        with self._lock:
            self._clients.append(client)
            latest = dict(self._latest)
            status = dict(self._status)
            events = list(self._events)
        for item in events:
            if item["topic"] in client.topics:
                outbox.event(item)
        for topic, (message, received) in latest.items():
            if topic in client.topics:
                outbox.offer(topic, message, received)
        if sees_health(role) and status:
            outbox.event({"t": "status", **status})
        return client

    def disconnect(self, client: Client) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)

    def clients(self) -> list[Client]:
        with self._lock:
            return list(self._clients)

    # -- Zenoh side ------------------------------------------------------

    def on_sample(self, raw: RawSample) -> None:
        self.model.on_sample(raw.key, raw.payload, raw.received)
        name = relative(self.node.robot, raw.key)
        spec = TOPICS.get(name) if name is not None else None
        self.counters["samples"] += 1
        if spec is None or name is None:
            return  # the stats and liveliness plumbing, or a key not in the table
        try:
            decode(raw.payload, spec.type)
        except SchemaError:
            self.counters["bad"] += 1  # top's BAD column counts it too; never shown
            return
        text = raw.payload.decode()
        if name in EVENT_TOPICS:
            item = {"t": "event", "topic": name, "message": json.loads(text), "rx": raw.received}
            with self._lock:
                self._events.append(item)
            for client in self.clients():
                if name in client.topics:
                    client.outbox.event(item)
            return
        with self._lock:
            self._latest[name] = (text, raw.received)
            clients = list(self._clients)
        for client in clients:
            if name in client.topics:
                client.outbox.offer(name, text, raw.received)
                self.counters["forwarded"] += 1

    def push_health(self) -> None:
        """Top's snapshot and the services' status, once a second, to who may see them."""
        watchers = [c for c in self.clients() if sees_health(c.role)]
        if not watchers:
            return  # nobody looks: ask nobody
        for reply in self.node.query("node/*/stats", timeout=0.5):
            service = reply.data.get("service")
            if reply.ok and isinstance(service, str):
                self.model.on_node_stats(service, reply.data)
        status: dict[str, Any] = {}
        for name in STATUS_QUERIES:
            replies = self.node.query(name, {"op": "status"}, timeout=0.5)
            status[name] = replies[0].data if replies else {"error": "no answer"}
        with self._lock:
            self._status = status
        health = {"t": "health", "top": self.model.snapshot(), "console": self.stats()}
        for client in watchers:
            client.outbox.event(health)
            client.outbox.event({"t": "status", **status})

    def stats(self) -> dict[str, Any]:
        clients = self.clients()
        return {
            **self.counters,
            "browsers": len(clients),
            "outboxes": [{"user": c.user, **c.outbox.stats()} for c in clients],
            "time": time.time(),
        }
