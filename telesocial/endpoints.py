"""The declared things of a Node: publishers, subscriptions, queryables, liveliness watches.

Each one that receives runs the same pattern: the callback only copies the
sample into a bounded Inbox; decoding and the user's handler run on a worker
thread of that endpoint. The callback's thread (zenoh-python's, one per
callback) is fed by a blocking FIFO, so a handler that took 100 ms there would
end up stalling every other subscriber of the session (telesocial/inbox.py).
A typed subscription whose handler has proved fast runs it on the callback's
thread instead, saving a thread hand-off per message (`_Worker`).

State topics (schemas/topics.py) go through Zenoh's advanced publisher and
subscriber (zenoh-ext): the publisher caches its last sample and announces
itself; the subscriber asks the caches of the publishers there when it is
declared, and of every publisher it detects later, so a late or restarted
subscriber, a restarted publisher and a restarted router all end with the
current state. Streams use the plain ones: a stale sensor frame is worth nothing.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, NamedTuple, TypeVar

import zenoh
import zenoh.ext

from schemas.codec import decoder, encode
from schemas.errors import SchemaError
from schemas.messages import Message
from schemas.topics import Topic
from telesocial.inbox import Inbox
from telesocial.instances import parse_alive
from telesocial.logs import RateLimitedLog

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)
T = TypeVar("T")

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "data": zenoh.Priority.DATA,
    "background": zenoh.Priority.BACKGROUND,
}

#: How long a worker waits between looks at the stop flag.
_POLL = 0.1
#: A subscription handler that takes at most this long (wall time) may run on its
#: callback's thread ... (2 ms: a tenth of a 50 Hz topic's period. Wall time counts
#: waits for the GIL too, up to its 5 ms switch interval, so in a busy process a fast
#: handler is sent back now and then; it returns after its next streak.)
INLINE_MAX = 0.002
#: ... once it took no longer this many calls in a row on its own worker. Each
#: demotion (a call on the callback's thread took longer) doubles it, up to `_PROMOTE_CAP`.
PROMOTE_AFTER = 64
_PROMOTE_CAP = 1 << 16


def encoding_for(message_type: type[Message]) -> zenoh.Encoding:
    """JSON, with the schema name, so any Zenoh client knows what it holds."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(message_type.schema_name)


def _schema_of(encoding: str) -> str:
    """'application/json;telesocial.Twist' -> 'telesocial.Twist' ('' if none)."""
    return encoding.partition(";")[2]


class RawSample(NamedTuple):
    """A sample as it came off Zenoh, for wildcard consumers (monitor, recorder).

    A NamedTuple, not a frozen dataclass: one is made per message on Zenoh's
    thread, and a tuple is built in C (a frozen dataclass sets each field
    through object.__setattr__)."""

    key: str
    payload: bytes
    encoding: str
    received: float  # time.time() when the callback saw it


@dataclass(frozen=True)
class QueryReply:
    key: str
    ok: bool
    data: dict[str, Any]


def parse_reply(key_expr: str, payload: zenoh.ZBytes, ok: bool) -> QueryReply:
    raw = payload.to_bytes()
    try:
        data = json.loads(raw)
    except ValueError:
        data = {"error": f"reply is not JSON: {raw[:200]!r}"}
        ok = False
    if not isinstance(data, dict):
        data = {"value": data}
    return QueryReply(key_expr, ok, data)


