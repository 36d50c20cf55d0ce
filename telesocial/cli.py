"""`telesocial`: the one command a user types. Subcommands stay thin; logic lives in modules."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec

from schemas.codec import decode, json_schema
from schemas.errors import SchemaError
from schemas.messages import MESSAGE_TYPES
from schemas.topics import QUERYABLES, TOPICS, relative
from telesocial.client import add_client_args, client_node, nobody_answered, not_allowed
from telesocial.errors import TelesocialError
from telesocial.logs import setup_logging
from telesocial.monitor import TopModel, render_top
from telesocial.node import RawSample
from telesocial.provenance import command_line

# -- top -----------------------------------------------------------------


def cmd_top(ns: argparse.Namespace) -> int:
    with client_node(ns, "top") as node:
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
            width = shutil.get_terminal_size((80, 24)).columns
            print(json.dumps(snap, indent=2) if ns.json else render_top(snap, tty, width))
            return 0
        tty = sys.stdout.isatty()
        while not node.stopping:
            poll_stats()
            snap = model.snapshot()
            # A frame fits the terminal, so the header never scrolls away.
            size = shutil.get_terminal_size((80, 24))
            height = size.lines - 1 if tty else None
            text = json.dumps(snap) if ns.json else render_top(snap, tty, size.columns, height)
            # Clear and redraw on a terminal; plain successive frames otherwise.
            print(("\x1b[H\x1b[2J" if tty and not ns.json else "") + text, flush=True)
            node.run(ns.interval)
    return 0


# -- echo ----------------------------------------------------------------


def cmd_echo(ns: argparse.Namespace) -> int:
    counts = {"shown": 0, "rejected": 0, "closed": 0}
    with client_node(ns, "echo") as node:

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
            if counts["closed"]:
                return
            try:
                print(body if ns.no_key else f"{name} {body}", flush=True)
            except BrokenPipeError:
                # The reader went away (`| head`): stop quietly, as cat does.
                counts["closed"] = 1
                node.stop()
                return
            counts["shown"] += 1
            if ns.count and counts["shown"] >= ns.count:
                node.stop()

        node.subscribe_raw(node.key(ns.key), show)
        node.run(ns.timeout)
    if counts["closed"]:
        # Point stdout at /dev/null: the interpreter's final flush must not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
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


@dataclass(frozen=True)
class Deferred:
    """A subcommand that lives outside the core, imported only when it runs.

    Most of them pull in torch, OpenCV or the simulator, which cost seconds that
    `telesocial top` must not pay, and the core must not depend on the packages
    that build on it. `telesocial --help` lists them from this table; everything
    after the name, `--help` included, goes to the module's own parser.
    """

    name: str
    help: str
    module: str
    add_args: str
    main: str

    def run(self, ns: argparse.Namespace) -> int:
        target = importlib.import_module(self.module)
        parser = argparse.ArgumentParser(prog=f"telesocial {self.name}", description=self.help)
        getattr(target, self.add_args)(parser)
        inner = parser.parse_args(ns.rest)
        inner.log_level = ns.log_level
        inner.command_line = ns.command_line
        return int(getattr(target, self.main)(inner) or 0)


#: The subcommands of other packages, in the order `--help` lists them after the core's.
DEFERRED: tuple[Deferred, ...] = (
    Deferred(
        "collect",
        "record demonstrations in the simulated world",
        "evaluation.collect",
        "add_collect_args",
        "collect_main",
    ),
    Deferred(
        "eval-tracking",
        "CLEAR-MOT, IDF1 and target accuracy of a recording's tracks",
        "evaluation.tracking_eval",
        "add_eval_tracking_args",
        "eval_tracking_main",
    ),
    Deferred(
        "robustness",
        "the tracker and its baseline over a grid of harder rooms (crowds, noise, misses)",
        "evaluation.robustness",
        "add_robustness_args",
        "robustness_main",
    ),
    Deferred(
        "train",
        "train a policy on MCAP demonstrations into a self-describing artifact",
        "services.policy.train",
        "add_train_args",
        "train_main",
    ),
    Deferred(
        "table1",
        "the DBSoC paper's Table I from the repo's data",
        "evaluation.table1",
        "add_table1_args",
        "table1_main",
    ),
    Deferred(
        "floor",
        "the error floor of a demonstration set: hand noise, the noiseless expert, on tracks",
        "evaluation.error_floor",
        "add_floor_args",
        "floor_main",
    ),
    Deferred(
        "table1-diagnosis",
        "Table I's factors (split, baseline, recipe, data) from trained artifacts and floors",
        "evaluation.table1_diagnosis",
        "add_diagnosis_args",
        "diagnosis_main",
    ),
    Deferred(
        "tune",
        "search a policy's training recipe with optuna, scored on validation episodes only",
        "evaluation.tune",
        "add_tune_args",
        "tune_main",
    ),
    Deferred(
        "tune-controller",
        "choose the hard-coded controller's gains in closed loop, on validation seeds only",
        "evaluation.tune_controller",
        "add_tune_controller_args",
        "tune_controller_main",
    ),
    Deferred(
        "plot-outputs",
        "the DBSoC paper's Fig. 5: predicted vs demonstrated",
        "evaluation.plot_outputs",
        "add_plot_outputs_args",
        "plot_outputs_main",
    ),
    Deferred(
        "record",
        "control the recorder: start [NAME] | stop | split | status",
        "services.recorder.cli",
        "add_record_args",
        "record_main",
    ),
    Deferred(
        "recover",
        "rebuild a truncated MCAP recording",
        "services.recorder.cli",
        "add_recover_args",
        "recover_main",
    ),
    Deferred(
        "policy",  # services/policy/CONTROL.md
        "control the policy service: list | use | shadow | promote | status",
        "services.policy.control_cli",
        "add_policy_args",
        "policy_main",
    ),
    Deferred(
        "trial",
        "closed-loop trial: drivers on the same episodes, social metrics with CIs",
        "evaluation.trial",
        "add_trial_args",
        "trial_main",
    ),
    Deferred(
        "dagger",
        "the correction loop: deploy, let the expert correct, aggregate, retrain",
        "evaluation.dagger",
        "add_dagger_args",
        "dagger_main",
    ),
    Deferred(
        "relevance",
        "the feature-relevance study: collect | analyze (AdaBoost over f1-f6)",
        "evaluation.relevance.cli",
        "add_relevance_args",
        "relevance_main",
    ),
    Deferred(
        "replay",
        "play a recording back on its keys at its pace (pause/seek: replay/control)",
        "telesocial.replay_cli",
        "add_replay_args",
        "replay_main",
    ),
    Deferred(
        "render",
        "draw a recording top-down to MP4 or GIF",
        "evaluation.render",
        "add_render_args",
        "render_main",
    ),
)


def cmd_estop(ns: argparse.Namespace) -> int:
    # Engage (or --reset) the safety latch through safety/control; the reply is proof.
    request = {"op": "reset" if ns.reset else "estop", "reason": ns.reason, "origin": "cli"}
    denied = not_allowed(ns, "query", "safety/control")
    if denied:
        print(f"telesocial estop: {denied}", file=sys.stderr)
        return 1
    with client_node(ns, "estop") as node:
        replies = node.query("safety/control", request, timeout=ns.timeout)
    for reply in replies:
        data = reply.data
        if ns.json:
            print(json.dumps(data, indent=2))
        elif not reply.ok or "error" in data:
            print(f"telesocial estop: refused: {data.get('error', data)}", file=sys.stderr)
        elif data.get("estop_latched"):
            why = data.get("estop_reason") or "no reason given"
            print(
                f"e-stop ENGAGED ({why}; by {data.get('estop_origin') or '?'}): "
                "the base is held at zero"
            )
        else:
            out = data.get("output") or {}
            print(
                f"e-stop released: safety is {data.get('state', '?')}, output "
                f"{out.get('v', 0.0):.2f} m/s, {out.get('omega', 0.0):.2f} rad/s"
            )
    if not any(r.ok for r in replies):
        print(
            f"telesocial estop: {nobody_answered(ns, 'no safety service', 'safety/control')}",
            file=sys.stderr,
        )
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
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
    add_client_args(top)
    top.add_argument("--interval", type=float, default=1.0, help="refresh period, s")
    top.add_argument(
        "--once", type=float, metavar="SECONDS", help="listen this long, print once, exit"
    )
    top.add_argument("--json", action="store_true", help="JSON instead of a table")
    top.set_defaults(func=cmd_top)

    echo = sub.add_parser("echo", help="print decoded messages of a key (wildcards allowed)")
    echo.add_argument("key", help="key under the robot prefix, e.g. policy/cmd_vel or '**'")
    add_client_args(echo)
    echo.add_argument("--count", type=int, default=0, help="exit after N messages")
    echo.add_argument("--timeout", type=float, default=None, help="exit after S seconds")
    echo.add_argument("--no-key", action="store_true", help="print the JSON body only")
    echo.set_defaults(func=cmd_echo)

    estop = sub.add_parser("estop", help="engage the safety e-stop latch (or --reset it)")
    add_client_args(estop)
    estop.add_argument("--reset", action="store_true", help="release the latch")
    estop.add_argument("--reason", default="", help="why, recorded in the safety status")
    estop.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for a reply")
    estop.add_argument("--json", action="store_true", help="the raw JSON reply (for scripts)")
    estop.set_defaults(func=cmd_estop)

    from telesocial.feedback import add_feedback_args, feedback_main

    feedback = sub.add_parser("feedback", help="the visitor's button: hold a key on bad behaviour")
    add_feedback_args(feedback)
    feedback.set_defaults(func=feedback_main)

    from telesocial.users_cli import add_users_args, users_main

    users = sub.add_parser("users", help="users, roles and passwords; the router's config")
    add_users_args(users)
    users.set_defaults(func=users_main)

    schemas = sub.add_parser("schemas", help="export the JSON Schema of every message type")
    schemas.add_argument("--out", default="schemas/json", help="output folder")
    schemas.set_defaults(func=cmd_schemas)

    topics = sub.add_parser("topics", help="print the topic table")
    topics.set_defaults(func=cmd_topics)

    for deferred in DEFERRED:
        command = sub.add_parser(deferred.name, help=deferred.help, add_help=False)
        command.set_defaults(func=deferred.run, deferred=True)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns, rest = parser.parse_known_args(argv)
    # What `collect` and `train` record as the command that made their output.
    ns.command_line = command_line(argv)
    if getattr(ns, "deferred", False):
        ns.rest = rest
    elif rest:
        # The subcommand's usage, not the top level's: that is the one the flag belongs to.
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices[ns.command].error(f"unrecognized arguments: {' '.join(rest)}")
    # Tools a person reads print their own lines; INFO logs would say each thing twice.
    quiet = ("top", "echo", "estop", "feedback", "policy", "record", "recover", "replay")
    setup_logging(ns.log_level or ("WARNING" if ns.command in quiet else None))
    try:
        return int(ns.func(ns) or 0)
    except BrokenPipeError:
        # The reader went away (`| head`): stop quietly, as cat does; stdout is closed,
        # so point it at /dev/null or Python's exit flush complains once more.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ConnectionError, TelesocialError, OSError) as exc:
        # One line a person reads, not a traceback: what failed and on what.
        # `--log-level DEBUG` shows the traceback too.
        logging.getLogger("telesocial").debug("%s failed", ns.command, exc_info=True)
        print(f"telesocial {ns.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
