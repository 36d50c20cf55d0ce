"""`python -m services.console`: the web console, a browser's way into the stack.

    python -m services.console [--listen HOST:PORT] [--tls | --no-tls-needed]
                               [--tls-cert FILE --tls-key FILE] [the Zenoh flags]

Listens on 127.0.0.1:8080 by default (`$TELESOCIAL_CONSOLE_LISTEN`). `--listen
0.0.0.0:8080` (or any address off loopback) exposes it to the lab network, and
then it serves HTTPS only, with a certificate signed by the stack's CA
(`.secrets/tls/console.pem`, made on first use, or your own with `--tls-cert`
and `--tls-key`): browsers that trust `.secrets/tls/ca.pem` trust it. Since
`--listen` is the web address here, the Zenoh listen endpoint is
`--zenoh-listen`.

Login, always where the stack has secrets: a person logs in with a user of the
stack (`telesocial users add ana --role visitor`) and gets that user's role;
the operator's own password is in `.secrets/users.json` on the robot. Loopback
is not exempt: any process or person with a shell on the robot can reach
127.0.0.1, and the console can move the robot, so a login ties it to someone
who may read the secrets. A session ends at logout, when its user's password
is rotated, the user removed or its role changed, and after 12 h: its open
page is closed within a second; failed logins are throttled (auth.py).
Without secrets (`telesocial up --no-auth`), the router is open to everyone on
the machine anyway: the console then needs no login on loopback, and refuses
to listen anywhere else (auth.py).

The console's own Zenoh user is `console` (role operator, made with the
stack's users): it acts for the people logged in, after checking each
person's own role (actions.py), and logs in as a tool, not a service (no
liveliness token, no stats queryable: those the operator role may not declare).

Why Starlette on uvicorn: the console is one page, a login and one
WebSocket, and Starlette is that and no more (routing, static files, cookies,
WebSockets) over the ASGI server everyone runs; FastAPI would add request
models and OpenAPI for an API of five JSON verbs that actions.py checks by
hand, and aiohttp its own server and client where only a server is needed.
uvicorn with `websockets` keeps the event loop in one thread; the Zenoh side
stays on the Node's worker threads, the two meeting only in each browser's
Outbox.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from services.console.actions import Actions
from services.console.app import Console, make_app
from services.console.auth import Logins, UsersFile
from services.console.bridge import Bridge
from telesocial.logs import setup_logging
from telesocial.node import Node
from telesocial.router_config import is_loopback_host
from telesocial.secrets import Secrets, SecretsError, host_names
from telesocial.zenoh_config import add_zenoh_args, zenoh_args

log = logging.getLogger("services.console")

LISTEN_ENV = "TELESOCIAL_CONSOLE_LISTEN"
DEFAULT_LISTEN = "127.0.0.1:8080"
CONSOLE_USER = "console"


def parse_listen(text: str) -> tuple[str, int]:
    """HOST:PORT (IPv6 in brackets) as (host, port); ValueError says what is wrong."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--listen {text!r}: give HOST:PORT, like 127.0.0.1:8080")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m services.console",
        description=(__doc__ or "").splitlines()[0],
        conflict_handler="resolve",  # --listen is the web address here (see the docstring)
    )
    add_zenoh_args(parser)
    parser.add_argument(
        "--listen",
        default=os.environ.get(LISTEN_ENV, DEFAULT_LISTEN),
        metavar="HOST:PORT",
        help=f"the web address (default ${LISTEN_ENV} or {DEFAULT_LISTEN}); off loopback: TLS",
    )
    parser.add_argument(
        "--zenoh-listen", action="append", metavar="ENDPOINT", help="a Zenoh listen endpoint"
    )
    parser.add_argument("--tls", action="store_true", help="HTTPS on loopback too")
    parser.add_argument("--tls-cert", type=Path, help="your own certificate (PEM)")
    parser.add_argument("--tls-key", type=Path, help="its key (PEM)")
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING, ERROR")
    return parser


def tls_files(ns: argparse.Namespace, store: Secrets, host: str) -> tuple[Path, Path]:
    if ns.tls_cert or ns.tls_key:
        if not (ns.tls_cert and ns.tls_key):
            raise SecretsError("--tls-cert and --tls-key go together")
        return ns.tls_cert, ns.tls_key
    if store.none:
        raise SecretsError("HTTPS needs a secrets directory for its certificate, or --tls-cert")
    return store.ensure_server_cert(CONSOLE_USER, host_names([host]))


def main(argv: list[str] | None = None) -> int:
    import uvicorn

    class _Server(uvicorn.Server):
        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:
            yield  # the Node's handlers stand (see below)

    parser = build_parser()
    ns = parser.parse_args(argv)
    setup_logging(ns.log_level)
    try:
        host, port = parse_listen(ns.listen)
        ns.listen = ns.zenoh_listen
        args = zenoh_args(ns)
    except ValueError as exc:
        parser.error(str(exc))
    store = Secrets(args.secrets)
    exposed = not is_loopback_host(host)
    if not store.exists():
        if exposed:
            log.error(
                "console: refusing to listen on %s without logins: it needs the stack's "
                "secrets (--secrets DIR; `telesocial users init`)",
                f"{host}:{port}",
            )
            return 2
        logins = Logins(None)
    else:
        logins = Logins(UsersFile(store))  # re-read when users.json changes
        try:
            users = store.users()  # refused in one line if others may read it (ssh's rule)
        except SecretsError as exc:
            log.error("console: %s", exc)
            return 2
        if args.user is None and CONSOLE_USER in users:
            args.user = CONSOLE_USER  # its own user, not the person at the robot's
    tls = exposed or ns.tls
    ssl: dict[str, str] = {}
    if tls:
        try:
            cert, key = tls_files(ns, store, host)
        except SecretsError as exc:
            log.error("console: %s", exc)
            return 2
        ssl = {"ssl_certfile": str(cert), "ssl_keyfile": str(key)}

    # The Node takes SIGINT/SIGTERM, as in every service (a clean stop, exit 0), and
    # stops the web server; uvicorn's own handlers would re-raise the signal at exit.
    # A service like the others: alive in `top`, its counters on node/console/stats.
    node = Node("console", args)
    try:
        node.open()
    except ConnectionError as exc:
        log.error("console: %s", exc)
        return 1
    try:
        bridge = Bridge(node)
        bridge.start()
        console = Console(bridge, Actions(bridge), logins, tls)
        config = uvicorn.Config(
            make_app(console),
            host=host,
            port=port,
            log_level="warning",
            lifespan="on",  # the sweep that closes the sockets of ended sessions
            ws="websockets-sansio",
            ws_max_size=64 * 1024,
            **ssl,  # type: ignore[arg-type]
        )
        server = _Server(config)

        def stop_with_node() -> None:
            node.run()  # until the launcher goes (the lifeline) or the node stops
            server.should_exit = True

        threading.Thread(target=stop_with_node, name="console-stop", daemon=True).start()
        scheme = "https" if tls else "http"
        shown = f"[{host}]" if ":" in host else host
        log.info(
            "console on %s://%s:%d/ (%s)",
            scheme,
            shown,
            port,
            "log in with a user of the stack" if not logins.open else "no login: no secrets",
        )
        server.run()
        return 0 if server.started else 1
    finally:
        node.close()


if __name__ == "__main__":
    sys.exit(main())
