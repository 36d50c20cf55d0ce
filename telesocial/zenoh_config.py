"""The standard Zenoh flags of every service and CLI command, and the config they make.

`--mode`, `--connect`, `--listen`, `--config FILE.json5` as in zenoh-python's
examples, plus `--robot` (the key prefix) and the credentials: `--user`,
`--password` (or $TELESOCIAL_USER / $TELESOCIAL_PASSWORD), `--secrets DIR`
(where a password is looked up by user name, and the TLS CA), `--tls-ca`.
Defaults come from the environment so that one compose.yaml serves `docker
compose` (connect to the router container) and `telesocial up` (connect to
the embedded router on loopback).

Who a node is to the router: the user given; else, where a secrets directory
is, the node's own service name if it is a user there (a service), or
`operator` (a CLI tool run by the person at the robot).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from schemas.topics import default_robot, validate_robot
from telesocial.clock import CLOCK_ENV, CLOCK_MODES, ClockMode, default_clock_mode
from telesocial.secrets import Secrets, SecretsError, default_dir

CONNECT_ENV = "TELESOCIAL_CONNECT"
MODE_ENV = "TELESOCIAL_MODE"
USER_ENV = "TELESOCIAL_USER"
PASSWORD_ENV = "TELESOCIAL_PASSWORD"
TLS_CA_ENV = "TELESOCIAL_TLS_CA"
#: Who a CLI tool is when no user is given and a secrets directory is there.
DEFAULT_CLI_USER = "operator"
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
    #: Credentials (telesocial/secrets.py); None: from the secrets directory, if any.
    user: str | None = field(default_factory=lambda: os.environ.get(USER_ENV) or None)
    password: str | None = field(default_factory=lambda: os.environ.get(PASSWORD_ENV) or None)
    secrets: Path = field(default_factory=default_dir)
    #: The CA that signs the router's certificate, for tls/ endpoints (default: the
    #: secrets directory's tls/ca.pem).
    tls_ca: Path | None = field(
        default_factory=lambda: Path(os.environ[TLS_CA_ENV]) if os.environ.get(TLS_CA_ENV) else None
    )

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

    def credentials(self, service: str | None = None) -> tuple[str, str] | None:
        """(user, password) this node authenticates with, or None for none.

        The user: `user`; else, where the secrets directory is, `service` (a
        service is its own user; None if the directory has no such user) or, for
        a CLI tool (`service` None), DEFAULT_CLI_USER. A user without a password
        takes it from the directory; SecretsError if it is not there.
        """
        store = Secrets(self.secrets)
        user = self.user
        if user is None:
            if not store.exists():
                return None
            user = service or DEFAULT_CLI_USER
            if service is not None and service not in store.users():
                return None
        if self.password is not None:
            return user, self.password
        password = store.password_of(user) if store.exists() else None
        if password is None:
            raise SecretsError(
                f"no password for user {user!r}: give --password or ${PASSWORD_ENV}, or "
                f"--secrets DIR with that user (looked in {store.users_file})"
            )
        return user, password

    def ca_file(self) -> Path | None:
        if self.tls_ca is not None:
            return self.tls_ca
        ca = Secrets(self.secrets).ca_file
        return ca if ca.is_file() else None

    def zenoh_config(self, service: str | None = None) -> zenoh.Config:
        """A zenoh.Config: the file (if any) first, then the flags on top of it, then
        the credentials of `service` (None: a CLI tool; see `credentials`)."""
        config = zenoh.Config.from_file(str(self.config)) if self.config else zenoh.Config()
        # A router checks credentials (router_config.py); it sends none of its own.
        creds = None if self.mode == "router" else self.credentials(service)
        if creds is not None:
            user, password = creds
            config.insert_json5(
                "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
            )
        ca = self.ca_file()
        if ca is not None and any(e.startswith("tls/") for e in [*self.connect, *self.listen]):
            config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
        config.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        # Zenoh's advanced publisher (the state topics' cache) needs timestamped samples.
        config.insert_json5("timestamping/enabled", json.dumps(True))
        return config


def _listening(endpoint: str, timeout: float = 0.5) -> bool:
    """Whether a TCP connection to a tcp/ or tls/ endpoint's address opens."""
    proto, _, addr = re.split(r"[#?]", endpoint, maxsplit=1)[0].partition("/")
    host, sep, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not sep or not port.isdigit():
        return False
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def refusal(connect: list[str], user: str | None) -> str | None:
    """Why a router that is there refused a session (None if none listens).

    Zenoh says only "unable to connect" whether nobody listens or the router
    turned us away; a plain TCP connect tells the two apart.
    """
    there = [e for e in connect if _listening(e)]
    if not there:
        return None
    where = ", ".join(there)
    plain = [e for e in there if e.startswith("tcp/")]
    hint = f" or it speaks TLS (use tls/ instead of tcp/ in {', '.join(plain)})" if plain else ""
    if user is None:
        return (
            f"the router at {where} refused the session: it needs a user and password "
            f"(--user and --password, ${USER_ENV}/${PASSWORD_ENV}, or --secrets DIR){hint}"
        )
    return (
        f"the router at {where} refused user {user!r}: wrong password or unknown user "
        f"(`telesocial users list` where the router runs){hint}"
    )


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
    auth = parser.add_argument_group("credentials")
    auth.add_argument(
        "--user",
        default=None,
        help=f"user name to authenticate with (default ${USER_ENV}; else this service's own "
        f"user, or {DEFAULT_CLI_USER}, from the secrets directory)",
    )
    auth.add_argument(
        "--password",
        default=None,
        help=f"its password (default ${PASSWORD_ENV}, else the secrets directory's; "
        "a flag is visible to other users in `ps`)",
    )
    auth.add_argument(
        "--secrets",
        type=Path,
        default=None,
        metavar="DIR",
        help="the stack's secrets directory (default $TELESOCIAL_SECRETS or ./.secrets)",
    )
    auth.add_argument(
        "--tls-ca",
        type=Path,
        default=None,
        metavar="CA.pem",
        help=f"CA of the router's TLS certificate (default ${TLS_CA_ENV} or DIR/tls/ca.pem)",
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
    for name in ("user", "password", "secrets", "tls_ca"):
        if getattr(ns, name, None) is not None:
            kwargs[name] = getattr(ns, name)
    if ns.connect:
        kwargs["connect"] = list(ns.connect)
    elif ns.config:
        kwargs["connect"] = []  # the file's endpoints stand unless a flag overrides them
    return ZenohArgs(**kwargs)  # type: ignore[arg-type]