class Publisher(Generic[M]):
    """Publishes one topic's messages, validated, with QoS from the topic table."""

    def __init__(self, session: zenoh.Session, full_key: str, spec: Topic) -> None:
        self.key = full_key
        self.type: type[M] = spec.type  # type: ignore[assignment]
        qos: dict[str, Any] = {
            "encoding": encoding_for(spec.type),
            "priority": _PRIORITY[spec.qos.priority],
            "express": spec.qos.express,
            "congestion_control": (
                zenoh.CongestionControl.BLOCK
                if spec.qos.block_when_congested
                else zenoh.CongestionControl.DROP
            ),
        }
        self._zenoh: Any
        if spec.is_state:
            # The last sample, for subscribers that come (or come back) later.
            self._zenoh = zenoh.ext.declare_advanced_publisher(
                session,
                full_key,
                cache=zenoh.ext.CacheConfig(max_samples=1),
                publisher_detection=True,
                **qos,
            )
        else:
            self._zenoh = session.declare_publisher(full_key, **qos)
        self._lock = threading.Lock()
        self.seq = 0
        self.sent = 0
        self.rejected = 0
        self.discarded = 0
        self._closed = False

    def publish(self, message: M) -> None:
        """Stamp the per-publisher sequence number, validate, and put.

        A message that fails validation raises SchemaError (naming the field)
        and is counted; it never reaches the wire. After `undeclare` (the node is
        closing) a publish is discarded and counted, not an error: handlers
        still finishing their last message must not fail because of shutdown.
        """
        if not isinstance(message, self.type):
            self.rejected += 1
            raise SchemaError(
                self.type.schema_name, "", f"got a {type(message).__name__} for {self.key}"
            )
        with self._lock:
            if self._closed:
                self.discarded += 1
                return
            message.header.seq = self.seq
            try:
                payload = encode(message)
            except SchemaError:
                self.rejected += 1
                raise
            self.seq += 1
            self._zenoh.put(payload)
            self.sent += 1

    def matched(self) -> bool | None:
        """Whether a subscriber matches this key now (None: a state topic's advanced
        publisher, which does not say). Zenoh drops puts made before a subscriber's
        declaration has reached the publisher, so a replay waits for this first."""
        status = getattr(self._zenoh, "matching_status", None)
        return None if status is None else bool(status.matching)

    def put_encoded(self, payload: bytes) -> None:
        """Put bytes already encoded as this topic's type, header untouched: a recorded
        message played back (telesocial/replay.py) keeps its stamp and sequence number."""
        with self._lock:
            if self._closed:
                self.discarded += 1
                return
            self._zenoh.put(payload)
            self.sent += 1

    def stats(self) -> dict[str, int]:
        return {"sent": self.sent, "rejected": self.rejected, "discarded": self.discarded}

    def undeclare(self, timeout: float = 0.5) -> None:
        # Under the lock: zenoh refuses to undeclare a publisher mid-put. A put
        # blocked for longer (congestion) is left to session.close().
        if not self._lock.acquire(timeout=timeout):
            log.warning("%s: a put is still in progress; leaving it to session close", self.key)
            return
        try:
            self._closed = True
            self._zenoh.undeclare()
        finally:
            self._lock.release()


class _Worker(Generic[T]):
    """An Inbox fed by a Zenoh callback and emptied by a thread of its own.

    Adaptive (`adaptive=True`, typed subscriptions with a handler): the worker
    times each call; a handler that stayed under `INLINE_MAX` for
    `PROMOTE_AFTER` calls in a row is then called on the callback's thread directly
    (the inbox passes items through), saving the thread hand-off, a futex wake
    and a GIL switch per message. The first call there that takes longer sends
    it back to its worker, and it must then be fast for twice as many calls
    before it comes back. A handler that is slow from the start never leaves
    its worker. The callback's thread is this subscription's own (zenoh-python
    gives each callback one), so a handler running there delays no other
    subscription; what it gives up while there is the drop-oldest ring: its
    samples wait in zenoh-python's FIFO (256) instead. The case not covered: a
    handler fast for `PROMOTE_AFTER` calls that then blocks for good holds its
    callback thread, and once that FIFO is full, Zenoh's receiving thread.
    One call at a time, whichever thread makes it (`_call`).
    """

    key: str
    _zenoh: Any  # the zenoh subscriber or queryable feeding the inbox

    def __init__(
        self, capacity: int, stop: threading.Event, threaded: bool, *, adaptive: bool = False
    ) -> None:
        self.inbox: Inbox[T] = Inbox(capacity)
        self._stop = stop
        self.handled = 0
        self.rejected = 0
        self.errors = 0
        self._warn_error = RateLimitedLog(log)
        self._adaptive = adaptive
        self._call = threading.Lock()
        self._streak = 0  # calls in a row on the worker under INLINE_MAX
        self._promote_after = PROMOTE_AFTER
        #: Times the handler went to the callback's thread, and came back from it.
        self.promoted = 0
        self.demoted = 0
        self._thread: threading.Thread | None = None
        if threaded:
            name = f"{type(self).__name__}-{self.key}"
            self._thread = threading.Thread(target=self._work, name=name, daemon=True)
            self._thread.start()

    def _process(self, item: T) -> None:
        raise NotImplementedError

    def _work(self) -> None:
        while not (self._stop.is_set() or self.inbox.closed):
            item = self.inbox.get(timeout=_POLL)
            if item is not None:
                self._handle(item, inline=False)

    def _handle(self, item: T, inline: bool) -> None:
        """Process one item, counting errors; timed, when adaptive, to choose the thread."""
        with self._call:
            started = time.perf_counter()
            try:
                self._process(item)
            except Exception:
                self.errors += 1
                self._warn_error(logging.ERROR, "handler for %s failed", self.key)
                log.debug("handler traceback", exc_info=True)
            took = time.perf_counter() - started
        if self._adaptive:
            self._judge(took, inline)

    def _judge(self, took: float, inline: bool) -> None:
        if took > INLINE_MAX:
            self._streak = 0
            if inline and self.inbox.passing:
                self.inbox.pass_through(False)
                self.demoted += 1
                self._promote_after = min(self._promote_after * 2, _PROMOTE_CAP)
            return
        if inline:
            return
        self._streak += 1
        if self._streak >= self._promote_after and not self._stop.is_set():
            self._streak = 0
            if self.inbox.pass_through(True):
                self.promoted += 1

    def join(self, timeout: float) -> None:
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout)

    def stats(self) -> dict[str, int]:
        return {
            "received": self.inbox.received,
            "dropped": self.inbox.dropped,
            "rejected": self.rejected,
            "handled": self.handled,
            "errors": self.errors,
            "queued": len(self.inbox),
        }

    def undeclare(self) -> None:
        """Stop the feed; items still queued are dropped (queries time out)."""
        self._zenoh.undeclare()
        self.inbox.close()


