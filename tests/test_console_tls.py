"""The console over HTTPS, as it serves when exposed: a certificate of the stack's CA,
logins checked, the session cookie marked Secure. `--tls` on loopback takes the same
path as an address off loopback (which a test here cannot bind to)."""

from __future__ import annotations

import json
import os
import socket
import ssl
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.access_probe import REPO, RouterProcess
from tests.helpers import free_port, terminate, wait_for

ROBOT = "tlsbot"


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    secrets = tmp_path_factory.mktemp("console-tls") / "secrets"
    router = RouterProcess(secrets, ROBOT)
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    log = (secrets.parent / "console.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.console", "--listen", f"127.0.0.1:{port}", "--tls"]
        + ["--secrets", str(secrets), "--connect", router.endpoint, "--robot", ROBOT],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:

        def serving() -> bool:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                return True
            except OSError:
                return False

        assert wait_for(serving, timeout=30), (secrets.parent / "console.log").read_text()
        yield f"https://127.0.0.1:{port}", secrets
    finally:
        terminate(proc)
        log.close()
        router.stop()


def trusting(secrets: Path) -> ssl.SSLContext:
    return ssl.create_default_context(cafile=str(secrets / "tls" / "ca.pem"))


def test_the_page_is_served_over_https_under_the_stack_s_ca(console: tuple[str, Path]) -> None:
    url, secrets = console
    with urllib.request.urlopen(f"{url}/login", context=trusting(secrets), timeout=10) as reply:
        assert reply.status == 200 and b"<" in reply.read()
    # A client that does not trust the stack's CA refuses the certificate.
    with pytest.raises(urllib.error.URLError, match="CERTIFICATE_VERIFY_FAILED"):
        urllib.request.urlopen(f"{url}/login", context=ssl.create_default_context(), timeout=10)
    # Plain HTTP gets nothing from a TLS listener.
    with pytest.raises((urllib.error.URLError, ConnectionError, OSError)):
        urllib.request.urlopen(url.replace("https", "http") + "/login", timeout=5).read()


def test_a_login_sets_a_secure_cookie_and_a_wrong_one_is_refused(console: tuple[str, Path]) -> None:
    from telesocial.secrets import Secrets

    url, secrets = console
    password = Secrets(secrets).password_of("operator")

    def login(user: str, pw: str | None) -> tuple[int, dict, str]:
        request = urllib.request.Request(
            f"{url}/login",
            data=json.dumps({"user": user, "password": pw}).encode(),
            headers={"content-type": "application/json"},
            method="POST",
        )
        try:
            with urllib.request.urlopen(request, context=trusting(secrets), timeout=10) as r:
                return r.status, json.loads(r.read()), r.headers.get("set-cookie", "")
        except urllib.error.HTTPError as exc:
            return exc.code, json.loads(exc.read()), ""

    started = time.monotonic()
    status, body, _ = login("operator", "wrong")
    assert status == 401 and "error" in body
    assert time.monotonic() - started >= 0.3  # guessing is slow
    status, body, cookie = login("operator", password)
    assert status == 200 and body["role"] == "operator", body
    assert "secure" in cookie.lower() and "httponly" in cookie.lower(), cookie
