"""`telesocial`: the one command a user types. Subcommands stay thin; logic lives in modules."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import msgspec

from schemas.codec import decode, json_schema
from schemas.errors import SchemaError
from schemas.messages import MESSAGE_TYPES
from schemas.topics import QUERYABLES, TOPICS, relative
from telesocial.logs import setup_logging
from telesocial.monitor import TopModel, render_top
from telesocial.node import Node, RawSample
from telesocial.provenance import command_line
from telesocial.zenoh_config import add_zenoh_args, zenoh_args


def _client_node(ns: argparse.Namespace, tool: str) -> Node:
    """A CLI tool's node: no liveliness token, so it never shows up as a service."""
    try:
        args = zenoh_args(ns)
    except ValueError as exc:
        raise SystemExit(f"telesocial {tool}: {exc}") from None
    return Node(f"{tool}-{os.getpid()}", args, announce=False, open_timeout=ns.open_timeout)


def control_query(
    ns: argparse.Namespace, tool: str, queryable: str, request: dict[str, object], nobody: str
) -> int:
    """Send one control request, print every reply as JSON; 1 if nobody answered (`nobody`
    says who was expected) or a reply is an error, else 0."""
    if getattr(ns, "log_level", None) is None:
        logging.getLogger().setLevel(logging.WARNING)
    with _client_node(ns, tool) as node:
        replies = node.query(queryable, request, timeout=ns.timeout)
    if not replies:
        print(f"telesocial {tool}: {nobody} answered on {queryable}", file=sys.stderr)
        return 1
    code = 0
    for reply in replies:
        print(json.dumps(reply.data, indent=2))
        if not reply.ok or "error" in reply.data:
            code = 1
    return code


def _add_client_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument(
        "--open-timeout", type=float, default=10.0, help="seconds to wait for the router"
    )


# -- top -----------------------------------------------------------------


def cmd_top(ns: argparse.Namespace) -> int:
    with _client_node(ns, "top") as node:
        model = TopModel(node.robot)
        node.subscribe_raw(
            node.key("**"), lambda raw: model.on_sample(raw.key, raw.payload, raw.received)
        )
        node.watch_alive(model.on_alive)

        def poll_stats() -> None:
            for reply in node.query("node/*/stats", timeout=min(0.8, ns.interval)):
                service = reply.data.get("service")
                if reply.ok and isinstance(service, str):
                    model.on_node_stats(service, reply.data)

        if ns.once is not None:
            node.run(ns.once)
            poll_stats()
            snap = model.snapshot()
            tty = sys.stdout.isatty() and not os.environ.get("NO_COLOR")
            print(json.dumps(snap, indent=2) if ns.json else render_top(snap, color=tty))
            return 0
        tty = sys.stdout.isatty()
        while not node.stopping:
            poll_stats()
            snap = model.snapshot()
            text = json.dumps(snap) if ns.json else render_top(snap, color=tty)
            # Clear and redraw on a terminal; plain successive frames otherwise.
            print(("\x1b[H\x1b[2J" if tty and not ns.json else "") + text, flush=True)
            node.run(ns.interval)
    return 0


# -- echo ----------------------------------------------------------------


def cmd_echo(ns: argparse.Namespace) -> int:
    counts = {"shown": 0, "rejected": 0}
    with _client_node(ns, "echo") as node:

        def show(raw: RawSample) -> None:
            name = relative(node.robot, raw.key) or raw.key
            spec = TOPICS.get(name)
            if spec is None:
                body = raw.payload.decode("utf-8", "replace")
            else:
                try:
                    body = msgspec.json.encode(decode(raw.payload, spec.type)).decode()
                except SchemaError as exc:
                    counts["rejected"] += 1
                    print(f"REJECTED {name}: {exc}", file=sys.stderr, flush=True)
                    return
            counts["shown"] += 1
            print(body if ns.no_key else f"{name} {body}", flush=True)
            if ns.count and counts["shown"] >= ns.count:
                node.stop()

        node.subscribe_raw(node.key(ns.key), show)
        node.run(ns.timeout)
    print(f"echo: {counts['shown']} messages, {counts['rejected']} rejected", file=sys.stderr)
    return 0 if counts["shown"] or not ns.count else 1


