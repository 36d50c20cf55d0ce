"""What a browser may ask the console to do, checked on the server before it is done.

Every request is a JSON object `{"id": N, "do": VERB, ...}`:

    {"do": "policy",   "request": {"op": "list"|"use"|"shadow"|"promote"|"status", ...}}
    {"do": "safety",   "request": {"op": "estop"|"reset"|"status", "reason": ...}}
    {"do": "recorder", "request": {"op": "start"|"stop"|"split"|"status", "name": ...}}
    {"do": "teleop",   "v": M/S, "omega": RAD/S}          pilot/cmd_vel, while a key is held
    {"do": "feedback", "pressed": true|false}               trial/feedback, as the user

The queries are the very `policy/control`, `safety/control` and
`recorder/control` requests of the CLI (services/policy/CONTROL.md), passed on
as they are after the op is checked. Before anything is done the console asks
`telesocial.access.may(role, operation, key)` for the person's own role — the
console's Zenoh user is an operator, so the router alone would let a visitor's
browser do what an operator may. A page that hides a button proves nothing: a
forged request is refused here, answered with an error and counted.

No Zenoh here: the `Edge` is what the bridge gives (query, publish, a header).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from schemas.messages import Feedback, Header, Message, Twist
from telesocial.access import may
from telesocial.endpoints import QueryReply
from telesocial.errors import TelesocialError

#: A request longer than this is refused unread: nothing a page sends comes near it.
MAX_REQUEST = 4096
#: Teleop commands a second a browser may send; its page sends 10 while a key is held.
TELEOP_MAX_RATE = 25.0


class ActionError(TelesocialError, ValueError):
    """A request refused: `kind` is the counter it goes to (bad, refused, throttled)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class Edge(Protocol):
    def query(self, name: str, request: dict[str, Any], timeout: float) -> list[QueryReply]: ...

    def publish(self, name: str, message: Message) -> None: ...

    def header(self) -> Header: ...


@dataclass(frozen=True)
class Verb:
    operation: str  # "query" or "put", as access.may names them
    key: str
    ops: tuple[str, ...] = ()
    #: Request fields besides `op` the service takes.
    fields: tuple[str, ...] = ()
    timeout: float = 3.0


VERBS: dict[str, Verb] = {
    # `use` waits for the switch (the policy service's reply_timeout is 15 s).
    "policy": Verb(
        "query",
        "policy/control",
        ("status", "list", "use", "shadow", "promote"),
        ("policy", "wait"),
        20.0,
    ),
    "safety": Verb("query", "safety/control", ("status", "estop", "reset"), ("reason",)),
    "recorder": Verb("query", "recorder/control", ("status", "start", "stop", "split"), ("name",)),
    "teleop": Verb("put", "pilot/cmd_vel"),
    "feedback": Verb("put", "trial/feedback"),
}


@dataclass
class Request:
    id: int | None
    verb: str
    body: dict[str, Any]


@dataclass
class Desk:
    """One browser's side of the actions: who, and what it holds down."""

    user: str
    role: str
    pressed: bool = False
    teleop_times: list[float] = field(default_factory=list)


@dataclass
class Limits:
    """What a teleop command may ask; safety limits it again, this refuses nonsense."""

    v: float = 1.0
    omega: float = 2.0