def _raw(sample: zenoh.Sample) -> RawSample:
    # On Zenoh's thread: copy out, nothing more.
    return RawSample(
        str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), time.time()
    )


class Subscription(_Worker[RawSample], Generic[M]):
    """One subscription: Zenoh callback → Inbox → decode → handler on a worker.

    With no handler it is pulled instead: `recv()` or `latest()` decode on the
    caller's thread. Either way rejected messages are counted and logged, drops
    from a full inbox are counted, and the handler's own errors are counted.
    """

    def __init__(
        self,
        session: zenoh.Session,
        full_key: str,
        message_type: type[M],
        handler: Callable[[M], object] | None,
        capacity: int,
        stop: threading.Event,
        *,
        state: bool = False,
    ) -> None:
        self.key = full_key
        self.type = message_type
        self._handler = handler
        self._warn_reject = RateLimitedLog(log)
        self._decoder = decoder(message_type)
        #: What our publishers send: compared as zenoh objects, no string made per message.
        self._encoding = encoding_for(message_type)
        self._encoding_name = str(self._encoding)
        threaded = handler is not None
        super().__init__(capacity, stop, threaded, adaptive=threaded)
        if state:
            # The publishers' cached last sample now, and that of any publisher seen later.
            self._zenoh = zenoh.ext.declare_advanced_subscriber(
                session,
                full_key,
                self._on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            )
        else:
            self._zenoh = session.declare_subscriber(full_key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """zenoh-python calls this on a thread of this subscription's own, one sample
        at a time: a fast handler runs right here (see _Worker), the others' items are
        copied out into the inbox, for the worker."""
        # The key is ours (a table topic has no wildcard), and the encoding nearly
        # always our publishers': compared as zenoh objects, no string made.
        encoding = sample.encoding
        ours = encoding == self._encoding
        inbox = self.inbox
        # Read without the inbox's lock: only this thread puts, and only the worker,
        # idle then, turns passing on (under the lock, with nothing queued).
        if inbox.passing and ours:
            inbox.received += 1
            self._deliver(sample.payload.to_bytes())
            return
        name = self._encoding_name if ours else str(encoding)
        raw = RawSample(self.key, sample.payload.to_bytes(), name, time.time())
        if inbox.put(raw):  # passing (another encoding), or it started since we looked
            self._handle(raw, inline=True)

    def _deliver(self, payload: bytes) -> None:
        """`_handle(raw, inline=True)` for a sample in our own encoding, in one frame
        instead of four (`_handle`, `_process`, `_decode`, no RawSample): on the
        control path every message comes this way, and each frame costs when cold."""
        with self._call:
            started = time.perf_counter()
            try:
                message = self._decoder.decode(payload)
            except SchemaError as exc:
                self.rejected += 1
                self._warn_reject(logging.WARNING, "rejected a message on %s: %s", self.key, exc)
                return
            try:
                self._handler(message)  # type: ignore[misc]  # passing: there is one
                self.handled += 1
            except Exception:
                self.errors += 1
                self._warn_error(logging.ERROR, "handler for %s failed", self.key)
                log.debug("handler traceback", exc_info=True)
            took = time.perf_counter() - started
        if took > INLINE_MAX:
            self._judge(took, inline=True)

    def _decode(self, raw: RawSample) -> M | None:
        try:
            if raw.encoding is not self._encoding_name:
                schema = _schema_of(raw.encoding)
                if schema and schema != self.type.schema_name:
                    raise SchemaError(self.type.schema_name, "", f"encoding names {schema!r}")
            return self._decoder.decode(raw.payload)
        except SchemaError as exc:
            self.rejected += 1
            self._warn_reject(logging.WARNING, "rejected a message on %s: %s", raw.key, exc)
            return None

    def _process(self, item: RawSample) -> None:
        message = self._decode(item)
        if message is not None and self._handler is not None:
            self._handler(message)
            self.handled += 1

    def recv(self, timeout: float | None = None) -> M | None:
        """Pull mode: the oldest valid message, waiting up to `timeout` s."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            raw = self.inbox.get(timeout=remaining)
            if raw is None:
                return None
            message = self._decode(raw)
            if message is not None:
                return message

    def latest(self) -> M | None:
        """Pull mode: the newest valid message queued, discarding older ones."""
        for raw in reversed(self.inbox.drain()):
            message = self._decode(raw)
            if message is not None:
                return message
        return None


class RawSubscription(_Worker[RawSample]):
    """A wildcard subscription delivering RawSample to a handler on a worker."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        handler: Callable[[RawSample], object],
        capacity: int,
        stop: threading.Event,
    ) -> None:
        self.key = key_expr
        self._handler = handler
        super().__init__(capacity, stop, threaded=True)
        self._zenoh = session.declare_subscriber(key_expr, lambda s: self.inbox.put(_raw(s)))

    def _process(self, item: RawSample) -> None:
        self._handler(item)
        self.handled += 1


