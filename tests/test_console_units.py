"""The console's logic without Zenoh or a browser: outboxes, role checks, logins, the app."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from schemas.messages import Feedback, Header, Message, Twist
from services.console.__main__ import parse_listen
from services.console.actions import ActionError, Actions, Desk
from services.console.auth import (
    EXPIRED,
    LOGGED_OUT,
    PASSWORD_CHANGED,
    ROLE_CHANGED,
    USER_REMOVED,
    USERS_UNREADABLE,
    LoginError,
    Logins,
    Throttled,
    UsersFile,
)
from services.console.outbox import Outbox
from services.console.views import SCENE_TOPICS, topics_for
from telesocial.endpoints import QueryReply
from telesocial.router_config import is_loopback_host as is_loopback
from telesocial.secrets import Secrets, SecretsError, User

pytestmark = pytest.mark.timeout(30)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ---------------------------------------------------------------- outbox


def test_outbox_keeps_the_newest_per_topic_and_sends_at_most_20_a_second() -> None:
    clock = Clock()
    box = Outbox(clock=clock)
    woken = []
    box.wake = lambda: woken.append(1)
    for i in range(100):  # a burst between two sends: one message per topic survives
        box.offer("perception/tracks", json.dumps({"i": i}), 1.0 + i)
        box.offer("base/odom", json.dumps({"i": i}), 2.0)
    batch = json.loads(box.take() or "")
    assert batch["topics"]["perception/tracks"] == [{"i": 99}, 100.0]
    assert set(batch["topics"]) == {"perception/tracks", "base/odom"}
    assert box.stats()["coalesced"] == 198 and len(woken) == 200
    box.offer("base/odom", "{}", 3.0)
    assert box.take() is None and box.delay() == pytest.approx(0.05)  # too soon
    clock.t = 0.05
    assert box.take() is not None and box.take() is None  # sent; nothing pending


def test_outbox_events_are_never_merged_and_drop_oldest_when_full() -> None:
    clock = Clock()
    box = Outbox(capacity=3, clock=clock)
    for i in range(5):
        box.event({"t": "event", "i": i})
    batch = json.loads(box.take() or "")
    assert [e["i"] for e in batch["events"]] == [2, 3, 4]
    assert box.stats()["dropped"] == 2
    with pytest.raises(ValueError, match="rate"):
        Outbox(rate=60)


# ---------------------------------------------------------------- actions


class FakeEdge:
    def __init__(self) -> None:
        self.queries: list[tuple[str, dict[str, Any]]] = []
        self.published: list[tuple[str, Message]] = []
        self.answer: list[QueryReply] = [QueryReply("r/x", True, {"op": "ok"})]

    def query(self, name: str, request: dict[str, Any], timeout: float) -> list[QueryReply]:
        self.queries.append((name, request))
        return self.answer

    def publish(self, name: str, message: Message) -> None:
        self.published.append((name, message))

    def header(self) -> Header:
        return Header(stamp=5.0)


def test_a_visitor_may_press_the_button_and_nothing_else() -> None:
    edge = FakeEdge()
    actions = Actions(edge)
    ana = Desk("ana", "visitor")
    for forged in (
        {"do": "policy", "request": {"op": "use", "policy": "lstm"}},
        {"do": "safety", "request": {"op": "reset"}},
        {"do": "teleop", "v": 0.5, "omega": 0.0},
        {"do": "recorder", "request": {"op": "stop"}},
    ):
        with pytest.raises(ActionError, match="role visitor") as err:
            actions.parse(ana, json.dumps(forged))
        assert err.value.kind == "refused"
    assert actions.counters["refused"] == 4 and edge.queries == [] and edge.published == []
    actions.run(ana, actions.parse(ana, '{"do": "feedback", "pressed": true}'))
    actions.run(ana, actions.parse(ana, '{"do": "feedback", "pressed": true}'))  # held: once
    actions.leave(ana)  # the browser went with the button down: released
    sent = [m for _, m in edge.published]
    assert [(m.pressed, m.visitor) for m in sent if isinstance(m, Feedback)] == [
        (True, "ana"),
        (False, "ana"),
    ]


def test_a_monitor_sees_but_may_not_act() -> None:
    actions = Actions(FakeEdge())
    eve = Desk("eve", "monitor")
    for verb in ('"policy", "request": {"op": "list"}', '"feedback", "pressed": true'):
        with pytest.raises(ActionError, match="role monitor"):
            actions.parse(eve, '{"do": ' + verb + "}")


def test_an_operator_swaps_and_drives_through_the_same_control_queries() -> None:
    edge = FakeEdge()
    actions = Actions(edge)
    op = Desk("operator", "operator")
    request = actions.parse(
        op, '{"id": 7, "do": "policy", "request": {"op": "use", "policy": "lstm"}}'
    )
    assert request.id == 7 and actions.run(op, request) == {"op": "ok"}
    assert edge.queries[-1] == ("policy/control", {"op": "use", "policy": "lstm"})
    actions.run(op, actions.parse(op, '{"do": "safety", "request": {"op": "estop"}}'))
    assert edge.queries[-1] == ("safety/control", {"op": "estop", "origin": "console:operator"})
    actions.run(op, actions.parse(op, '{"do": "teleop", "v": 0.3, "omega": -0.5}'))
    name, twist = edge.published[-1]
    assert name == "pilot/cmd_vel" and isinstance(twist, Twist)
    assert (twist.v, twist.omega, twist.source) == (0.3, -0.5, "pilot")
    edge.answer = [QueryReply("r/x", False, {"error": "unknown policy 'x'"})]
    with pytest.raises(ActionError, match="unknown policy"):
        actions.run(
            op, actions.parse(op, '{"do": "policy", "request": {"op": "use", "policy": "x"}}')
        )
    edge.answer = []
    with pytest.raises(ActionError, match="nobody answered"):
        actions.run(op, actions.parse(op, '{"do": "safety", "request": {"op": "status"}}'))
    assert actions.counters["failed"] == 2


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("not json", "not JSON"),
        ("[1]", "JSON object"),
        ('{"do": "fly"}', "unknown 'do'"),
        ('{"do": "policy", "request": {"op": "delete"}}', "unknown op"),
        ('{"do": "policy", "request": {"op": "use", "extra": 1}}', "unknown field"),
        ('{"do": "policy", "request": "use"}', "must be a JSON object"),
        ('{"do": "teleop", "v": 1e9, "omega": 0}', "within"),
        ('{"do": "teleop", "v": "fast", "omega": 0}', "a number"),
        ('{"do": "teleop", "v": NaN, "omega": 0}', "finite"),
        ('{"do": "teleop", "v": 0}', "only"),
        ('{"do": "feedback", "pressed": "yes"}', "pressed"),
        ('{"id": "x", "do": "feedback"}', "'id'"),
        ("x" * 5000, "at most"),
    ],
)
def test_bad_requests_are_clear_errors_and_counted(text: str, why: str) -> None:
    actions = Actions(FakeEdge())
    op = Desk("operator", "operator")
    with pytest.raises(ActionError, match=why) as err:
        actions.run(op, actions.parse(op, text))
    assert err.value.kind == "bad" and actions.counters["bad"] == 1


def test_teleop_is_throttled_past_25_a_second() -> None:
    clock = Clock()
    edge = FakeEdge()
    actions = Actions(edge, clock=clock)
    op = Desk("operator", "operator")
    command = '{"do": "teleop", "v": 0.1, "omega": 0}'
    for i in range(25):
        clock.t = i * 0.01
        actions.run(op, actions.parse(op, command))
    with pytest.raises(ActionError, match="teleop commands a second"):
        actions.run(op, actions.parse(op, command))
    clock.t = 1.5
    actions.run(op, actions.parse(op, command))
    assert len(edge.published) == 26 and actions.counters["throttled"] == 1


# ---------------------------------------------------------------- logins and views


def _users() -> dict[str, User]:
    return {
        "ana": User("ana", "visitor", "pw-ana"),
        "operator": User("operator", "operator", "pw-op"),
        "console": User("console", "operator", "pw-console"),
        "safety": User("safety", "safety", "pw-safety"),
    }


def test_logins_give_the_users_role_and_refuse_the_rest() -> None:
    clock = Clock()
    logins = Logins(_users, ttl=10, clock=clock)
    session = logins.login("ana", "pw-ana")
    assert (session.user, session.role) == ("ana", "visitor")
    assert logins.session(session.token) == session
    for name, password in (("ana", "nope"), ("ghost", "pw-ana"), ("", ""), (None, 3)):
        with pytest.raises(LoginError):
            logins.login(name, password)
    for service in ("console", "safety"):  # a process's own user is not a person's
        with pytest.raises(LoginError, match="not a person"):
            logins.login(service, f"pw-{service}")
    clock.t = 11
    assert logins.session(session.token) is None  # expired
    assert [(e.user, e.reason) for e in logins.sweep()] == [("ana", EXPIRED)]
    assert logins.sweep() == []  # told once
    assert logins.counters["logins"] == 1 and logins.counters["login_failures"] == 6
    assert logins.counters["sessions_ended"] == 1


def test_an_open_console_keeps_no_sessions_and_ends_none() -> None:
    logins = Logins(None, ttl=10)
    session = logins.login(None, None)
    assert session.role == "operator"  # no secrets: loopback only
    assert logins.session(session.token) is None  # nothing kept: the app makes a new one
    assert logins.sweep() == []


class Users:
    """users.json as a dict a test edits, as `telesocial users` edits the file."""

    def __init__(self) -> None:
        self.users = _users()
        self.broken = False

    def __call__(self) -> dict[str, User]:
        if self.broken:
            raise SecretsError("users.json is malformed: Expecting value")
        return dict(self.users)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda u: u.pop("ana"), USER_REMOVED),
        (lambda u: u.update(ana=User("ana", "visitor", "pw-new")), PASSWORD_CHANGED),
        (lambda u: u.update(ana=User("ana", "operator", "pw-other")), ROLE_CHANGED),
    ],
    ids=["removed", "rotated", "role-changed"],
)
def test_a_changed_user_ends_its_sessions_and_no_other(change: Any, reason: str) -> None:
    users = Users()
    logins = Logins(users, ttl=100, clock=Clock())
    ana = [logins.login("ana", "pw-ana"), logins.login("ana", "pw-ana")]  # two browsers
    op = logins.login("operator", "pw-op")
    assert logins.sweep() == []
    change(users.users)
    ended = logins.sweep()
    assert sorted((e.token, e.reason) for e in ended) == sorted((s.token, reason) for s in ana)
    assert all(logins.session(s.token) is None for s in ana)
    assert logins.session(op.token) == op and logins.sweep() == []


def test_a_lookup_ends_a_changed_session_and_the_sweep_says_why() -> None:
    users = Users()
    logins = Logins(users, ttl=100, clock=Clock())
    session = logins.login("ana", "pw-ana")
    users.users["ana"] = User("ana", "visitor", "pw-rotated")
    assert logins.session(session.token) is None  # refused at once, before any sweep
    assert [e.reason for e in logins.sweep()] == [PASSWORD_CHANGED]
    other = logins.login("ana", "pw-rotated")
    logins.logout(other.token)
    logins.logout(other.token)  # twice: told once
    logins.logout(None)
    assert [(e.token, e.reason) for e in logins.sweep()] == [(other.token, LOGGED_OUT)]


def test_unreadable_users_end_every_session_and_are_counted() -> None:
    users = Users()
    logins = Logins(users, ttl=100, clock=Clock())
    sessions = [logins.login("ana", "pw-ana"), logins.login("operator", "pw-op")]
    users.broken = True  # nobody's password can be confirmed: fail closed
    assert {e.reason for e in logins.sweep()} == {USERS_UNREADABLE}
    assert all(logins.session(s.token) is None for s in sessions)
    assert logins.counters["users_unreadable"] == 1
    assert logins.sweep() == []  # no sessions left: the file is not read again
    assert logins.counters["users_unreadable"] == 1
    with pytest.raises(SecretsError, match="malformed"):
        logins.login("ana", "pw-ana")


def _fail(logins: Logins, name: str, address: str | None = "10.0.0.1") -> float:
    """One wrong password; the wait it was refused with, 0 if it was merely wrong."""
    try:
        logins.login(name, "wrong", address)
    except Throttled as exc:
        return exc.retry_after
    except LoginError:
        return 0.0
    raise AssertionError("a wrong password logged in")


def test_failed_logins_of_a_name_wait_1_s_doubling_to_60_and_a_success_forgives() -> None:
    clock = Clock()
    logins = Logins(Users(), clock=clock)
    assert [_fail(logins, "ana", f"10.0.0.{i}") for i in range(3)] == [0, 0, 0]
    waits = []
    for i in range(9):  # each wait sat out, then another wrong password
        waits.append(_fail(logins, "ana", f"10.0.1.{i}"))
        clock.t += waits[-1]
        assert _fail(logins, "ana", f"10.0.1.{i}") == 0  # allowed again, and wrong again
    assert waits == [1, 2, 4, 8, 16, 32, 60, 60, 60]
    # While locked even the right password is refused: the lock tells a guesser nothing.
    with pytest.raises(Throttled, match="try again in 60 s") as err:
        logins.login("ana", "pw-ana", "10.0.2.1")
    assert err.value.retry_after == 60
    clock.t += 60
    logins.login("ana", "pw-ana", "10.0.2.1")
    assert _fail(logins, "ana", "10.0.2.2") == 0  # forgiven: three free failures again
    assert logins.counters["throttled"] == 10


def test_failed_logins_from_an_address_lock_every_name_from_it_only() -> None:
    clock = Clock()
    logins = Logins(Users(), clock=clock)
    for name in ("ghost", "ana", "zed"):  # a guesser trying names, one failure each
        assert _fail(logins, name, "10.9.9.9") == 0
    assert _fail(logins, "operator", "10.9.9.9") == 1.0
    logins.login("operator", "pw-op", "10.0.0.2")  # another address is not locked
    clock.t = 1.0
    assert _fail(logins, "someone", "10.9.9.9") == 0  # the wait sat out: wrong, now 2 s
    assert _fail(logins, "someone", "10.9.9.9") == 2.0
    clock.t = 3.0
    logins.login("ana", "pw-ana", "10.9.9.9")  # a success forgives the address
    assert _fail(logins, "x", "10.9.9.9") == 0 and _fail(logins, "y", "10.9.9.9") == 0


def test_a_flood_of_names_is_forgotten_oldest_first() -> None:
    from services.console.auth import Throttle

    clock = Clock()
    throttle = Throttle(clock, free=1, keys=100)
    for i in range(1000):
        throttle.fail(f"name-{i}")
    assert throttle.wait("name-0") == 0 and throttle.wait("name-999") == 1.0
    assert len(throttle._failures) == 100


def test_users_file_re_reads_only_when_users_json_changes(tmp_path: Path) -> None:
    store = Secrets(tmp_path / "secrets")
    store.ensure()
    store.add("rita", "visitor")
    users = UsersFile(store)
    logins = Logins(users, ttl=100, clock=Clock())
    session = logins.login("rita", store.password_of("rita"))
    for _ in range(50):
        assert logins.session(session.token) == session
    assert users.reads == 1  # 51 checks, one read
    store.rotate("rita")  # same size, same second maybe: a new file all the same
    assert logins.session(session.token) is None and users.reads == 2
    assert [e.reason for e in logins.sweep()] == [PASSWORD_CHANGED]
    (tmp_path / "secrets" / "users.json").unlink()
    with pytest.raises(SecretsError, match="no secrets"):
        users()


def test_a_visitor_is_sent_the_scene_only() -> None:
    assert topics_for("visitor") == SCENE_TOPICS
    assert "policy/status" not in topics_for("visitor")
    assert {"policy/status", "policy/input", "safety/status"} <= topics_for("monitor")


def test_listen_addresses() -> None:
    assert parse_listen("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_listen("[::1]:9000") == ("::1", 9000)
    for bad in ("8080", "host:", "host:99999", ":80"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_listen(bad)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.1.2.3")


def test_an_exposed_console_without_logins_refuses_to_start() -> None:
    from services.console.__main__ import main

    assert main(["--listen", "0.0.0.0:18080", "--secrets", "none"]) == 2
