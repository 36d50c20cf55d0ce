"""`telesocial policy list | use NAME[@ARTIFACT] | shadow NAME[@ARTIFACT] | shadow --stop |
promote | status`: policy/control queries from the command line (CONTROL.md)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from telesocial.client import add_client_args, control_query

OPS = ("list", "use", "shadow", "promote", "status")


def add_policy_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("op", choices=OPS)
    parser.add_argument("spec", nargs="?", default=None, help="NAME[@ARTIFACT] (use, shadow)")
    parser.add_argument("--stop", action="store_true", help="shadow: stop the shadow policy")
    parser.add_argument(
        "--no-wait", action="store_true", help="use/shadow: reply at once, do not wait the swap"
    )
    add_client_args(parser)
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for a reply")


def request_of(ns: argparse.Namespace) -> dict[str, Any]:
    """The policy/control request of a command line; ValueError for a bad one."""
    if ns.op in ("use", "shadow"):
        if ns.op == "shadow" and ns.stop:
            if ns.spec is not None:
                raise ValueError("shadow --stop takes no NAME")
            return {"op": "shadow", "policy": None}
        if ns.spec is None:
            raise ValueError(f"{ns.op} needs NAME[@ARTIFACT]")
        return {"op": ns.op, "policy": ns.spec, "wait": not ns.no_wait}
    if ns.spec is not None or ns.stop:
        raise ValueError(f"{ns.op} takes no NAME nor --stop")
    return {"op": ns.op}


def policy_main(ns: argparse.Namespace) -> int:
    """Send the query, print the reply; 1 if nobody answered or the service refused."""
    try:
        request = request_of(ns)
    except ValueError as exc:
        print(f"telesocial policy: {exc}", file=sys.stderr)
        return 2
    return control_query(ns, "policy", "policy/control", request, "no policy service")
