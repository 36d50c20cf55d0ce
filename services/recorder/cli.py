"""`telesocial record start [NAME] | stop | split | status` and `telesocial recover IN OUT`."""

from __future__ import annotations

import argparse
import json
import sys

from telesocial.client import add_client_args, control_query

OPS = ("start", "stop", "split", "status")


def add_record_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("op", choices=OPS)
    parser.add_argument("name", nargs="?", default=None, help="recording name (start only)")
    add_client_args(parser)
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a reply")


def add_recover_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="the damaged recording")
    parser.add_argument("output", help="the rebuilt file (new)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def record_main(ns: argparse.Namespace) -> int:
    """Ask recorder/control; print the reply; 1 if no recorder answered or it refused."""
    if ns.name is not None and ns.op != "start":
        print(f"telesocial record {ns.op}: takes no name", file=sys.stderr)
        return 2
    request = {"op": ns.op, **({"name": ns.name} if ns.name else {})}
    return control_query(ns, "record", "recorder/control", request, "no recorder")


def recover_main(ns: argparse.Namespace) -> int:
    from services.recorder.recover import RecoveryError, recover

    try:
        report = recover(ns.input, ns.output)
    except RecoveryError as exc:
        print(f"telesocial recover: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.as_dict(), indent=2) if ns.json else report.text())
    return 0
