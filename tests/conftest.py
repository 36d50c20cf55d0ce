"""Shared fixtures: a real Zenoh router on loopback, on a free port."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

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
