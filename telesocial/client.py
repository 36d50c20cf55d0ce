"""The command-line client's side of Zenoh: its flags, its node, one control query.

Every `telesocial` subcommand that talks to a running stack (`top`, `echo`,
`estop`, `record`, `policy`) takes the same flags and opens the same kind of
node; the service packages' CLIs import them from here, never from
`telesocial.cli`, so the command table can import them lazily and nothing
imports its caller.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable
from typing import Any

from telesocial.access import may
from telesocial.node import Node
from telesocial.secrets import Secrets, SecretsError
from telesocial.zenoh_config import add_zenoh_args, zenoh_args

_VERBS = {"put": "publish on", "query": "query", "sub": "subscribe to"}


def who_am_i(ns: argparse.Namespace) -> tuple[str, str | None] | None:
    """(user, role) a CLI tool connects as; role None where this machine's secrets do
    not know the user (a remote visitor given only a name and password). None: no user."""
    args = zenoh_args(ns)
    try:
        creds = args.credentials(None)
    except SecretsError:
        return None
    if creds is None:
        return None
    store = Secrets(args.secrets)
    try:
        user = store.users().get(creds[0]) if store.exists() else None
    except SecretsError:
        user = None
    return creds[0], user.role if user is not None else None


def not_allowed(ns: argparse.Namespace, operation: str, name: str) -> str | None:
    """Why the router will drop this tool's `operation` on `name`, where that is known
    here; Zenoh itself says nothing (a denied put vanishes, a denied query gets no reply)."""
    me = who_am_i(ns)
    if me is None or me[1] is None or may(me[1], operation, name):
        return None
    user, role = me
    return (
        f"user {user!r} (role {role}) may not {_VERBS.get(operation, operation)} {name}: the "
        "router would drop it (`telesocial users roles`; --user for another user)"
    )


def nobody_answered(ns: argparse.Namespace, nobody: str, queryable: str) -> str:
    """The line for a query with no reply: no service, or (Zenoh cannot tell) no right."""
    me = who_am_i(ns)
    maybe = "" if me is None else f", or user {me[0]!r} may not query it"
    return f"{nobody} answered on {queryable}{maybe}"


def add_client_args(parser: argparse.ArgumentParser) -> None:
    """The Zenoh flags (router, robot prefix) and how long to wait for the router."""
    add_zenoh_args(parser)
    parser.add_argument(
        "--open-timeout", type=float, default=3.0, help="seconds to wait for the router (3)"
    )


def client_node(ns: argparse.Namespace, tool: str) -> Node:
    """A CLI tool's node: no liveliness token, so it never shows up as a service."""
    try:
        args = zenoh_args(ns)
    except ValueError as exc:
        raise SystemExit(f"telesocial {tool}: {exc}") from None
    return Node(f"{tool}-{os.getpid()}", args, announce=False, open_timeout=ns.open_timeout)


def control_query(
    ns: argparse.Namespace,
    tool: str,
    queryable: str,
    request: dict[str, object],
    nobody: str,
    describe: Callable[[dict[str, Any]], str] | None = None,
) -> int:
    """Send one control request and print every reply: as `describe` words it for a
    person, or as JSON (`--json`, or no `describe`); 1 if nobody answered (`nobody` says
    who was expected) or a reply is an error, else 0."""
    if getattr(ns, "log_level", None) is None:
        logging.getLogger().setLevel(logging.WARNING)
    denied = not_allowed(ns, "query", queryable)
    if denied:
        print(f"telesocial {tool}: {denied}", file=sys.stderr)
        return 1
    with client_node(ns, tool) as node:
        replies = node.query(queryable, request, timeout=ns.timeout)
    if not replies:
        print(f"telesocial {tool}: {nobody_answered(ns, nobody, queryable)}", file=sys.stderr)
        return 1
    code = 0
    for reply in replies:
        failed = not reply.ok or "error" in reply.data
        if describe is None or getattr(ns, "json", False):
            print(json.dumps(reply.data, indent=2))
        elif failed:
            print(
                f"telesocial {tool}: refused: {reply.data.get('error', reply.data)}",
                file=sys.stderr,
            )
        else:
            print(describe(reply.data))
        code = 1 if failed else code
    return code