# -- schemas / topics ----------------------------------------------------


def cmd_schemas(ns: argparse.Namespace) -> int:
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, kind in MESSAGE_TYPES.items():
        (out / f"{name}.json").write_text(json.dumps(json_schema(kind), indent=2) + "\n")
    print(f"wrote {len(MESSAGE_TYPES)} JSON Schemas to {out}")
    return 0


def cmd_topics(_ns: argparse.Namespace) -> int:
    print(f"{'KEY (under <robot>/)':<24} {'TYPE':<28} {'KIND':<7} {'QOS':<18} RATE")
    for t in TOPICS.values():
        qos = t.qos.priority + (" express" if t.qos.express else "")
        print(f"{t.name:<24} {t.type.schema_name:<28} {t.kind:<7} {qos:<18} {t.rate}")
    print("\nqueryables: " + ", ".join(QUERYABLES) + "; node/<service>/stats")
    return 0


# -- parser --------------------------------------------------------------


def _add_deferred(
    sub: argparse._SubParsersAction,  # type: ignore[type-arg]
    name: str,
    help: str,
    module: str,
    add_args: str,
    main: str,
) -> None:
    """A subcommand whose module (and its flags) is imported only when it runs.

    For commands that pull in torch: importing it costs seconds, and `telesocial top`
    must not pay that. Everything after the name, `--help` included, goes to the
    module's own parser.
    """

    def run(ns: argparse.Namespace) -> int:
        import importlib

        target = importlib.import_module(module)
        parser = argparse.ArgumentParser(prog=f"telesocial {name}", description=help)
        getattr(target, add_args)(parser)
        inner = parser.parse_args(ns.rest)
        inner.log_level = ns.log_level
        inner.command_line = ns.command_line
        return int(getattr(target, main)(inner))

    parser = sub.add_parser(name, help=help, add_help=False)
    parser.set_defaults(func=run, deferred=True)


