"""Node: one service's Zenoh session, with liveliness, typed pub/sub, loops and shutdown.

Zenoh stays at this edge: a service builds its library objects, hands their
methods to `subscribe`/`every`, and calls `run()`. Everything a handler does
runs on a thread of its own endpoint (telesocial/endpoints.py), never on
Zenoh's receiving threads, so one slow handler cannot stall the others: a
worker thread behind a bounded inbox, or, once the handler has proved fast,
the subscription's own callback thread, which saves a hand-off per message.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import zenoh

from schemas.messages import Header, Message
from schemas.topics import ALIVE, NODE_STATS, key, relative, topic
from telesocial.clock import StackClock
from telesocial.endpoints import (
    LivelinessWatch,
    Publisher,
    Queryable,
    QueryHandler,
    QueryReply,
    RawSample,
    RawSubscription,
    Subscription,
    parse_reply,
)
from telesocial.instances import DuplicateServiceError, alive_key, instance_id, live_instances
from telesocial.lifeline import watch_launcher
from telesocial.loop import RateLoop
from telesocial.zenoh_config import ZenohArgs, refusal

log = logging.getLogger(__name__)

__all__ = ["Node", "QueryReply", "RawSample"]


class Node:
    """One service on the Zenoh network. Use as a context manager.

    ```
    with Node("safety", args) as node:
        node.subscribe("policy/cmd_vel", limiter.on_policy)
        node.every(0.05, tick)
        node.run()          # until SIGINT/SIGTERM or node.stop()
    ```
    """

    def __init__(
        self,
        service: str,
        args: ZenohArgs | None = None,
        *,
        open_timeout: float | None = None,
        handle_signals: bool = True,
        announce: bool = True,
        ready_later: bool = False,
        allow_duplicate: bool = False,
    ) -> None:
        if not service or "/" in service or "*" in service:
            raise ValueError(f"service name {service!r} must be one key chunk")
        self.service = service
        self.args = args or ZenohArgs()
        self.robot = self.args.robot
        #: The stack's time base: every stamp this node writes (`header`) comes from it.
        self.clock = StackClock(self.args.clock)
        self._stop = threading.Event()
        self._started = time.monotonic()
        self._open_timeout = open_timeout
        self._handle_signals = handle_signals
        #: Services announce themselves; CLI tools (top, echo) stay invisible.
        self._announce = announce
        #: Announce on `ready()`, not on open: the token then means "serving", not "loading".
        self._ready_later = ready_later
        #: `<host>:<pid>`: its liveliness token, its stats, a limiter's base commands carry it.
        self.instance = instance_id()
        #: Start beside a live instance of this service (tests only: see `ready`).
        self._allow_duplicate = allow_duplicate
        self._previous_handlers: dict[int, Any] = {}
        self._session: zenoh.Session | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._publishers: dict[str, Publisher[Any]] = {}
        self._subscriptions: list[Subscription[Any] | RawSubscription | LivelinessWatch] = []
        self._queryables: list[Queryable] = []
        self._loops: list[RateLoop] = []
        self._counters: dict[str, int] = {}
        self._counter_lock = threading.Lock()

    # -- lifecycle -------------------------------------------------------

    def __enter__(self) -> Node:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> Node:
        """Install signal handlers, open the session (retrying), declare liveliness.

        Opening an open node does nothing (a `with` on a node opened already is fine).
        """
        if self._session is not None:
            return self
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous_handlers[signum] = signal.signal(signum, self._on_signal)
        self._session = self._open_session()
        if self._announce:
            self._refuse_duplicate()
        watch_launcher(self._on_launcher_gone)
        if self.clock.mode != "wall":
            # A state topic: the simulator's cached last tick arrives at once.
            self.subscribe("clock", self.clock.on_clock, capacity=4)
        if self._announce:
            self.queryable(NODE_STATS.format(service=self.service), lambda _request: self.stats())
            if not self._ready_later:
                self.ready()
        log.info(
            "%s up: mode %s, connect %s, robot %s",
            self.service,
            self.args.mode,
            ",".join(self.args.connect) or "-",
            self.robot,
        )
        return self

    def ready(self) -> None:
        """Declare the liveliness token `<robot>/alive/<service>/<instance>`: serving.

        `service_main` calls it once `start` has wired everything (a policy loaded, a
        tracker built), so a simulator that waits for the stack (`--wait-for`) waits
        for services that can act, not for processes that are still importing.

        Two instances that started at once both passed the check on open; each looks
        again once its token is out, and the one whose id sorts last withdraws.
        """
        if not self._announce or self._token is not None:
            return
        self._token = self.session.liveliness().declare_token(
            alive_key(self.robot, self.service, self.instance)
        )
        if self._allow_duplicate:
            return
        others = self._other_instances()
        if any(other < self.instance for other in others):
            self._token.undeclare()
            self._token = None
            raise DuplicateServiceError(self._duplicate_message(others))

    def _other_instances(self) -> list[str]:
        found = live_instances(self.session, self.robot, self.service, timeout=1.0)
        return [i for i in found.get(self.service, []) if i != self.instance]

    def _duplicate_message(self, others: list[str]) -> str:
        return (
            f"{self.service} is already running under robot {self.robot!r} as "
            f"{', '.join(others)} (host:pid); stop it first, or use another --robot"
        )

    def _refuse_duplicate(self) -> None:
        others = self._other_instances()
        if not others:
            return
        if self._allow_duplicate:
            log.warning(
                "%s: %s; starting anyway (--allow-duplicate)",
                self.service,
                self._duplicate_message(others),
            )
            return
        raise DuplicateServiceError(self._duplicate_message(others))

    def _on_launcher_gone(self) -> None:
        self._stop.set()

    def _open_session(self) -> zenoh.Session:
        """A client cannot open before its router is up; wait for it, interruptibly."""
        deadline = None if self._open_timeout is None else time.monotonic() + self._open_timeout
        delay = 0.2
        # A service is its own user in the secrets directory; a CLI tool the operator.
        who = self.service if self._announce else None
        while True:
            # Each try reads the secrets again: a launcher may make them meanwhile.
            creds = self.args.credentials(who)
            try:
                return zenoh.open(self.args.zenoh_config(who))
            except zenoh.ZError as exc:
                # Something listens there but would not have us: no retry fixes that.
                refused = refusal(self.args.connect, creds[0] if creds else None)
                if refused:
                    raise ConnectionError(refused) from None
                if deadline is not None and time.monotonic() + delay > deadline:
                    # zenoh's own text ends in a Rust source path: the endpoint says enough.
                    where = ", ".join(self.args.connect) or "(no --connect endpoint)"
                    raise ConnectionError(
                        f"no zenoh router answered at {where} within {self._open_timeout:g} s "
                        "(is the stack up? `telesocial up`; --connect ENDPOINT for another)"
                    ) from exc
                if delay == 0.2:
                    # A service says so; a CLI tool fails in a line of its own soon enough.
                    log.log(
                        logging.WARNING if self._announce else logging.DEBUG,
                        "%s: waiting for a router at %s",
                        self.service,
                        self.args.connect,
                    )
                if self._stop.wait(delay):
                    raise ConnectionError(
                        f"{self.service}: stopped while waiting for a router"
                    ) from None
                delay = min(delay * 2, 2.0)

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        log.info("%s: %s, shutting down", self.service, signal.Signals(signum).name)
        self._stop.set()

    def stop(self) -> None:
        """Ask `run()` to return; safe from any thread or handler."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self, timeout: float | None = None) -> None:
        """Block until stopped (signal, `stop()`) or `timeout` seconds pass."""
        self._stop.wait(timeout)

    def close(self, join_timeout: float = 0.5) -> None:
        """Stop workers and loops, undeclare everything, close the session.

        Bounded: workers get `join_timeout` in total; a handler stuck in user
        code is abandoned (its thread is a daemon) rather than holding up exit.
        """
        self._stop.set()
        session, self._session = self._session, None
        if session is None:
            return
        # Inputs first, then let the workers finish what they hold, then outputs.
        for declared in [*self._subscriptions, *self._queryables]:
            try:
                declared.undeclare()
            except (zenoh.ZError, RuntimeError) as exc:
                log.debug("undeclare %s: %s", declared.key, exc)
        deadline = time.monotonic() + join_timeout
        for worker in [*self._subscriptions, *self._queryables, *self._loops]:
            worker.join(max(0.0, deadline - time.monotonic()))
        for publisher in self._publishers.values():
            try:
                publisher.undeclare()
            except (zenoh.ZError, RuntimeError) as exc:
                log.debug("undeclare %s: %s", publisher.key, exc)
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        session.close()
        for signum, handler in self._previous_handlers.items():
            signal.signal(signum, handler)
        self._previous_handlers.clear()
        log.info("%s: closed", self.service)

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"node {self.service} is not open")
        return self._session

    # -- messaging -------------------------------------------------------

    def key(self, name: str) -> str:
        """The full key of a relative topic or queryable name."""
        return key(self.robot, name)

    def header(self, frame: str = "base_link", stamp: float | None = None) -> Header:
        """A header stamped now (the stack clock) unless `stamp` is given; seq: the publisher."""
        return Header(stamp=self.clock.now() if stamp is None else stamp, frame=frame)

    def publisher(self, name: str) -> Publisher[Any]:
        """The (one) publisher of a topic in the table, declared on first use."""
        if name not in self._publishers:
            self._publishers[name] = Publisher(self.session, self.key(name), topic(name))
        return self._publishers[name]

    def publish(self, name: str, message: Message) -> None:
        self.publisher(name).publish(message)

    def subscribe(
        self,
        name: str,
        handler: Callable[[Any], object] | None = None,
        *,
        capacity: int = 16,
    ) -> Subscription[Any]:
        """Subscribe to a table topic; typed messages go to `handler` on a worker.

        Without a handler, pull with `recv()`/`latest()`. `capacity` bounds the
        queue; when it is full the oldest message is dropped and counted. A
        handler that stays under 2 ms runs on the subscription's callback thread
        instead, with no queue of ours (endpoints.INLINE_MAX, `_Worker`); calls
        of one handler never overlap, whichever thread makes them.
        """
        spec = topic(name)
        sub = Subscription(
            self.session,
            self.key(name),
            spec.type,
            handler,
            capacity,
            self._stop,
            state=spec.is_state,
        )
        self._subscriptions.append(sub)
        return sub

    def subscribe_raw(
        self, key_expr: str, handler: Callable[[RawSample], object], *, capacity: int = 1024
    ) -> RawSubscription:
        """Subscribe to any key expression (full key), undecoded."""
        sub = RawSubscription(self.session, key_expr, handler, capacity, self._stop)
        self._subscriptions.append(sub)
        return sub

    def watch_alive(self, handler: Callable[[str, str, bool], object]) -> LivelinessWatch:
        """Call `handler(service, instance, alive)` for every service instance of this robot,
        those alive now and those that come or go later."""
        watch = LivelinessWatch(self.session, self.key(f"{ALIVE}/**"), handler, self._stop)
        self._subscriptions.append(watch)
        return watch

    def queryable(self, name: str, handler: QueryHandler) -> Queryable:
        """Answer JSON queries on `<robot>/<name>`; errors reply {"error": ...}."""
        queryable = Queryable(self.session, self.key(name), handler, self._stop)
        self._queryables.append(queryable)
        return queryable

    def query(
        self, name: str, request: dict[str, Any] | None = None, timeout: float = 2.0
    ) -> list[QueryReply]:
        """Ask `<robot>/<name>` (wildcards allowed); every reply, parsed, within `timeout`."""
        replies = []
        payload = json.dumps(request or {})
        for reply in self.session.get(self.key(name), payload=payload, timeout=timeout):
            if reply.ok is not None:
                replies.append(parse_reply(str(reply.ok.key_expr), reply.ok.payload, True))
            else:
                replies.append(parse_reply(self.key(name), reply.err.payload, False))
        return replies

    def every(self, period: float, fn: Callable[[], object], name: str | None = None) -> RateLoop:
        """Run `fn` every `period` s on its own thread, counting overruns."""
        loop = RateLoop(name or f"loop{len(self._loops)}", period, fn, self._stop)
        self._loops.append(loop)
        return loop.start()

    # -- counters --------------------------------------------------------

    def count(self, counter: str, n: int = 1) -> None:
        """Bump a service-specific counter, reported in `stats()`."""
        with self._counter_lock:
            self._counters[counter] = self._counters.get(counter, 0) + n

    def stats(self) -> dict[str, Any]:
        """Everything this node counts, as answered on `<robot>/node/<service>/stats`."""
        with self._counter_lock:  # a copy: handlers count on while we sum
            counters = dict(self._counters)
        subs: dict[str, dict[str, int]] = {}
        for sub in self._subscriptions:
            name = relative(self.robot, sub.key) or sub.key
            previous = subs.get(name)
            current = sub.stats()
            subs[name] = (
                current if previous is None else {k: previous[k] + current[k] for k in current}
            )
        return {
            "service": self.service,
            "instance": self.instance,
            "pid": os.getpid(),
            "uptime": round(time.monotonic() - self._started, 3),
            "subscriptions": subs,
            "publishers": {
                relative(self.robot, p.key) or p.key: p.stats() for p in self._publishers.values()
            },
            "queryables": {
                relative(self.robot, q.key) or q.key: q.stats() for q in self._queryables
            },
            "loops": {loop.name: loop.stats() for loop in self._loops},
            "counters": counters,
            "rejected": _rejected(subs, counters),
        }


def _rejected(subs: dict[str, dict[str, int]], counters: dict[str, int]) -> int:
    """Every message a node refused: what its subscriptions could not decode (bad
    bytes, a value or an array beyond its bound, an oversized payload), and what a
    service decoding raw samples counted itself as `rejected_<what>`."""
    by_subs = sum(sub.get("rejected", 0) for sub in subs.values())
    return by_subs + sum(n for name, n in counters.items() if name.startswith("rejected_"))
