"""Shared fixtures: a real Zenoh router on loopback, on a free port."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
import zenoh

from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port


@pytest.fixture
def router() -> Iterator[str]:
    """An in-process Zenoh router on 127.0.0.1; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def zargs(router: str) -> ZenohArgs:
    """Flags for a client of the test router, under a robot prefix of its own."""
    return ZenohArgs(mode="client", connect=[router], robot="testbot")
