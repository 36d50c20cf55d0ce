"""A Zenoh client verifies the router it connects to over TLS: the stack's CA and the
router's name, or no session at all.

The launcher's router listens on `tls/127.0.0.1:PORT` with a certificate signed by
its secrets' CA. A client that trusts that CA and dials a name in the certificate
gets a session (and its password is checked after that); one that trusts another
CA, or dials a router whose certificate names other hosts, is refused before any
credential is sent.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from telesocial.secrets import Secrets
from tests.access_probe import REPO, interrupt
from tests.helpers import free_port

ROBOT = "tlsclientbot"
pytestmark = pytest.mark.timeout(120)


class TlsRouter:
    """`telesocial up --only ''` on a TLS loopback listener, with the certificate that
    `names` (host names and addresses) are made for, unless the directory has one."""

    def __init__(self, directory: Path, names: list[str] | None = None) -> None:
        self.secrets = Secrets(directory)
        self.secrets.ensure()
        if names is not None:
            self.secrets.ensure_tls(names)
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        self.log = directory.parent / f"{directory.name}-router.log"
        self._log = self.log.open("w")
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "telesocial.cli", "up", "--only", "", "--robot", ROBOT]
            + ["--secrets", str(directory), "--router-listen", self.endpoint],
            cwd=REPO,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + 30
        while "zenoh router listening" not in self.log.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the router did not start: {self.log.read_text()}")
            time.sleep(0.1)

    def stop(self) -> None:
        interrupt(self.proc, timeout=10)
        self._log.close()


def open_client(endpoint: str, ca: Path, user: str, password: str | None) -> zenoh.Session:
    """A raw client session over TLS trusting `ca`; ZError if it cannot be opened."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/timeout_ms", "3000")
    config.insert_json5("connect/exit_on_failure", "true")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(config)


@pytest.fixture(scope="module")
def routers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, TlsRouter]]:
    base = tmp_path_factory.mktemp("tls-client")
    made: dict[str, TlsRouter] = {}
    try:
        made["right"] = TlsRouter(base / "right", ["localhost", "127.0.0.1"])
        # A certificate for another host only: dialling 127.0.0.1 must fail its name check.
        made["wrong_name"] = TlsRouter(base / "wrong-name", ["robot.lab"])
        yield made
    finally:
        for router in made.values():
            router.stop()


def test_the_stack_s_ca_and_the_router_s_name_open_a_session(
    routers: dict[str, TlsRouter],
) -> None:
    router = routers["right"]
    password = router.secrets.password_of("monitor")
    with open_client(router.endpoint, router.secrets.ca_file, "monitor", password) as s:
        assert str(s.info.zid())
        assert list(s.info.routers_zid()), "no router behind the session"


def test_a_router_certificate_from_another_ca_is_refused(
    routers: dict[str, TlsRouter], tmp_path: Path
) -> None:
    router = routers["right"]
    other = Secrets(tmp_path / "other")
    other.ensure_tls(["localhost", "127.0.0.1"])  # a CA of its own, for the same names
    password = router.secrets.password_of("monitor")
    with pytest.raises(zenoh.ZError):
        open_client(router.endpoint, other.ca_file, "monitor", password).close()


def test_a_router_certificate_for_another_name_is_refused(
    routers: dict[str, TlsRouter],
) -> None:
    router = routers["wrong_name"]
    password = router.secrets.password_of("monitor")
    with pytest.raises(zenoh.ZError):
        open_client(router.endpoint, router.secrets.ca_file, "monitor", password).close()


def test_the_right_certificate_still_checks_the_password(routers: dict[str, TlsRouter]) -> None:
    router = routers["right"]
    with pytest.raises(zenoh.ZError):
        open_client(router.endpoint, router.secrets.ca_file, "monitor", "not-it").close()
