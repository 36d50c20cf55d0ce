"""The real safety service as a subprocess: 20 Hz never silent, e-stop, and the
watchdog outliving a policy killed (kill -9) or frozen (SIGSTOP) 20 times each."""

from __future__ import annotations

import time

from bench.safety_watchdog import Harness, bound, run_series, summary
from schemas.codec import decode
from schemas.messages import EStop, Header, Twist
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import LOADED, wait_for

ROUNDS = 20
#: Only the stop is under test: a quick ramp up keeps 40 rounds inside ~20 s.
FAST_UP = {"accel": 6.0}


def test_kill_and_sigstop_of_the_policy_stop_the_base_in_time_every_time(router: str) -> None:
    results = run_series(router, ROUNDS, FAST_UP)
    # The design's bound (fresh time + the ramp down + a period) plus bench's 0.1 s
    # transport margin, that margin stretched for a loaded machine.
    limit = bound(Harness(router, "unused", dict(FAST_UP)).config) + 0.1 * (LOADED - 1)
    for name, latencies in results.items():
        print("\n" + summary(name, latencies, limit))
        assert len(latencies) == ROUNDS
        assert max(latencies) <= limit, (name, sorted(latencies))


def test_base_cmd_vel_at_20_hz_zeros_when_idle_and_estop_latches(router: str) -> None:
    harness = Harness(router, "estopbot").open()
    args = ZenohArgs(mode="client", connect=[router], robot="estopbot")
    try:
        with Node("tester", args, handle_signals=False, announce=False) as node:
            base = node.subscribe("base/cmd_vel", capacity=4096)
            status = node.subscribe("safety/status", capacity=4096)
            time.sleep(1.0)
            idle = base.inbox.drain()
            assert 17 <= len(idle) <= 23, len(idle)  # 20 Hz, never silent
            statuses = status.inbox.drain()
            assert 4 <= len(statuses) <= 8, len(statuses)  # 5 Hz (+ on change)

            def command(v: float) -> None:
                node.publish(
                    "policy/cmd_vel", Twist(header=Header(), v=v, omega=0.0, source="policy")
                )

            def latest_v() -> float:
                msg = base.latest()
                return float("nan") if msg is None else msg.v

            seen: list[float] = []
            assert wait_for(lambda: (command(0.3), seen.append(latest_v()))[1] or seen[-1] > 0.2)
            # E-stop on the topic: zero within one output period (plus transport).
            base.inbox.drain()
            sent = time.monotonic()
            node.publish("safety/estop", EStop(header=Header(), reason="test", origin="pytest"))
            zero_at = None
            while time.monotonic() - sent < 1.0:
                msg = base.recv(timeout=0.2)
                if msg is not None and msg.v == 0.0:
                    zero_at = time.monotonic() - sent
                    break
            # One output period plus transport (bench/safety_watchdog.py measures it).
            assert zero_at is not None and zero_at <= (0.05 + 0.05) * LOADED, zero_at
            print(f"\ne-stop (topic) -> base v == 0 after {zero_at * 1000:.1f} ms")
            # 1,000 commands after it: no motion.
            base.inbox.drain()
            for k in range(1000):
                command(0.5)
                if k % 4 == 3:
                    time.sleep(0.002)  # paced for the 4-deep command queue
            time.sleep(0.5)
            raws = base.inbox.drain()
            after = [decode(raw.payload, Twist) for raw in raws]
            assert after and all(m.v == 0.0 and m.omega == 0.0 for m in after)
            assert all(m.limits == ["estop"] for m in after)
            # A topic reset is ignored; the status says why.
            node.publish("safety/estop", EStop(header=Header(), engage=False, origin="pytest"))
            replies: list = []

            def status_counts_the_reset() -> bool:
                # The put and the query travel separately: poll until the put is handled.
                replies[:] = node.query("safety/control", {"op": "status"})
                return bool(replies) and "ignored_topic_resets" in replies[0].data["counters"]

            wait_for(status_counts_the_reset, timeout=5.0, step=0.05)
            [reply] = replies
            assert reply.ok and reply.data["estop_latched"] is True
            assert reply.data["counters"]["ignored_topic_resets"] == 1
            # A few may still drop from the small command queue under load (the Node
            # counts them); tests/test_safety_limiter.py feeds all 1,000 to the limiter.
            assert reply.data["counters"]["ignored_estopped"] >= 950
            # The explicit reset, then motion only on a new command.
            [reply] = node.query("safety/control", {"op": "reset", "origin": "pytest"})
            assert reply.ok and reply.data["estop_latched"] is False
            time.sleep(0.2)
            assert all(decode(r.payload, Twist).v == 0.0 for r in base.inbox.drain())
            seen.clear()
            assert wait_for(lambda: (command(0.3), seen.append(latest_v()))[1] or seen[-1] > 0.2)
            # E-stop by query: the reply already says latched.
            [reply] = node.query("safety/control", {"op": "estop", "reason": "q"})
            assert reply.ok and reply.data["estop_latched"] and reply.data["state"] == "estop"
            assert wait_for(lambda: (m := status.latest()) is not None and m.state == "estop")
            [bad] = node.query("safety/control", {"op": "fly"})
            assert not bad.ok and "unknown op" in bad.data["error"]
    finally:
        harness.close()


def test_a_fresh_command_reaches_the_base_at_once_traced_to_its_stamp(router: str) -> None:
    """Each policy command ticks safety when it arrives (the loop is nudged, its grid
    moves there): the base command that passes it on names its stamp (`acts_on`), and
    with commands at 10 Hz the output stays near 20 Hz, not 20 + 10."""
    harness = Harness(router, "nudgebot").open()
    args = ZenohArgs(mode="client", connect=[router], robot="nudgebot")
    try:
        with Node("tester", args, handle_signals=False, announce=False) as node:
            base = node.subscribe("base/cmd_vel", capacity=4096)
            time.sleep(0.5)
            stamps = [1000.0 + i for i in range(20)]
            base.inbox.drain()
            started = time.monotonic()
            for stamp in stamps:
                node.publish(
                    "policy/cmd_vel",
                    Twist(header=Header(stamp=stamp), v=0.1, omega=0.0, source="policy"),
                )
                time.sleep(0.1)
            elapsed = time.monotonic() - started
            time.sleep(0.2)
            out = [decode(raw.payload, Twist) for raw in base.inbox.drain()]
            traced = {m.acts_on for m in out if m.acts_on is not None}
            assert set(stamps) <= traced, sorted(set(stamps) - traced)
            rate = sum(1 for m in out) / (elapsed + 0.2)
            assert rate < 25 * LOADED, rate  # re-phased, not a second stream beside the grid
            replies = node.query("node/safety/stats", {}, timeout=2.0)
            loops = replies[0].data["loops"]
            assert loops["safety"]["nudged"] >= len(stamps) // 2, loops
    finally:
        harness.close()
