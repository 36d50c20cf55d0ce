"""Where the Node's per-message time goes, step by step, against raw zenoh-python.

    .venv/bin/python bench/node_cost.py [--messages 1500] [--rounds 2]

Two tables, both in one process through one loopback router:

- hot: each step of publish and receive called back to back (best of 5), the
  cost of its Python code alone: stamp + validate + encode, the whole publish
  (its put matched by no subscriber: the API call alone), the receive
  callback with the handler on it (copy out, decode, dispatch), the decode
  alone, and the inbox hand-off a slow handler's messages take;
- paced: messages 1 ms apart (the control path's case, every step cold),
  stamped at four points: before publish, before zenoh's put, on entering the
  receive callback, in the handler. Ours with the handler on the callback
  thread (a fast handler, promoted) and on its worker (a slow one), and raw
  zenoh-python (bytes made up front, handler on zenoh-python's callback thread).
  The callback entry is stamped by wrapping `Subscription._on_sample`, which
  adds a function call to ours.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.pubsub_overhead import free_port, message
from schemas import Twist
from schemas.codec import decoder, encode
from telesocial import endpoints
from telesocial.endpoints import RawSample
from telesocial.inbox import Inbox
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs

STEPS = ("publish, before put", "put → callback", "callback → handler", "total")
KINDS = ("ours, handler on callback thread", "ours, handler on worker", "raw")
QOS: dict[str, Any] = {
    "priority": zenoh.Priority.REAL_TIME,
    "express": True,
    "congestion_control": zenoh.CongestionControl.BLOCK,
}


def best_us(fn: Callable[[], object], number: int = 20000) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def hot_table(pub: Node, sub: Node, raw: zenoh.Session) -> list[tuple[str, float, float]]:
    """µs per call of each step, ours and raw (0: no such step)."""
    msg = message(1)
    payload = msgspec.json.encode(msg)
    samples: list[zenoh.Sample] = []
    got = threading.Event()
    # A subscriber matched on both keys, so that the puts really go out.
    probe = raw.declare_subscriber("bench/**", lambda s: (samples.append(s), got.set()))
    publisher = pub.publisher("policy/cmd_vel")
    raw_pub = raw.declare_publisher("bench/raw/cmd_vel", **QOS)
    time.sleep(0.3)
    publisher.publish(msg)
    got.wait(5)
    sample = samples[0]
    # Unmatched from here on: a put then costs its API call alone, the same for both;
    # the network's part is in the paced table.
    probe.undeclare()
    publish_us = best_us(lambda: publisher.publish(msg))
    raw_put_us = best_us(lambda: raw_pub.put(payload))
    handled: list[Twist] = []
    fast = sub.subscribe("policy/cmd_vel", handled.append, capacity=16)
    fast.inbox.pass_through(True)  # as it is once promoted
    index = {payload: 0}
    sink: list[int] = []
    inbox: Inbox[RawSample] = Inbox(16)
    item = RawSample("k", payload, "e", 0.0)
    dec = decoder(Twist)

    def stamp_validate_encode() -> None:
        msg.header.seq += 1
        encode(msg)

    def handoff() -> None:
        inbox.put(item)
        inbox.get()

    rows = [
        ("stamp + validate + encode", best_us(stamp_validate_encode), 0.0),
        ("publish (validate, encode, put)", publish_us, raw_put_us),
        ("receive: callback + decode + handler", best_us(lambda: fast._on_sample(sample)),
         best_us(lambda: sink.append(index[sample.payload.to_bytes()]))),
        ("  of which decode", best_us(lambda: dec.decode(payload)), 0.0),
        ("inbox hand-off (put + get, slow handlers)", best_us(handoff), 0.0),
    ]  # fmt: skip
    del sink[:], handled[:], samples[:]
    fast.undeclare()
    raw_pub.undeclare()
    return rows


def paced_ours(pub: Node, sub: Node, n: int, inline: bool) -> dict[str, list[float]]:
    pc = time.perf_counter
    t_send, t_put, t_cb, t_handler = [0.0] * n, [0.0] * n, [], [0.0] * n
    publisher = pub.publisher("policy/cmd_vel")
    endpoints.PROMOTE_AFTER = 64 if inline else 1 << 30
    _stamp_callbacks(t_cb)  # before subscribing: zenoh keeps the bound method it was given

    def handler(m: Twist) -> None:
        if m.header.seq < n:
            t_handler[m.header.seq] = pc()

    subscription = sub.subscribe("policy/cmd_vel", handler, capacity=n)
    zpub = publisher._zenoh

    class StampedPut:
        def put(self, payload: bytes) -> None:
            t_put[publisher.seq - 1] = pc()  # seq has moved on before the put
            zpub.put(payload)

    time.sleep(0.3)
    publisher.seq = 0
    publisher._zenoh = StampedPut()
    try:
        for i in range(n):
            msg = message(i)
            t_send[i] = pc()
            publisher.publish(msg)
            time.sleep(0.001)
        time.sleep(0.3)
    finally:
        publisher._zenoh = zpub
        _stamp_callbacks(None)
        subscription.undeclare()
        endpoints.PROMOTE_AFTER = 64
    return _steps(t_send, t_put, t_cb, t_handler)


_original_on_sample = endpoints.Subscription._on_sample


def _stamp_callbacks(into: list[float] | None) -> None:
    """Stamp entry to the receive callback (in order: one subscription, one thread)."""
    if into is None:
        endpoints.Subscription._on_sample = _original_on_sample  # type: ignore[method-assign]
        return

    def on_sample(self: endpoints.Subscription[Any], sample: zenoh.Sample) -> None:
        into.append(time.perf_counter())
        _original_on_sample(self, sample)

    endpoints.Subscription._on_sample = on_sample  # type: ignore[method-assign]


def paced_raw(pub: zenoh.Session, sub: zenoh.Session, n: int) -> dict[str, list[float]]:
    pc = time.perf_counter
    payloads = [msgspec.json.encode(message(i)) for i in range(n)]
    index = {p: i for i, p in enumerate(payloads)}
    t_send, t_cb, t_handler = [0.0] * n, [0.0] * n, [0.0] * n

    def on_sample(s: zenoh.Sample) -> None:
        entered = pc()
        i = index[s.payload.to_bytes()]
        t_cb[i] = entered
        t_handler[i] = pc()

    zsub = sub.declare_subscriber("bench/raw/cmd_vel", on_sample)
    zpub = pub.declare_publisher("bench/raw/cmd_vel", **QOS)
    time.sleep(0.3)
    for i in range(n):
        t_send[i] = pc()
        zpub.put(payloads[i])
        time.sleep(0.001)
    time.sleep(0.3)
    zsub.undeclare()
    zpub.undeclare()
    return _steps(t_send, t_send, t_cb, t_handler)


def _steps(
    t_send: list[float], t_put: list[float], t_cb: list[float], t_handler: list[float]
) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {s: [] for s in STEPS}
    # The first 200 are warm-up (and the promotion of ours after 64).
    for i in range(200, min(len(t_send), len(t_cb))):
        if not (t_handler[i] and t_cb[i]):
            continue
        send, put, cb, handler = t_send[i], t_put[i], t_cb[i], t_handler[i]
        values = (put - send, cb - put, handler - cb, handler - send)
        for step, value in zip(STEPS, values, strict=True):
            out[step].append(value * 1e6)
    return out


def p50(values: list[float]) -> float:
    return sorted(values)[len(values) // 2] if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=1500)
    parser.add_argument("--rounds", type=int, default=2)
    ns = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(ZenohArgs(mode="router", connect=[], listen=[endpoint]).zenoh_config())
    args = ZenohArgs(mode="client", connect=[endpoint], robot="bench", secrets=Path("none"))
    paced: dict[str, dict[str, list[float]]] = {k: {s: [] for s in STEPS} for k in KINDS}
    with Node("pub", args, handle_signals=False) as pub, Node("sub", args) as sub:
        raw_pub, raw_sub = zenoh.open(args.zenoh_config()), zenoh.open(args.zenoh_config())
        try:
            hot = hot_table(pub, sub, raw_pub)
            for r in range(ns.rounds):
                for kind in KINDS if r % 2 == 0 else tuple(reversed(KINDS)):
                    if kind == "raw":
                        got = paced_raw(raw_pub, raw_sub, ns.messages)
                    else:
                        got = paced_ours(pub, sub, ns.messages, inline=kind == KINDS[0])
                    for step in STEPS:
                        paced[kind][step] += got[step]
        finally:
            raw_pub.close()
            raw_sub.close()
    router.close()
    print(f"{'hot, µs per message':<44}{'ours':>8}{'raw':>8}")
    for name, ours, raw in hot:
        print(f"{name:<44}{ours:>8.2f}" + (f"{raw:>8.2f}" if raw else ""))
    print(f"\n{'paced 1 ms, µs p50':<22}" + "".join(f"{k:>34}" for k in KINDS))
    for step in STEPS:
        print(f"{step:<22}" + "".join(f"{p50(paced[k][step]):>34.1f}" for k in KINDS))
    print(f"{'messages':<22}" + "".join(f"{len(paced[k]['total']):>34}" for k in KINDS))


if __name__ == "__main__":
    main()