def build_parser() -> argparse.ArgumentParser:
    from evaluation.collect import add_collect_args, collect_main
    from telesocial.launcher import add_up_args, up_main

    parser = argparse.ArgumentParser(
        prog="telesocial", description="Zenoh runtime for a social telepresence robot"
    )
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING, ERROR")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    up = sub.add_parser("up", help="run compose.yaml's services locally with a Zenoh router")
    add_up_args(up)
    up.set_defaults(func=up_main)

    top = sub.add_parser("top", help="live services and topics (rate, age, rejections)")
    _add_client_args(top)
    top.add_argument("--interval", type=float, default=1.0, help="refresh period, s")
    top.add_argument(
        "--once", type=float, metavar="SECONDS", help="listen this long, print once, exit"
    )
    top.add_argument("--json", action="store_true", help="JSON instead of a table")
    top.set_defaults(func=cmd_top)

    echo = sub.add_parser("echo", help="print decoded messages of a key (wildcards allowed)")
    echo.add_argument("key", help="key under the robot prefix, e.g. policy/cmd_vel or '**'")
    _add_client_args(echo)
    echo.add_argument("--count", type=int, default=0, help="exit after N messages")
    echo.add_argument("--timeout", type=float, default=None, help="exit after S seconds")
    echo.add_argument("--no-key", action="store_true", help="print the JSON body only")
    echo.set_defaults(func=cmd_echo)

    schemas = sub.add_parser("schemas", help="export the JSON Schema of every message type")
    schemas.add_argument("--out", default="schemas/json", help="output folder")
    schemas.set_defaults(func=cmd_schemas)

    collect = sub.add_parser("collect", help="record demonstrations in the simulated world")
    add_collect_args(collect)
    collect.set_defaults(func=collect_main)

    from evaluation.plot_outputs import add_plot_outputs_args, plot_outputs_main
    from evaluation.table1 import add_table1_args, table1_main
    from evaluation.tracking_eval import add_eval_tracking_args, eval_tracking_main

    evaltrack = sub.add_parser(
        "eval-tracking", help="CLEAR-MOT, IDF1 and target accuracy of a recording's tracks"
    )
    add_eval_tracking_args(evaltrack)
    evaltrack.set_defaults(func=eval_tracking_main)

    _add_deferred(
        sub,
        "train",
        "train a policy on MCAP demonstrations into a self-describing artifact",
        "services.policy.train",
        "add_train_args",
        "train_main",
    )

    table1 = sub.add_parser("table1", help="the DBSoC paper's Table I from the repo's data")
    add_table1_args(table1)
    table1.set_defaults(func=table1_main)

    plot = sub.add_parser(
        "plot-outputs", help="the DBSoC paper's Fig. 5: predicted vs demonstrated"
    )
    add_plot_outputs_args(plot)
    plot.set_defaults(func=plot_outputs_main)

    topics = sub.add_parser("topics", help="print the topic table")
    topics.set_defaults(func=cmd_topics)

    def cmd_estop(ns: argparse.Namespace) -> int:
        # Engage (or --reset) the safety latch through safety/control; the reply is proof.
        request = {"op": "reset" if ns.reset else "estop", "reason": ns.reason, "origin": "cli"}
        with _client_node(ns, "estop") as node:
            replies = node.query("safety/control", request, timeout=ns.timeout)
        for reply in replies:
            print(json.dumps(reply.data, indent=2))
        if not any(r.ok for r in replies):
            print("telesocial estop: no safety service answered", file=sys.stderr)
            return 1
        return 0

    estop = sub.add_parser("estop", help="engage the safety e-stop latch (or --reset it)")
    _add_client_args(estop)
    estop.add_argument("--reset", action="store_true", help="release the latch")
    estop.add_argument("--reason", default="", help="why, recorded in the safety status")
    estop.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for a reply")
    estop.set_defaults(func=cmd_estop)

    from services.recorder.cli import add_record_parser

    add_record_parser(sub)  # `record start|stop|split|status` and `recover IN OUT`

    from services.policy.control_cli import add_policy_parser

    add_policy_parser(sub)  # `policy list|use|shadow|promote|status` (services/policy/CONTROL.md)

    def cmd_render(ns: argparse.Namespace) -> int:
        # Imported here: OpenCV would slow every other subcommand's start.
        from evaluation.render import render_main

        return render_main(ns)

    render = sub.add_parser("render", help="draw a recording top-down to MP4 or GIF")
    render.add_argument("file", help="the MCAP recording")
    render.add_argument("--out", required=True, help="output video, .mp4 or .gif")
    render.add_argument("--episode", type=int, default=None, help="only this episode")
    render.add_argument("--fps", type=float, default=10.0, help="frames per second")
    render.add_argument("--size", type=int, default=600, help="frame width and height, pixels")
    render.add_argument("--frames", metavar="DIR", default=None, help="also write PNG frames")
    render.add_argument(
        "--room",
        type=float,
        nargs=2,
        default=None,
        metavar=("W", "D"),
        help="room width and depth, m (default: as sim/truth says)",
    )
    render.add_argument(
        "--strict", action="store_true", help="fail on an undecodable record instead of skipping"
    )
    render.set_defaults(func=cmd_render)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns, rest = parser.parse_known_args(argv)
    # What `collect` and `train` record as the command that made their output.
    ns.command_line = command_line(argv)
    if getattr(ns, "deferred", False):
        ns.rest = rest
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    setup_logging(ns.log_level or ("WARNING" if ns.command in ("top", "echo") else None))
    try:
        return int(ns.func(ns) or 0)
    except ConnectionError as exc:
        print(f"telesocial {ns.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