class LivelinessWatch(_Worker[tuple[str, str, bool]]):
    """Liveliness tokens under a key expression, as (service, instance, alive) on a worker.

    `history=True` replays the tokens that already exist, so a monitor started
    late still sees every live service. Keys are `<robot>/alive/<service>/<instance>`
    (telesocial/instances.py); a token without an instance gives instance "".
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        handler: Callable[[str, str, bool], object],
        stop: threading.Event,
    ) -> None:
        self.key = key_expr
        self._handler = handler
        super().__init__(256, stop, threaded=True)
        self._zenoh = session.liveliness().declare_subscriber(
            key_expr, self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        service, instance = parse_alive(str(sample.key_expr))
        self.inbox.put((service, instance, sample.kind == zenoh.SampleKind.PUT))

    def _process(self, item: tuple[str, str, bool]) -> None:
        self._handler(*item)


QueryHandler = Callable[[dict[str, Any]], dict[str, Any]]


class Queryable(_Worker[zenoh.Query]):
    """A JSON request/reply endpoint, answered on a worker thread of its own.

    A query kept past its callback stays open until it is dropped, so the
    worker can answer it later; the final reply goes out on `drop()`.
    """

    def __init__(
        self, session: zenoh.Session, full_key: str, handler: QueryHandler, stop: threading.Event
    ) -> None:
        self.key = full_key
        self._handler = handler
        super().__init__(64, stop, threaded=True)
        self._zenoh = session.declare_queryable(full_key, self.inbox.put)

    def _process(self, item: zenoh.Query) -> None:
        try:
            raw = item.payload.to_bytes() if item.payload is not None else b""
            request = json.loads(raw) if raw.strip() else {}
            if not isinstance(request, dict):
                raise ValueError("the request must be a JSON object")
            reply = self._handler(request)
            item.reply(self.key, json.dumps(reply), encoding=zenoh.Encoding.APPLICATION_JSON)
            self.handled += 1
        except Exception as exc:
            self.errors += 1
            log.warning("query on %s failed: %s", self.key, exc)
            item.reply_err(json.dumps({"error": str(exc) or type(exc).__name__}))
        finally:
            item.drop()

    def stats(self) -> dict[str, int]:
        return {"answered": self.handled, "errors": self.errors, "dropped": self.inbox.dropped}