class Actions:
    def __init__(
        self,
        edge: Edge,
        limits: Limits | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.edge = edge
        self.limits = limits or Limits()
        self._clock = clock
        self._lock = threading.Lock()
        self.counters: dict[str, int] = {"requests": 0, "done": 0}

    def count(self, name: str) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + 1

    # -- parse and check -------------------------------------------------

    def parse(self, desk: Desk, text: str) -> Request:
        """One browser message as a checked Request; ActionError (counted) if it is bad
        or the role may not."""
        self.count("requests")
        try:
            return self._parse(desk, text)
        except ActionError as exc:
            self.count(exc.kind)
            raise

    def _parse(self, desk: Desk, text: str) -> Request:
        if len(text) > MAX_REQUEST:
            raise ActionError("bad", f"request of {len(text)} characters (at most {MAX_REQUEST})")
        try:
            body = json.loads(text)
        except ValueError as exc:
            raise ActionError("bad", f"not JSON: {exc}") from None
        if not isinstance(body, dict):
            raise ActionError("bad", "a request is a JSON object")
        rid = body.pop("id", None)
        if rid is not None and (isinstance(rid, bool) or not isinstance(rid, int)):
            raise ActionError("bad", f"'id' must be an integer, got {rid!r}")
        verb_name = body.pop("do", None)
        verb = VERBS.get(verb_name) if isinstance(verb_name, str) else None
        if verb is None:
            raise ActionError("bad", f"unknown 'do' {verb_name!r}; known: {', '.join(VERBS)}")
        assert isinstance(verb_name, str)
        if not may(desk.role, verb.operation, verb.key):
            word = "query" if verb.operation == "query" else "publish on"
            raise ActionError(
                "refused", f"user {desk.user!r} (role {desk.role}) may not {word} {verb.key}"
            )
        if verb.operation == "query":
            body = self._check_query(verb, body)
        return Request(rid, verb_name, body)

    def _check_query(self, verb: Verb, body: dict[str, Any]) -> dict[str, Any]:
        request = body.pop("request", None)
        if body:
            raise ActionError("bad", f"unknown field(s) {sorted(body)}; known: id, do, request")
        if not isinstance(request, dict):
            raise ActionError("bad", '\'request\' must be a JSON object like {"op": "status"}')
        op = request.get("op")
        if op not in verb.ops:
            raise ActionError("bad", f"{verb.key}: unknown op {op!r}; known: {', '.join(verb.ops)}")
        extra = sorted(set(request) - {"op", *verb.fields})
        if extra:
            raise ActionError("bad", f"{verb.key}: unknown field(s) {extra}")
        return request

    # -- do --------------------------------------------------------------

    def run(self, desk: Desk, request: Request) -> dict[str, Any]:
        """Do a checked request; its reply data. ActionError (counted) if it fails."""
        try:
            reply = self._run(desk, request)
        except ActionError as exc:
            self.count(exc.kind)
            raise
        self.count("done")
        return reply

    def _run(self, desk: Desk, request: Request) -> dict[str, Any]:
        verb = VERBS[request.verb]
        if request.verb == "teleop":
            return self._teleop(desk, request.body)
        if request.verb == "feedback":
            pressed = request.body.get("pressed")
            if not isinstance(pressed, bool) or set(request.body) != {"pressed"}:
                raise ActionError("bad", 'feedback takes {"pressed": true|false} only')
            self.press(desk, pressed)
            return {"pressed": pressed}
        request_body = dict(request.body)
        if request.verb == "safety":
            # Who pressed the e-stop, in safety's status and the recording.
            request_body.setdefault("origin", f"console:{desk.user}")
        replies = self.edge.query(verb.key, request_body, verb.timeout)
        if not replies:
            raise ActionError("failed", f"nobody answered on {verb.key} within {verb.timeout:g} s")
        reply = replies[0]
        if not reply.ok or "error" in reply.data:
            raise ActionError("failed", str(reply.data.get("error", reply.data)))
        return reply.data

    def _teleop(self, desk: Desk, body: dict[str, Any]) -> dict[str, Any]:
        if set(body) != {"v", "omega"}:
            raise ActionError("bad", 'teleop takes {"v": M/S, "omega": RAD/S} only')
        v, omega = body["v"], body["omega"]
        for name, value, limit in (("v", v, self.limits.v), ("omega", omega, self.limits.omega)):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ActionError("bad", f"teleop {name} must be a number, got {value!r}")
            if not math.isfinite(value) or abs(value) > limit:
                raise ActionError("bad", f"teleop {name} must be finite and within ±{limit:g}")
        now = self._clock()
        times = [t for t in desk.teleop_times if t > now - 1.0]
        if len(times) >= TELEOP_MAX_RATE:
            desk.teleop_times = times
            raise ActionError("throttled", f"over {TELEOP_MAX_RATE:g} teleop commands a second")
        desk.teleop_times = [*times, now]
        twist = Twist(header=self.edge.header(), v=float(v), omega=float(omega), source="pilot")
        self.edge.publish("pilot/cmd_vel", twist)
        return {"v": v, "omega": omega}

    def press(self, desk: Desk, pressed: bool) -> None:
        """The bad-behaviour button as telesocial/feedback.py sends it: a press and a
        release, each once, with the person's user name as the visitor."""
        if pressed == desk.pressed:
            return
        desk.pressed = pressed
        self.edge.publish(
            "trial/feedback",
            Feedback(header=self.edge.header(), pressed=pressed, visitor=desk.user),
        )

    def leave(self, desk: Desk) -> None:
        """A browser went: never leave its button down."""
        if desk.pressed and may(desk.role, "put", "trial/feedback"):
            self.press(desk, False)
