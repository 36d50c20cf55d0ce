"""Access control, every case: each topic and queryable × each user × each operation,
against the router `telesocial up` runs, checked on the receiving side.

Every user `telesocial up` makes logs in as itself (the services, the console,
Foxglove, the ROS 2 bridge, the replay tool, the humans), and so does a second
user of each role ("probe-ROLE"), which also does the other end, so no delivery
inside one session (which Zenoh makes without the router) can pass for an
allowed one. For every case the outcome must be what the generated rules say
(telesocial/access.py `may`, per user where liveliness and stats are): the
allowed ones work and the denied ones have no effect. Besides the table's keys:
wildcard subscriptions (the robot's `**` and the whole network's) and the ROS 2
keys outside the robot prefix. No credentials and a wrong password are refused
at login.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from schemas.topics import ANSWERED_BY, NODE_STATS, TOPICS
from telesocial.access import ROLES, SERVICE_OF_USER, may, may_outside
from tests.access_probe import RouterProcess, session
from tests.helpers import wait_for

ROBOT = "aclbot"
SETTLE = 1.0  # s for declarations and samples to cross the router
NONE = zenoh.ConsolidationMode.NONE  # every reply, even several on one key
QUERYABLES = [*ANSWERED_BY, *(NODE_STATS.format(service=s) for s in SERVICE_OF_USER)]
#: ROS 2 keys of domain 0 (rmw_zenoh's: topic, type, hash), outside every robot prefix.
ROS_KEYS = {
    "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45": "probe-ros2",
    "0/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1": "probe-sim",
    "0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9": "probe-sim",
    "0/rosout/rcl_interfaces::msg::dds_::Log_/RIHS01_x": "probe-sim",
}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    directory = tmp_path_factory.mktemp("acl") / "secrets"
    router = RouterProcess(directory, ROBOT)
    for role in ROLES:
        router.secrets.add(f"probe-{role}", role)
    router.stop()  # the router reads users when it starts
    router = RouterProcess(directory, ROBOT)
    users = router.secrets.users()
    sessions: dict[str, zenoh.Session] = {}
    try:
        for name, user in users.items():
            sessions[name] = session(router.endpoint, name, user.password)
        roles = {name: user.role for name, user in users.items()}
        yield {"router": router, "sessions": sessions, "roles": roles, "cases": {}, "expected": {}}
    finally:
        for s in sessions.values():
            s.close()
        router.stop()


def _check(stack: dict, case: tuple[str, str, str], happened: bool, expected: bool) -> str | None:
    """Record one (user, key, operation) case; the line saying how it went wrong, or None."""
    stack["cases"][case] = happened
    stack["expected"][case] = expected
    if happened != expected:
        user, key, operation = case
        role = stack["roles"][user]
        return f"{user} ({role}) {operation} {key}: {'happened' if happened else 'had no effect'}"
    return None


def _may(stack: dict, user: str, operation: str, name: str) -> bool:
    return may(stack["roles"][user], operation, name, user=user)


def _users(stack: dict) -> list[str]:
    return sorted(stack["sessions"])


def _wrong(lines: list[str | None]) -> list[str]:
    return [line for line in lines if line]


def test_no_credentials_and_a_wrong_password_are_refused(stack: dict) -> None:
    endpoint = stack["router"].endpoint
    with pytest.raises(zenoh.ZError):
        session(endpoint, None, None)
    with pytest.raises(zenoh.ZError):
        session(endpoint, "operator", "not-the-password")
    with pytest.raises(zenoh.ZError):
        session(endpoint, "nobody", "x")


def test_put(stack: dict) -> None:
    """Each user puts each topic; two readers elsewhere see only the allowed ones (the
    other reader judges a reader's own puts, which its session delivers to itself)."""
    s = stack["sessions"]
    got: set[tuple[str, str, str]] = set()
    readers = ("probe-monitor", "monitor")
    subs = [
        s[reader].declare_subscriber(
            f"{ROBOT}/**",
            lambda x, r=reader: got.add(
                (str(x.key_expr).removeprefix(f"{ROBOT}/"), x.payload.to_bytes().decode(), r)
            ),
        )
        for reader in readers
    ]
    time.sleep(SETTLE)
    for name in TOPICS:
        for user in _users(stack):
            s[user].put(f"{ROBOT}/{name}", user)
    time.sleep(SETTLE)
    for sub in subs:
        sub.undeclare()

    def seen(name: str, user: str) -> bool:
        return any((name, user, r) in got for r in readers if r != user)

    wrong = [
        _check(stack, (u, n, "put"), seen(n, u), _may(stack, u, "put", n))
        for n in TOPICS
        for u in _users(stack)
    ]
    assert not _wrong(wrong), _wrong(wrong)


def test_subscribe(stack: dict) -> None:
    """Each user subscribes each topic, the robot's `**` and the network's `**`; two allowed
    publishers put each topic (the user named after the role and its probe: a session
    delivers its own puts to itself, so each subscriber is judged on the other's); each
    subscription gets what its user may read, and nothing else: a wildcard one too."""
    s = stack["sessions"]
    got: set[tuple[str, str, str]] = set()  # (subscription, topic, user) of a foreign put
    subs = []

    def on_sample(sample: zenoh.Sample, what: str, user: str) -> None:
        if sample.payload.to_bytes().decode() != user:
            got.add((what, str(sample.key_expr).removeprefix(f"{ROBOT}/"), user))

    for user in _users(stack):
        for what in (*TOPICS, f"{ROBOT}/**", "**"):
            key = what if what.endswith("**") else f"{ROBOT}/{what}"
            subs.append(
                s[user].declare_subscriber(key, lambda x, w=what, u=user: on_sample(x, w, u))
            )
    time.sleep(SETTLE)
    for name, spec in TOPICS.items():
        for putter in (spec.put_by[0], f"probe-{spec.put_by[0]}"):
            s[putter].put(f"{ROBOT}/{name}", putter)
    time.sleep(SETTLE)
    for sub in subs:
        sub.undeclare()
    wrong = []
    for user in _users(stack):
        for name in TOPICS:
            expected = _may(stack, user, "sub", name)
            wrong.append(_check(stack, (user, name, "sub"), (name, name, user) in got, expected))
        for wildcard in (f"{ROBOT}/**", "**"):
            received = {t for w, t, u in got if w == wildcard and u == user}
            allowed = {n for n in TOPICS if _may(stack, user, "sub", n)}
            # Judged whole: exactly the readable topics come through the wildcard.
            wrong.append(_check(stack, (user, wildcard, "sub"), received == allowed, True))
    assert not _wrong(wrong), _wrong(wrong)


def test_ros2_keys_outside_the_robot(stack: dict) -> None:
    """Each user puts and subscribes ROS 2 domain 0's topics: only the bridge may put
    `/cmd_vel` (what a ROS base obeys) and read `/scan` and `/odom`, only the robot
    side the other way round, and nobody `/rosout`."""
    s = stack["sessions"]
    got: set[tuple[str, str, str]] = set()  # (key, putter, receiver)
    subs = []
    for user in _users(stack):
        for key in ROS_KEYS:
            subs.append(
                s[user].declare_subscriber(
                    key, lambda x, k=key, u=user: got.add((k, x.payload.to_bytes().decode(), u))
                )
            )
    time.sleep(SETTLE)
    for key in ROS_KEYS:
        for user in _users(stack):
            s[user].put(key, user)
    time.sleep(SETTLE)
    for sub in subs:
        sub.undeclare()
    wrong = []
    for key, allowed_putter in ROS_KEYS.items():
        readers = {u for u in _users(stack) if may_outside(stack["roles"][u], "sub", key, 0)}
        putters = {u for u in _users(stack) if may_outside(stack["roles"][u], "put", key, 0)}
        for user in _users(stack):
            # A put is seen by any allowed reader (another session than the putter's).
            put = any((key, user, r) in got for r in readers if r != user)
            wrong.append(_check(stack, (user, key, "put"), put, user in putters))
            # A subscription gets the allowed putter's sample.
            sub = any((key, p, user) in got for p in putters if p != user)
            wrong.append(_check(stack, (user, key, "sub"), sub, user in readers and bool(putters)))
        if allowed_putter in putters:
            assert readers, f"nobody reads {key}: the put of {allowed_putter} went unchecked"
    assert not _wrong(wrong), _wrong(wrong)


def _answerers(name: str) -> tuple[str, ...]:
    """Who answers a queryable in this test: its service's user and that role's probe; a
    service's stats only its own user may answer."""
    if name in ANSWERED_BY:
        return ANSWERED_BY[name], f"probe-{ANSWERED_BY[name]}"
    return (name.split("/")[1],)


def test_query(stack: dict) -> None:
    """Each user asks each queryable of its rightful service(s); only the allowed get a reply
    from another session than their own. A service's user asking its own stats is the one
    case no other session can answer, and is left out (its own session would)."""
    s = stack["sessions"]
    queryables = [
        s[who].declare_queryable(
            f"{ROBOT}/{q}", lambda query, k=q, w=who: query.reply(f"{ROBOT}/{k}", w)
        )
        for q in QUERYABLES
        for who in _answerers(q)
    ]
    time.sleep(SETTLE)
    # Every query at once, then every reply: the denied ones wait out their timeout together.
    pending = {
        (q, user): s[user].get(
            f"{ROBOT}/{q}", target=zenoh.QueryTarget.ALL, consolidation=NONE, timeout=1.0
        )
        for q in QUERYABLES
        for user in _users(stack)
        if _answerers(q) != (user,)
    }
    wrong = []
    for (q, user), replies in pending.items():
        who = {r.ok.payload.to_bytes().decode() for r in replies if r.ok is not None}
        answered = bool(who - {user})
        wrong.append(_check(stack, (user, q, "query"), answered, _may(stack, user, "query", q)))
    for queryable in queryables:
        queryable.undeclare()
    assert not _wrong(wrong), _wrong(wrong)


def test_answer(stack: dict) -> None:
    """Each user declares each queryable; two operators ask (each judges the other's
    queryables: a session answers its own queries); only the rightful ones answer."""
    s = stack["sessions"]
    queryables = [
        s[user].declare_queryable(
            f"{ROBOT}/{q}", lambda query, k=q, u=user: query.reply(f"{ROBOT}/{k}", u)
        )
        for q in QUERYABLES
        for user in _users(stack)
    ]
    time.sleep(SETTLE)
    askers = ("probe-operator", "operator")
    pending = {
        (q, asker): s[asker].get(
            f"{ROBOT}/{q}", target=zenoh.QueryTarget.ALL, consolidation=NONE, timeout=1.5
        )
        for q in QUERYABLES
        for asker in askers
    }
    answered: set[tuple[str, str]] = set()
    for (q, asker), replies in pending.items():
        for r in replies:
            if r.ok is not None and r.ok.payload.to_bytes().decode() != asker:
                answered.add((q, r.ok.payload.to_bytes().decode()))
    wrong = [
        _check(stack, (u, q, "answer"), (q, u) in answered, _may(stack, u, "answer", q))
        for q in QUERYABLES
        for u in _users(stack)
    ]
    for queryable in queryables:
        queryable.undeclare()
    assert not _wrong(wrong), _wrong(wrong)


def test_liveliness(stack: dict) -> None:
    """Only a service's own user may say it is alive, and only as itself; everyone may look."""
    s = stack["sessions"]
    tokens = [
        s[user].liveliness().declare_token(f"{ROBOT}/alive/{service}/{user}")
        for service in SERVICE_OF_USER
        for user in _users(stack)
    ]
    time.sleep(SETTLE)

    def seen(by: str) -> set[str]:
        replies = s[by].liveliness().get(f"{ROBOT}/alive/**", timeout=1.0)
        return {str(r.ok.key_expr) for r in replies if r.ok is not None}

    def foreign(by: str) -> set[str]:
        """The tokens `by` sees of other sessions (its own it sees without the router)."""
        return {k for k in seen(by) if not k.endswith(f"/{by}")}

    # Two watchers, each judging the other's tokens.
    assert wait_for(lambda: bool(foreign("probe-monitor")), timeout=5)
    alive = {w: foreign(w) for w in ("probe-monitor", "monitor")}
    wrong = []
    for service in SERVICE_OF_USER:
        for user in _users(stack):
            key = f"alive/{service}/{user}"
            watcher = "monitor" if user == "probe-monitor" else "probe-monitor"
            happened = f"{ROBOT}/{key}" in alive[watcher]
            wrong.append(
                _check(stack, (user, key, "token"), happened, _may(stack, user, "token", key))
            )
    for user in _users(stack):
        expected = _may(stack, user, "watch", "alive/sim/sim")
        wrong.append(_check(stack, (user, "alive/sim/sim", "watch"), bool(foreign(user)), expected))
    for token in tokens:
        token.undeclare()
    assert not _wrong(wrong), _wrong(wrong)


def test_the_matrix_is_whole(stack: dict, capsys: pytest.CaptureFixture[str]) -> None:
    """Runs last in this file: every case above was checked; print the count."""
    cases = stack["cases"]
    n_users = len(stack["sessions"])
    per_user = (
        2 * len(TOPICS)  # put, sub
        + 2  # the robot's and the network's wildcard subscriptions
        + 2 * len(ROS_KEYS)  # put, sub outside the robot
        + 2 * len(QUERYABLES)  # query, answer
        + len(SERVICE_OF_USER)  # tokens
        + 1  # watch
    )
    own_stats = len(SERVICE_OF_USER)  # a service's user asking its own stats: left out
    assert len(cases) == n_users * per_user - own_stats, (len(cases), n_users * per_user)
    assert set(stack["roles"].values()) == set(ROLES)
    allowed = sum(stack["expected"].values())
    with capsys.disabled():
        print(
            f"\naccess matrix: {n_users} users, {len(cases)} (user, key, operation) cases "
            f"checked, {allowed} allowed and {len(cases) - allowed} denied, as generated; "
            "plus 3 refused logins"
        )


def test_router_log_has_no_error(stack: dict) -> None:
    text = Path(stack["router"].log).read_text()
    assert "error" not in text.lower(), text
