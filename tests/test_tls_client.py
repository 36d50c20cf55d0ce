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
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from telesocial.secrets import Secrets
from tests.access_probe import RouterProcess

ROBOT = "tlsclientbot"
pytestmark = pytest.mark.timeout(120)


def tls_router(directory: Path, names: list[str]) -> RouterProcess:
    """The launcher's router on a TLS loopback listener, with a certificate made for
    `names` (host names and addresses) beforehand, which `up` then keeps."""
    secrets = Secrets(directory)
    secrets.ensure()
    secrets.ensure_tls(names)
    return RouterProcess(directory, ROBOT, tls=True)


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
def routers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, RouterProcess]]:
    base = tmp_path_factory.mktemp("tls-client")
    made: dict[str, RouterProcess] = {}
    try:
        made["right"] = tls_router(base / "right", ["localhost", "127.0.0.1"])
        # A certificate for another host only: dialling 127.0.0.1 must fail its name check.
        made["wrong_name"] = tls_router(base / "wrong-name", ["robot.lab"])
        yield made
    finally:
        for router in made.values():
            router.stop()


def test_the_stack_s_ca_and_the_router_s_name_open_a_session(
    routers: dict[str, RouterProcess],
) -> None:
    router = routers["right"]
    password = router.secrets.password_of("monitor")
    with open_client(router.endpoint, router.secrets.ca_file, "monitor", password) as s:
        assert str(s.info.zid())
        assert list(s.info.routers_zid()), "no router behind the session"


def test_a_router_certificate_from_another_ca_is_refused(
    routers: dict[str, RouterProcess], tmp_path: Path
) -> None:
    router = routers["right"]
    other = Secrets(tmp_path / "other")
    other.ensure_tls(["localhost", "127.0.0.1"])  # a CA of its own, for the same names
    password = router.secrets.password_of("monitor")
    with pytest.raises(zenoh.ZError):
        open_client(router.endpoint, other.ca_file, "monitor", password).close()


def test_a_router_certificate_for_another_name_is_refused(
    routers: dict[str, RouterProcess],
) -> None:
    router = routers["wrong_name"]
    password = router.secrets.password_of("monitor")
    with pytest.raises(zenoh.ZError):
        open_client(router.endpoint, router.secrets.ca_file, "monitor", password).close()


def test_the_right_certificate_still_checks_the_password(routers: dict[str, RouterProcess]) -> None:
    router = routers["right"]
    with pytest.raises(zenoh.ZError):
        open_client(router.endpoint, router.secrets.ca_file, "monitor", "not-it").close()
