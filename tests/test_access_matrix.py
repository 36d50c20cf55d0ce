"""Access control, every case: each topic and queryable × each role × each operation,
against the router `telesocial up` runs, checked on the receiving side.

Each role logs in as its own user; a second user of the same role ("probe-ROLE")
does the other end, so no delivery inside one session (which Zenoh makes
without the router) can pass for an allowed one. For every case the outcome
must be what the generated rules say (telesocial/access.py `may`): the allowed
ones work and the denied ones have no effect. No credentials and a wrong
password are refused at login.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from schemas.topics import ANSWERED_BY, NODE_STATS, TOPICS
from telesocial.access import ROLES, SERVICE_ROLES, may
from tests.access_probe import RouterProcess, session
from tests.helpers import wait_for

ROBOT = "aclbot"
SETTLE = 1.0  # s for declarations and samples to cross the router
QUERYABLES = [*ANSWERED_BY, *(NODE_STATS.format(service=s) for s in SERVICE_ROLES)]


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
        yield {"router": router, "sessions": sessions, "cases": {}}
    finally:
        for s in sessions.values():
            s.close()
        router.stop()


def _check(stack: dict, operation: str, role: str, key: str, happened: bool) -> str | None:
    stack["cases"][(role, key, operation)] = happened
    expected = may(role, operation, key)
    if happened != expected:
        return f"{role} {operation} {key}: {'happened' if happened else 'had no effect'}"
    return None


def test_no_credentials_and_a_wrong_password_are_refused(stack: dict) -> None:
    endpoint = stack["router"].endpoint
    with pytest.raises(zenoh.ZError):
        session(endpoint, None, None)
    with pytest.raises(zenoh.ZError):
        session(endpoint, "operator", "not-the-password")
    with pytest.raises(zenoh.ZError):
        session(endpoint, "nobody", "x")


def test_put(stack: dict) -> None:
    """Each role puts each topic; a reader elsewhere sees only the allowed ones."""
    s = stack["sessions"]
    got: set[tuple[str, str]] = set()
    sub = s["probe-monitor"].declare_subscriber(
        f"{ROBOT}/**",
        lambda x: got.add(
            (str(x.key_expr).removeprefix(f"{ROBOT}/"), x.payload.to_bytes().decode())
        ),
    )
    time.sleep(SETTLE)
    for name in TOPICS:
        for role in ROLES:
            s[role].put(f"{ROBOT}/{name}", role)
    time.sleep(SETTLE)
    sub.undeclare()
    wrong = [_check(stack, "put", r, n, (n, r) in got) for n in TOPICS for r in ROLES]
    assert not [w for w in wrong if w], [w for w in wrong if w]


def test_subscribe(stack: dict) -> None:
    """Each role subscribes each topic; an allowed publisher puts; only allowed readers get it."""
    s = stack["sessions"]
    got: set[tuple[str, str]] = set()
    subs = []
    for name in TOPICS:
        for role in ROLES:
            subs.append(
                s[role].declare_subscriber(
                    f"{ROBOT}/{name}", lambda _x, n=name, r=role: got.add((n, r))
                )
            )
    time.sleep(SETTLE)
    for name, spec in TOPICS.items():
        s[f"probe-{spec.put_by[0]}"].put(f"{ROBOT}/{name}", b"{}")
    time.sleep(SETTLE)
    for sub in subs:
        sub.undeclare()
    wrong = [_check(stack, "sub", r, n, (n, r) in got) for n in TOPICS for r in ROLES]
    assert not [w for w in wrong if w], [w for w in wrong if w]


def _answerer(name: str) -> str:
    return ANSWERED_BY.get(name) or name.split("/")[1]


def test_query(stack: dict) -> None:
    """Each role asks each queryable of its rightful service; only the allowed get a reply."""
    s = stack["sessions"]
    queryables = [
        s[f"probe-{_answerer(q)}"].declare_queryable(
            f"{ROBOT}/{q}", lambda query, k=q: query.reply(f"{ROBOT}/{k}", b"ok")
        )
        for q in QUERYABLES
    ]
    time.sleep(SETTLE)
    wrong = []
    for q in QUERYABLES:
        for role in ROLES:
            replies = [r for r in s[role].get(f"{ROBOT}/{q}", timeout=0.5) if r.ok is not None]
            wrong.append(_check(stack, "query", role, q, bool(replies)))
    for queryable in queryables:
        queryable.undeclare()
    assert not [w for w in wrong if w], [w for w in wrong if w]


def test_answer(stack: dict) -> None:
    """Each role declares each queryable; the operator asks; only the rightful ones answer."""
    s = stack["sessions"]
    queryables = [
        s[role].declare_queryable(
            f"{ROBOT}/{q}", lambda query, k=q, r=role: query.reply(f"{ROBOT}/{k}", r)
        )
        for q in QUERYABLES
        for role in ROLES
    ]
    time.sleep(SETTLE)
    wrong = []
    for q in QUERYABLES:
        replies = s["probe-operator"].get(f"{ROBOT}/{q}", target=zenoh.QueryTarget.ALL, timeout=1.0)
        who = {r.ok.payload.to_bytes().decode() for r in replies if r.ok is not None}
        wrong += [_check(stack, "answer", role, q, role in who) for role in ROLES]
    for queryable in queryables:
        queryable.undeclare()
    assert not [w for w in wrong if w], [w for w in wrong if w]


def test_liveliness(stack: dict) -> None:
    """Only a service may say it is alive, and only as itself; everyone may look."""
    s = stack["sessions"]
    tokens = [
        s[role].liveliness().declare_token(f"{ROBOT}/alive/{service}/probe-{role}")
        for service in SERVICE_ROLES
        for role in ROLES
    ]
    time.sleep(SETTLE)

    def seen(by: str) -> set[str]:
        replies = s[by].liveliness().get(f"{ROBOT}/alive/**", timeout=1.0)
        return {str(r.ok.key_expr) for r in replies if r.ok is not None}

    assert wait_for(lambda: bool(seen("probe-monitor")), timeout=5)
    alive = seen("probe-monitor")
    wrong = []
    for service in SERVICE_ROLES:
        for role in ROLES:
            key = f"alive/{service}/probe-{role}"
            wrong.append(_check(stack, "token", role, key, f"{ROBOT}/{key}" in alive))
    for role in ROLES:
        wrong.append(_check(stack, "watch", role, "alive/sim/probe-sim", bool(seen(role))))
    for token in tokens:
        token.undeclare()
    assert not [w for w in wrong if w], [w for w in wrong if w]


def test_the_matrix_is_whole(stack: dict, capsys: pytest.CaptureFixture[str]) -> None:
    """Runs last in this file: every case above was checked; print the count."""
    cases = stack["cases"]
    expected = len(ROLES) * (2 * len(TOPICS) + 2 * len(QUERYABLES) + len(SERVICE_ROLES) + 1)
    assert len(cases) == expected, (len(cases), expected)
    allowed = sum(1 for (r, k, op) in cases if may(r, op, k))
    with capsys.disabled():
        print(
            f"\naccess matrix: {len(cases)} (subject, key, operation) cases checked, "
            f"{allowed} allowed and {len(cases) - allowed} denied, as generated; "
            "plus 3 refused logins"
        )


def test_router_log_has_no_error(stack: dict) -> None:
    text = Path(stack["router"].log).read_text()
    assert "error" not in text.lower(), text
