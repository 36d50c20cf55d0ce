"""Node over a real Zenoh router on loopback: typed pub/sub, isolation, queries, liveliness."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from schemas import Header, SchemaError, Twist
from telesocial import endpoints
from telesocial.inbox import Inbox
from telesocial.loop import RateLoop
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port, wait_for


def twist(v: float, source: str = "test") -> Twist:
    return Twist(header=Header(stamp=time.time()), v=v, omega=0.0, source=source)


def make_node(name: str, zargs: ZenohArgs, **kwargs) -> Node:
    return Node(name, zargs, open_timeout=5.0, handle_signals=False, **kwargs).open()


def test_two_nodes_exchange_typed_messages_through_the_router(zargs: ZenohArgs) -> None:
    got: list[Twist] = []
    with make_node("alpha", zargs) as alpha, make_node("beta", zargs) as beta:
        beta.subscribe("policy/cmd_vel", got.append)
        time.sleep(0.3)  # let the subscription reach the router
        for i in range(5):
            alpha.publish("policy/cmd_vel", twist(0.1 * i))
        assert wait_for(lambda: len(got) == 5)
    assert [m.v for m in got] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert [m.header.seq for m in got] == [0, 1, 2, 3, 4]
    assert all(isinstance(m, Twist) and m.source == "test" for m in got)


def test_invalid_message_is_refused_at_the_sender(zargs: ZenohArgs) -> None:
    got: list[Twist] = []
    with make_node("alpha", zargs) as alpha, make_node("beta", zargs) as beta:
        beta.subscribe("policy/cmd_vel", got.append)
        time.sleep(0.3)
        with pytest.raises(SchemaError) as err:
            alpha.publish("policy/cmd_vel", twist(float("nan")))
        assert err.value.field == "v"
        alpha.publish("policy/cmd_vel", twist(0.5))
        assert wait_for(lambda: len(got) == 1)
        stats = alpha.stats()["publishers"]["policy/cmd_vel"]
    assert got[0].v == 0.5 and got[0].header.seq == 0  # the refused one used no seq
    assert stats == {"sent": 1, "rejected": 1, "discarded": 0}


def test_malformed_bytes_are_counted_and_do_not_stop_the_subscriber(zargs: ZenohArgs) -> None:
    got: list[Twist] = []
    with make_node("beta", zargs) as beta:
        sub = beta.subscribe("policy/cmd_vel", got.append)
        raw = zenoh.open(zargs.zenoh_config())
        try:
            time.sleep(0.3)
            key = "testbot/policy/cmd_vel"
            raw.put(key, b"not json")
            raw.put(key, b'{"header":{},"v":1e999,"omega":0,"source":"x"}')
            raw.put(key, b'{"header":{},"v":0.2,"omega":0,"source":"x"}')
            # Valid JSON under another schema name is not a Twist.
            raw.put(
                key,
                b'{"header":{},"v":0.2,"omega":0,"source":"x"}',
                encoding=zenoh.Encoding.APPLICATION_JSON.with_schema("telesocial.Odometry"),
            )
            assert wait_for(lambda: sub.stats()["received"] == 4)
            assert wait_for(lambda: sub.stats()["rejected"] == 3)
        finally:
            raw.close()
    assert [m.v for m in got] == [0.2]


def test_a_stuck_handler_does_not_delay_another_subscription(zargs: ZenohArgs) -> None:
    """One handler blocks outright; the other subscription of the same session keeps up."""
    release = threading.Event()
    fast: list[tuple[float, float]] = []

    def stuck(_msg: Twist) -> None:
        release.wait(10.0)

    with make_node("pub", zargs) as pub, make_node("sub", zargs) as sub:
        slow_sub = sub.subscribe("pilot/cmd_vel", stuck, capacity=4)
        sub.subscribe("policy/cmd_vel", lambda m: fast.append((m.header.stamp, time.time())))
        time.sleep(0.3)
        n = 100
        for i in range(n):
            pub.publish("pilot/cmd_vel", twist(0.1, "pilot"))
            pub.publish("policy/cmd_vel", twist(0.01 * i))
            time.sleep(0.002)
        assert wait_for(lambda: len(fast) == n)
        slow = slow_sub.stats()
        release.set()
    # The stuck handler took one message and its ring kept the newest 4; the rest
    # were dropped and counted, never queued without bound.
    assert slow["received"] == n
    assert slow["dropped"] == n - 1 - 4
    latencies = sorted(done - sent for sent, done in fast)
    # Loose on purpose (a noisy 2-core machine): a stall would be ≥ the 10 s wait.
    assert latencies[-1] < 2.0


def test_pull_mode_recv_and_latest(zargs: ZenohArgs) -> None:
    with make_node("pub", zargs) as pub, make_node("sub", zargs) as sub:
        pulled = sub.subscribe("pilot/cmd_vel", capacity=8)
        time.sleep(0.3)
        pub.publish("pilot/cmd_vel", twist(0.1))
        first = pulled.recv(timeout=5.0)
        assert first is not None and first.v == pytest.approx(0.1)
        for i in range(3):
            pub.publish("pilot/cmd_vel", twist(0.2 + i))
        assert wait_for(lambda: len(pulled.inbox) == 3)
        newest = pulled.latest()
        assert newest is not None and newest.v == pytest.approx(2.2)
        assert pulled.recv(timeout=0.05) is None


def test_queryable_answers_json_and_reports_errors(zargs: ZenohArgs) -> None:
    def control(request: dict) -> dict:
        if request.get("op") == "boom":
            raise ValueError("no such op")
        return {"echo": request}

    with make_node("server", zargs) as server, make_node("client", zargs, announce=False) as cli:
        server.queryable("policy/control", control)
        time.sleep(0.3)
        (ok,) = cli.query("policy/control", {"op": "list"})
        assert ok.ok and ok.data == {"echo": {"op": "list"}}
        (bad,) = cli.query("policy/control", {"op": "boom"})
        assert not bad.ok and "no such op" in bad.data["error"]
        raw = [r for r in cli.session.get("testbot/policy/control", payload=b"[1,2]", timeout=2)]
        assert len(raw) == 1 and raw[0].err is not None
        (stats,) = cli.query("node/server/stats")
        assert stats.data["service"] == "server"
        assert stats.data["queryables"]["policy/control"] == {
            "answered": 1,
            "errors": 2,
            "dropped": 0,
        }


def test_liveliness_token_comes_and_goes(zargs: ZenohArgs) -> None:
    seen: dict[str, bool] = {}
    with make_node("watcher", zargs, announce=False) as watcher:
        watcher.watch_alive(lambda service, _instance, alive: seen.__setitem__(service, alive))
        early = make_node("early", zargs)
        assert wait_for(lambda: seen.get("early") is True)
        early.close()
        assert wait_for(lambda: seen.get("early") is False)
    # CLI-style nodes declare no token.
    assert "watcher" not in seen


def test_late_watcher_sees_services_already_alive(zargs: ZenohArgs) -> None:
    seen: dict[str, bool] = {}
    with make_node("svc", zargs), make_node("late", zargs, announce=False) as late:
        late.watch_alive(lambda service, _instance, alive: seen.__setitem__(service, alive))
        assert wait_for(lambda: seen.get("svc") is True)


class _FakeTime:
    """A clock that moves only when work is done or the loop waits: a loop on it runs
    the same on a loaded machine as on an idle one."""

    def __init__(self, ticks: int) -> None:
        self.now = 0.0
        self.left = ticks

    def clock(self) -> float:
        return self.now

    # The loop's stop event: set once `ticks` ticks ran; waiting moves time on.
    def is_set(self) -> bool:
        return self.left <= 0

    def wait(self, timeout: float) -> bool:
        self.now += timeout
        return self.is_set()


def test_a_loop_ticks_on_its_grid_and_counts_overruns_and_skipped_ticks() -> None:
    fake = _FakeTime(ticks=8)
    starts: list[float] = []

    def work() -> None:
        starts.append(round(fake.now, 9))
        fake.left -= 1
        # The fourth tick takes 2.5 periods: it ends past two deadlines.
        fake.now += 0.25 if len(starts) == 4 else 0.01

    loop = RateLoop("grid", 0.1, work, fake, clock=fake.clock, sleep=fake.wait)  # type: ignore[arg-type]
    loop._run()  # on this thread: the fake time drives it
    # On the grid start + k·period; after the overrun it skips to the next future point
    # (0.6: 0.4 and 0.5 had passed) instead of bursting late ticks.
    assert starts == [0.0, 0.1, 0.2, 0.3, 0.6, 0.7, 0.8, 0.9]
    assert (loop.ticks, loop.overruns, loop.skipped, loop.errors) == (8, 1, 2, 0)
    assert loop.max_duration == pytest.approx(0.25)


def test_a_nudge_ticks_at_once_and_moves_the_grid_there() -> None:
    fake = _FakeTime(ticks=6)
    starts: list[float] = []

    def sleep(timeout: float) -> bool:
        # A nudge comes 0.03 s into the second period, and one 0.005 s after that tick.
        if round(fake.now, 9) in (0.1, 0.13) and len(starts) in (2, 3):
            fake.now += 0.03 if len(starts) == 2 else 0.005
            loop.nudge()
            return True
        return fake.wait(timeout)

    def work() -> None:
        starts.append(round(fake.now, 9))
        fake.left -= 1

    loop = RateLoop("grid", 0.1, work, fake, clock=fake.clock, min_gap=0.025, sleep=sleep)  # type: ignore[arg-type]
    loop._run()
    # 0.13: the nudge's tick, a period after it the grid goes on (0.23, 0.33 ...); the
    # second nudge came 5 ms after a tick and waited for min_gap (0.155).
    assert starts == [0.0, 0.1, 0.13, 0.155, 0.255, 0.355]
    assert loop.nudged == 2


def test_every_runs_on_its_own_thread_and_stops_with_the_node(zargs: ZenohArgs) -> None:
    ticks: list[float] = []
    with make_node("looper", zargs) as node:
        started = time.monotonic()
        loop = node.every(0.02, lambda: ticks.append(time.monotonic()), name="tick")
        assert wait_for(lambda: len(ticks) >= 10)
        assert node.stats()["loops"]["tick"]["ticks"] >= 10
        # Never faster than its grid, however the machine is loaded.
        assert len(ticks) <= (time.monotonic() - started) / 0.02 + 2
    count = len(ticks)
    time.sleep(0.1)
    assert len(ticks) == count  # closed: the loop stopped
    assert loop.errors == 0


def test_open_gives_up_with_a_clear_error_when_no_router() -> None:
    args = ZenohArgs(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"], robot="testbot")
    node = Node("lonely", args, open_timeout=0.5, handle_signals=False)
    started = time.monotonic()
    with pytest.raises(ConnectionError, match="no zenoh router"):
        node.open()
    assert time.monotonic() - started < 3.0


def test_service_names_and_topics_are_checked(zargs: ZenohArgs) -> None:
    with pytest.raises(ValueError):
        Node("a/b", zargs)
    with make_node("ok", zargs) as node:
        with pytest.raises(KeyError, match="unknown topic"):
            node.publisher("no/such/topic")
        with pytest.raises(SchemaError):
            node.publisher("policy/cmd_vel").publish(node.header())  # type: ignore[arg-type]


def test_a_state_topic_reaches_a_subscriber_that_comes_after_the_publish(zargs: ZenohArgs) -> None:
    from schemas.messages import TargetSelection

    with make_node("pilot", zargs) as pilot:
        pilot.publish("pilot/target", TargetSelection(header=Header(stamp=3.0), x=1.0, y=2.0))
        pilot.publish("policy/cmd_vel", twist(0.3))  # a stream: gone once sent
        time.sleep(0.3)
        with make_node("late", zargs) as late:
            targets: list[TargetSelection] = []
            commands: list[Twist] = []
            late.subscribe("pilot/target", targets.append)
            late.subscribe("policy/cmd_vel", commands.append)
            assert wait_for(lambda: len(targets) == 1, timeout=3.0)
            time.sleep(0.3)
    assert (targets[0].x, targets[0].y, targets[0].header.stamp) == (1.0, 2.0, 3.0)
    assert commands == []


def test_a_service_announces_itself_when_ready_not_when_open(zargs: ZenohArgs) -> None:
    seen: list[tuple[str, bool]] = []
    with make_node("watcher", zargs, announce=False) as watcher:
        watcher.watch_alive(lambda name, _instance, alive: seen.append((name, alive)))
        with make_node("loader", zargs, ready_later=True) as loader:
            time.sleep(0.4)
            assert ("loader", True) not in seen  # still loading: not serving yet
            loader.ready()
            assert wait_for(lambda: ("loader", True) in seen, timeout=3.0)


def test_an_inbox_passes_items_through_only_when_nothing_waits() -> None:
    inbox: Inbox[int] = Inbox(2)
    assert inbox.put(1) is False and inbox.put(2) is False and inbox.put(3) is False
    assert (inbox.received, inbox.dropped, len(inbox)) == (3, 1, 2)
    # Queued items would be overtaken by ones handled at once: refused.
    assert inbox.pass_through(True) is False
    assert inbox.drain() == [2, 3]
    assert inbox.pass_through(True) is True
    assert inbox.put(4) is True  # counted, not queued: the caller handles it
    assert (inbox.received, len(inbox)) == (4, 0)
    assert inbox.pass_through(False) is False
    assert inbox.put(5) is False and inbox.get(timeout=0) == 5
    inbox.close()
    assert inbox.put(6) is False and inbox.get(timeout=0) is None and len(inbox) == 0


def test_a_fast_handler_moves_to_the_callback_thread_and_a_slow_call_sends_it_back(
    zargs: ZenohArgs, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(endpoints, "PROMOTE_AFTER", 5)
    got: list[tuple[float, str]] = []

    def handler(msg: Twist) -> None:
        if msg.v < 0:
            time.sleep(10 * endpoints.INLINE_MAX)  # slow by construction
        got.append((msg.v, threading.current_thread().name))

    with make_node("pub", zargs) as pub, make_node("sub", zargs) as sub:
        fast = sub.subscribe("policy/cmd_vel", handler, capacity=1000)
        time.sleep(0.3)
        sent = 0
        # A noisy machine may count a call slow now and then: send until it moved.
        while not fast.inbox.passing and sent < 500:
            pub.publish("policy/cmd_vel", twist(float(sent)))
            sent += 1
            wait_for(lambda n=sent: len(got) == n)
        assert fast.inbox.passing and fast.promoted >= 1
        demoted = fast.demoted
        pub.publish("policy/cmd_vel", twist(-1.0))
        assert wait_for(lambda: len(got) == sent + 1)
        assert fast.demoted == demoted + 1 and not fast.inbox.passing
        pub.publish("policy/cmd_vel", twist(1e6))
        assert wait_for(lambda: len(got) == sent + 2)
        stats = fast.stats()
    values = [v for v, _ in got]
    assert values == [float(i) for i in range(sent)] + [-1.0, 1e6]  # in order, none lost
    worker = f"Subscription-{fast.key}"
    assert got[-2][1] != worker  # the slow call ran where the fast ones had moved
    assert got[-1][1] == worker  # and the next one back on the worker
    assert stats["received"] == stats["handled"] == sent + 2 and stats["dropped"] == 0
