"""Console sessions that end, against the real console (`python -m services.console`
on loopback, an authenticated router, a real secrets directory).

A socket from another site's page is closed 4403, one without a session 4401;
logging out, rotating the user's password, removing the user or changing its
role closes the user's open sockets (and only those) within 1 s, and the
cookie is refused after. A body over 4 KiB is 413, a form 415, another
site's POST 403, and failed logins are answered 429 with Retry-After — per
name and per client address (each test logs in from an address of its own
in 127/8, so one test's failures lock nobody else's).
"""

from __future__ import annotations

import http.client
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from services.console.auth import COOKIE
from telesocial.secrets import Secrets
from tests.access_probe import REPO, RouterProcess
from tests.helpers import LOADED, free_port, terminate, wait_for

pytestmark = pytest.mark.timeout(120)
ROBOT = "sessionbot"
#: The issue's figure for a socket to close once its session ended, times LOADED (a
#: busy 2-core machine); the measured times are printed.
CLOSE_WITHIN = 1.0 * LOADED


@dataclass
class Console:
    port: int
    secrets: Secrets
    log: Path

    @property
    def origin(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    folder = tmp_path_factory.mktemp("console-sessions")
    router = RouterProcess(folder / "secrets", ROBOT)
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    log = folder / "console.log"
    out = log.open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.console", "--listen", f"127.0.0.1:{port}"]
        + ["--secrets", str(folder / "secrets"), "--connect", router.endpoint, "--robot", ROBOT],
        cwd=REPO,
        env=env,
        stdout=out,
        stderr=subprocess.STDOUT,
    )
    try:
        assert wait_for(lambda: _serving(port), timeout=30), log.read_text()
        yield Console(port, Secrets(folder / "secrets"), log)
    finally:
        terminate(proc)
        out.close()
        router.stop()


def _serving(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False


@dataclass
class Reply:
    status: int
    headers: http.client.HTTPMessage
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)


def request(
    console: Console,
    method: str,
    path: str,
    body: bytes | None = None,
    headers: dict[str, str] | None = None,
    source: str = "127.0.0.1",
) -> Reply:
    """One HTTP request from `source` (an address of 127/8: the client's address)."""
    conn = http.client.HTTPConnection(
        "127.0.0.1", console.port, timeout=10, source_address=(source, 0)
    )
    try:
        conn.request(method, path, body=body, headers=headers or {})
        reply = conn.getresponse()
        return Reply(reply.status, reply.headers, reply.read())
    finally:
        conn.close()


def post_json(
    console: Console, path: str, data: object, cookie: str | None = None, source: str = "127.0.0.1"
) -> Reply:
    headers = {"Content-Type": "application/json"}
    if cookie is not None:
        headers["Cookie"] = f"{COOKIE}={cookie}"
    return request(console, "POST", path, json.dumps(data).encode(), headers, source)


def log_in(console: Console, user: str, source: str = "127.0.0.1") -> str:
    """The session token of a login as `user` (its password from the secrets)."""
    password = console.secrets.password_of(user)
    reply = post_json(console, "/login", {"user": user, "password": password}, source=source)
    assert reply.status == 200, reply.body
    cookie = reply.headers.get("Set-Cookie", "")
    assert cookie.startswith(f"{COOKIE}="), cookie
    return cookie.split(";")[0].split("=", 1)[1]


def open_socket(console: Console, token: str | None, origin: str | None = None) -> ClientConnection:
    headers = {"Cookie": f"{COOKIE}={token}"} if token is not None else {}
    return connect(
        f"ws://127.0.0.1:{console.port}/ws",
        origin=origin or console.origin,  # type: ignore[arg-type]
        additional_headers=headers,
        proxy=None,
        open_timeout=10,
        close_timeout=5,
    )


