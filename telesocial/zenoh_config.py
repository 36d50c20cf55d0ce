"""The standard Zenoh flags of every service and CLI command, and the config they make.

`--mode`, `--connect`, `--listen`, `--config FILE.json5` as in zenoh-python's
examples, plus `--robot` (the key prefix). Defaults come from the environment
so that one compose.yaml serves `docker compose` (connect to the router
container) and `telesocial up` (connect to the embedded router on loopback).
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from schemas.topics import default_robot, validate_robot
from telesocial.clock import CLOCK_ENV, CLOCK_MODES, ClockMode, default_clock_mode

CONNECT_ENV = "TELESOCIAL_CONNECT"
MODE_ENV = "TELESOCIAL_MODE"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")


def _env_list(name: str, default: str) -> list[str]:
    raw = os.environ.get(name, default)
    return [item.strip() for item in raw.split(",") if item.strip()]


@dataclass
class ZenohArgs:
    """What the standard flags say. Lists are Zenoh endpoints like tcp/host:7447."""

    #: Client by default: every process talks through the router, so nothing
    #: but the router listens on a port and no peer-to-peer mesh forms.
    mode: Mode = "client"
    connect: list[str] = field(default_factory=lambda: _env_list(CONNECT_ENV, DEFAULT_ROUTER))
    listen: list[str] = field(default_factory=list)
    config: Path | None = None
    robot: str = field(default_factory=default_robot)
    #: Off by default: a robot lab network is shared, and a stray peer
    #: discovered by multicast could publish commands.
    multicast_scouting: bool = False
    #: The time base of the stamps this node writes (telesocial/clock.py).
    clock: ClockMode = field(default_factory=default_clock_mode)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {', '.join(MODES)}")
        if self.clock not in CLOCK_MODES:
            raise ValueError(f"clock {self.clock!r} is not one of {', '.join(CLOCK_MODES)}")
        validate_robot(self.robot)
        for endpoint in [*self.connect, *self.listen]:
            if "/" not in endpoint:
                raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT")
        if self.config is not None and not Path(self.config).is_file():
            raise ValueError(f"zenoh config file {self.config} does not exist")

    def zenoh_config(self) -> zenoh.Config:
        """A zenoh.Config: the file (if any) first, then the flags on top of it."""
        config = zenoh.Config.from_file(str(self.config)) if self.config else zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        # Zenoh's advanced publisher (the state topics' cache) needs timestamped samples.
        config.insert_json5("timestamping/enabled", json.dumps(True))
        return config


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add the standard flags to an argparse parser."""
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        "--mode", choices=MODES, default=os.environ.get(MODE_ENV, "client"), help="zenoh mode"
    )
    group.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default ${CONNECT_ENV} or {DEFAULT_ROUTER})",
    )
    group.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on, repeatable"
    )
    group.add_argument("--config", type=Path, metavar="FILE.json5", help="zenoh config file")
    group.add_argument(
        "--robot", default=default_robot(), help="key prefix of this robot (default %(default)s)"
    )
    group.add_argument(
        "--multicast-scouting", action="store_true", help="discover peers by UDP multicast"
    )
    group.add_argument(
        "--clock",
        choices=CLOCK_MODES,
        default=None,
        help=f"time base of stamps: sim (the simulator's clock topic), wall, or auto "
        f"(sim once heard); default ${CLOCK_ENV} or auto",
    )


def zenoh_args(ns: argparse.Namespace) -> ZenohArgs:
    """Build ZenohArgs from parsed flags; a bad value raises ValueError naming it."""
    kwargs: dict[str, object] = {
        "mode": ns.mode,
        "listen": list(ns.listen or []),
        "config": ns.config,
        "robot": ns.robot,
        "multicast_scouting": ns.multicast_scouting,
    }
    if getattr(ns, "clock", None):
        kwargs["clock"] = ns.clock
    if ns.connect:
        kwargs["connect"] = list(ns.connect)
    elif ns.config:
        kwargs["connect"] = []  # the file's endpoints stand unless a flag overrides them
    return ZenohArgs(**kwargs)  # type: ignore[arg-type]
