"""Shared fixtures: a real Zenoh router on loopback, on a free port.

These routers take no credentials, and a client that sends some is refused,
so the test process uses no secrets by default ($TELESOCIAL_SECRETS=none): a
`.secrets` made in the checkout by a `telesocial up` must not log the test's
own nodes in. Tests of process supervision run `telesocial up --no-auth`; the
tests of the stack's access control name their secrets directory.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from telesocial.secrets import NONE, SECRETS_ENV

os.environ[SECRETS_ENV] = NONE

from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port, open_router


@pytest.fixture
def router() -> Iterator[str]:
    """An in-process Zenoh router on 127.0.0.1; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_router(endpoint)
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def zargs(router: str) -> ZenohArgs:
    """Flags for a client of the test router, under a robot prefix of its own."""
    return ZenohArgs(mode="client", connect=[router], robot="testbot")