def hello(ws: ClientConnection) -> dict[str, Any]:
    """The first message a live session's socket gets: who it is."""
    batch = json.loads(ws.recv(timeout=10))
    first = batch["events"][0] if batch.get("t") == "batch" else batch
    assert first["t"] == "hello", batch
    return first


def closed(ws: ClientConnection, timeout: float) -> tuple[int | None, str | None, float]:
    """Read (and drop) messages until the server closes: its code, reason and when."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        except ConnectionClosed:
            return ws.close_code, ws.close_reason, time.monotonic()
        except TimeoutError:
            break
    raise AssertionError(f"the socket stayed open {timeout} s")


def still_open(ws: ClientConnection, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        except TimeoutError:
            return True
        except ConnectionClosed:
            return False
    return True


def new_user(console: Console, name: str, role: str = "visitor") -> str:
    console.secrets.add(name, role)
    return name


# ---------------------------------------------------------------- the socket's door


def test_a_socket_from_another_sites_page_is_closed_4403(console: Console) -> None:
    token = log_in(console, new_user(console, "oscar"))
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{console.port + 1}"):
        with open_socket(console, token, origin=origin) as ws:
            code, reason, _ = closed(ws, timeout=5)
        assert (code, reason) == (4403, "another site's page"), origin
    with open_socket(console, token) as ws:  # the same cookie from the console's own page
        assert hello(ws)["user"] == "oscar"


def test_a_socket_without_a_session_is_closed_4401(console: Console) -> None:
    for token in (None, "made-up-token"):
        with open_socket(console, token) as ws:
            code, reason, _ = closed(ws, timeout=5)
        assert (code, reason) == (4401, "log in first"), token


# ---------------------------------------------------------------- sessions that end


def test_logout_closes_the_open_sockets_within_1_s_and_the_cookie_is_refused(
    console: Console,
) -> None:
    token = log_in(console, new_user(console, "lou"))
    other = log_in(console, "lou")  # another browser of the same user: not logged out
    with (
        open_socket(console, token) as tab,
        open_socket(console, token) as second_tab,
        open_socket(console, other) as elsewhere,
    ):
        for ws in (tab, second_tab, elsewhere):
            hello(ws)
        sent = time.monotonic()
        reply = post_json(console, "/logout", {}, cookie=token)
        assert reply.status == 200 and f"{COOKIE}=" in reply.headers.get("Set-Cookie", "")
        for ws in (tab, second_tab):
            code, reason, at = closed(ws, timeout=5)
            print(f"\nlogout -> socket closed in {(at - sent) * 1000:.0f} ms")
            assert (code, reason) == (4401, "logged out")
            assert at - sent < CLOSE_WITHIN
        assert still_open(elsewhere, 1.0)
    page = request(console, "GET", "/", headers={"Cookie": f"{COOKIE}={token}"})
    assert page.status == 303 and page.headers["Location"] == "/login"
    with open_socket(console, token) as ws:
        assert closed(ws, timeout=5)[:2] == (4401, "log in first")


def _rotate(console: Console, name: str) -> None:
    console.secrets.rotate(name)


def _remove(console: Console, name: str) -> None:
    console.secrets.remove(name)


def _change_role(console: Console, name: str) -> None:
    console.secrets.remove(name)
    console.secrets.add(name, "monitor")


@pytest.mark.parametrize(
    ("change", "reason"),
    [(_rotate, "password changed"), (_remove, "user removed"), (_change_role, "role changed")],
    ids=["rotate", "remove", "role"],
)
def test_a_changed_user_s_socket_closes_within_1_s_and_no_one_else_s(
    console: Console, change: Any, reason: str
) -> None:
    name = new_user(console, f"pat-{reason.split()[0]}")
    token = log_in(console, name)
    bystander = log_in(console, "operator")
    with open_socket(console, token) as ws, open_socket(console, bystander) as other:
        assert hello(ws)["role"] == "visitor" and hello(other)["role"] == "operator"
        changed = time.monotonic()
        change(console, name)
        code, why, at = closed(ws, timeout=5)
        print(f"\n{reason} -> socket closed in {(at - changed) * 1000:.0f} ms")
        assert (code, why) == (4401, reason)
        assert at - changed < CLOSE_WITHIN
        assert still_open(other, 1.0)
    page = request(console, "GET", "/", headers={"Cookie": f"{COOKIE}={token}"})
    assert page.status == 303  # the old cookie is refused
    with open_socket(console, token) as again:
        assert closed(again, timeout=5)[:2] == (4401, "log in first")


# ---------------------------------------------------------------- what a POST may be


def test_a_body_over_4_kib_is_413_with_or_without_a_length(console: Console) -> None:
    big = {"user": "operator", "password": "x" * 5000}
    assert post_json(console, "/login", big).status == 413
    conn = http.client.HTTPConnection("127.0.0.1", console.port, timeout=10)
    try:  # chunked: no Content-Length to refuse it by, so it is counted as it comes
        chunks = iter([b'{"user": "operator", "password": "', b"y" * 3000, b"z" * 3000, b'"}'])
        conn.request(
            "POST",
            "/login",
            body=chunks,
            headers={"Content-Type": "application/json"},
            encode_chunked=True,
        )
        reply = conn.getresponse()
        assert reply.status == 413 and "4096" in json.loads(reply.read())["error"]
    finally:
        conn.close()


def test_a_form_or_another_sites_post_is_refused(console: Console) -> None:
    password = console.secrets.password_of("operator")
    form = f"user=operator&password={password}".encode()
    for kind in ("application/x-www-form-urlencoded", "multipart/form-data; b=x", "text/plain"):
        for path in ("/login", "/logout"):
            reply = request(console, "POST", path, form, {"Content-Type": kind})
            assert reply.status == 415 and "application/json" in reply.json()["error"], kind
    assert request(console, "POST", "/login", form).status == 415  # no type at all
    body = json.dumps({"user": "operator", "password": password}).encode()
    json_type = {"Content-Type": "application/json; charset=utf-8"}
    cross = request(console, "POST", "/login", body, {**json_type, "Origin": "http://evil.example"})
    assert cross.status == 403 and "Set-Cookie" not in cross.headers
    own = request(console, "POST", "/login", body, {**json_type, "Origin": console.origin})
    assert own.status == 200
    assert request(console, "POST", "/login", b"{not json", json_type).status == 400
    assert request(console, "GET", "/logout").status == 405  # a link cannot log anyone out


def _login_status(console: Console, user: str, password: str | None, source: str) -> Reply:
    return post_json(console, "/login", {"user": user, "password": password}, source=source)


def test_repeated_failures_of_a_name_are_429_with_retry_after(console: Console) -> None:
    name = new_user(console, "tess")
    right = console.secrets.password_of(name)
    statuses = [_login_status(console, name, "wrong", f"127.0.1.{i}").status for i in range(3)]
    assert statuses == [401, 401, 401]
    locked = _login_status(console, name, right, "127.0.1.9")  # right, and another address
    assert locked.status == 429, locked.body
    assert locked.headers["Retry-After"] == "1" and "try again" in locked.json()["error"]
    time.sleep(float(locked.headers["Retry-After"]) + 0.1)
    assert _login_status(console, name, right, "127.0.1.9").status == 200
    assert _login_status(console, name, "wrong", "127.0.1.10").status == 401  # forgiven


def test_repeated_failures_from_an_address_are_429_for_every_name(console: Console) -> None:
    source = "127.0.2.1"
    for name in ("ghost-1", "ghost-2", "ghost-3"):
        assert _login_status(console, name, "guess", source).status == 401
    locked = _login_status(console, "operator", console.secrets.password_of("operator"), source)
    assert locked.status == 429 and int(locked.headers["Retry-After"]) >= 1
    log_in(console, "operator", source="127.0.2.2")  # a neighbour is not locked out
