"""`telesocial record start [NAME] | stop | split | status` and `telesocial recover IN OUT`."""

from __future__ import annotations

import argparse
import json
import sys

OPS = ("start", "stop", "split", "status")


def add_record_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from telesocial.cli import _add_client_args

    record = sub.add_parser(
        "record", help="control the recorder: start [NAME] | stop | split | status"
    )
    record.add_argument("op", choices=OPS)
    record.add_argument("name", nargs="?", default=None, help="recording name (start only)")
    _add_client_args(record)
    record.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a reply")
    record.set_defaults(func=cmd_record)
    recover = sub.add_parser("recover", help="rebuild a truncated MCAP recording")
    recover.add_argument("input", help="the damaged recording")
    recover.add_argument("output", help="the rebuilt file (new)")
    recover.add_argument("--json", action="store_true", help="print the report as JSON")
    recover.set_defaults(func=cmd_recover)


def cmd_record(ns: argparse.Namespace) -> int:
    """Ask recorder/control; print the reply; 1 if no recorder answered or it refused."""
    from telesocial.cli import control_query

    if ns.name is not None and ns.op != "start":
        print(f"telesocial record {ns.op}: takes no name", file=sys.stderr)
        return 2
    request = {"op": ns.op, **({"name": ns.name} if ns.name else {})}
    return control_query(ns, "record", "recorder/control", request, "no recorder")


def cmd_recover(ns: argparse.Namespace) -> int:
    from services.recorder.recover import RecoveryError, recover

    try:
        report = recover(ns.input, ns.output)
    except RecoveryError as exc:
        print(f"telesocial recover: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.as_dict(), indent=2) if ns.json else report.text())
    return 0
