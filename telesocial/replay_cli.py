"""`telesocial replay FILE.mcap`: a recording's messages back on their keys, at their pace.

    telesocial replay rec.mcap --topics 'sensors/*' base/odom --speed 2

It logs in as the user `replay` (role `replay`: `telesocial up` makes it), which
may put what a recording of the robot's world holds: sensors, odometry, the
clock and the truth. It never plays a command (the topics that steer the
robot: `pilot/cmd_vel`, `pilot/target`, the e-stop, the policy's and the
base's commands) unless told, with `--commands`, and then only as a user whose
role may put them (`--user sim`, the robot side, onto a prefix where no robot
runs). Without `--topics` it plays every recorded topic its user may put and
says which it leaves; a topic asked for by `--topics` that the user may not put
is refused before anything is sent, naming it (the router would drop it
without a word).

It refuses to play onto a robot prefix where a sim or a limiter is alive:
recorded sensors would mix with the live ones, and the live robot would act
on both. `--onto-live` plays anyway, says so on every progress line, and
never plays a command. Pause, resume, seek and speed: the `replay/control`
queryable (telesocial/replay.py `Player.control`); progress once a second on
stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from schemas.codec import encode
from schemas.messages import Message
from schemas.topics import COMMAND_TOPICS
from telesocial.client import add_client_args, not_allowed
from telesocial.instances import describe, live_instances
from telesocial.node import Node
from telesocial.replay import Player, ReplayError, Selection, select
from telesocial.secrets import Secrets
from telesocial.zenoh_config import zenoh_args

#: Who `telesocial replay` is when no --user is given (its own role: telesocial/access.py).
REPLAY_USER = "replay"
CONTROL = "replay/control"
#: The services whose presence makes a robot live: the robot side and its limiter.
LIVE_SERVICES = ("sim", "safety")


def add_replay_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="the MCAP recording")
    parser.add_argument(
        "--topics", nargs="+", default=None, help="relative names or patterns ('sensors/*'); all"
    )
    parser.add_argument("--exclude", nargs="+", default=[], help="patterns not to replay")
    parser.add_argument("--speed", type=float, default=1.0, help="times the recorded pace (1)")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until ^C")
    parser.add_argument("--start", type=float, default=0.0, help="s from the first message")
    parser.add_argument("--end", type=float, default=None, help="s from the first message")
    parser.add_argument(
        "--from-robot", default=None, help="the recorded robot to play (a file of several)"
    )
    parser.add_argument(
        "--match-timeout",
        type=float,
        default=2.0,
        help="s to wait for subscribers to match each topic before playing (2)",
    )
    parser.add_argument(
        "--commands",
        action="store_true",
        help="also play the recorded commands (teleop, target, e-stop): needs a user whose"
        " role may put them, and a robot prefix with no live sim or limiter",
    )
    parser.add_argument(
        "--onto-live",
        action="store_true",
        help="play onto a robot whose sim or limiter is alive (never its commands)",
    )
    parser.add_argument("--json", action="store_true", help="the final status as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_client_args(parser)
    # None: not given, so the recording's own robot prefix (see replay_main).
    parser.set_defaults(robot=None)


def _login(ns: argparse.Namespace) -> None:
    """Log in as `replay` unless told otherwise, where the secrets directory has it."""
    if ns.user is not None:
        return
    store = Secrets(zenoh_args(ns).secrets)
    if store.exists() and REPLAY_USER in store.users():
        ns.user = REPLAY_USER


def _progress(player: Player, final: bool = False) -> str:
    s = player.status()
    share = 100.0 * s["position"] / s["duration"] if s["duration"] else 100.0
    late = s["lateness_p99"]
    state = "paused" if s["paused"] else ("done" if final else "playing")
    return (
        f"replay {state} {s['position']:7.2f}/{s['duration']:.2f} s ({share:3.0f}%)"
        f" {s['sent']} sent, {s['skipped']} skipped, {s['speed']:g}x"
        + ("" if late is None else f", late p99 {late * 1e3:.2f} ms")
    )


def _say(line: str) -> None:
    print(f"telesocial replay: {line}", file=sys.stderr)


def _allowed_selection(ns: argparse.Namespace, selection: Selection) -> Selection | None:
    """The selection less what this user may not put: dropped with a reason when the
    topics were not named (`--topics`), refused (None, said why) when they were."""
    denied = {t: d for t in selection.topics if (d := not_allowed(ns, "put", t))}
    if not denied:
        return selection
    if ns.topics is not None:
        for line in denied.values():
            _say(line)
        _say("leave them out (--exclude), or log in as a user whose role may put them (--user)")
        return None
    kept = tuple(t for t in selection.topics if t not in denied)
    if not kept:
        for line in denied.values():
            _say(line)
        return None
    why = {t: "this user may not put it" for t in denied}
    return replace(selection, topics=kept, skipped={**selection.skipped, **why})


def _live(node: Node, robot: str) -> dict[str, list[str]]:
    """The robot side and limiter instances alive under `robot` (empty: not live)."""
    found = live_instances(node.session, robot, timeout=1.0)
    return {name: ids for name, ids in found.items() if name in LIVE_SERVICES}


def replay_main(ns: argparse.Namespace) -> int:
    if ns.commands and ns.onto_live:
        _say("--commands and --onto-live: a replay onto a live robot never plays commands")
        return 2
    try:
        selection = select(ns.file, ns.topics, ns.exclude, ns.from_robot, commands=ns.commands)
    except (ReplayError, OSError) as exc:
        _say(str(exc))
        return 1
    if ns.robot is None:
        ns.robot = selection.robot or "robot"
    _login(ns)
    allowed = _allowed_selection(ns, selection)
    if allowed is None:
        return 1
    selection = allowed
    args = zenoh_args(ns)
    node = Node(f"replay-{ns.robot}", args, announce=False, open_timeout=ns.open_timeout)
    with node:
        live = _live(node, ns.robot)
        if live and not ns.onto_live:
            _say(
                f"robot {ns.robot!r} is live ({describe(live)}): its sensors would mix with "
                "the recorded ones. Replay onto another --robot (perception and a policy of "
                "their own: `telesocial up --robot NAME --only perception,policy`), or pass "
                "--onto-live to play anyway (never its commands)"
            )
            return 1
        onto_live = f"ONTO LIVE ROBOT {ns.robot!r} ({describe(live)}) " if live else ""
        if live:
            _say(f"playing {onto_live}as told (--onto-live): recorded sensors mix with live ones")

        def publish(topic: str, message: Message) -> None:
            node.publisher(topic).put_encoded(encode(message))

        try:
            player = Player(
                ns.file,
                selection,
                publish,
                speed=ns.speed,
                loop=ns.loop,
                start=ns.start,
                end=ns.end,
            )
        except ReplayError as exc:
            _say(str(exc))
            return 1
        if not ns.quiet:
            for name, why in selection.skipped.items():
                print(f"replay: not playing {name} ({why})", file=sys.stderr)
            if ns.commands:
                played = [t for t in selection.topics if t in COMMAND_TOPICS]
                print(
                    f"replay: PLAYING RECORDED COMMANDS: {', '.join(played) or 'none recorded'}",
                    file=sys.stderr,
                )
            print(
                f"replay: {', '.join(selection.topics)} of robot {selection.robot!r} as "
                f"{ns.robot!r}, {player.duration:.2f} s at {ns.speed:g}x",
                file=sys.stderr,
            )
        # Publishers first, and a moment for the subscribers already there to match them:
        # a put made before a subscriber's declaration reached this session is not sent
        # to it (a replay that lost its first frame would not give the same tracks).
        publishers = [node.publisher(topic) for topic in selection.topics]
        deadline = time.monotonic() + ns.match_timeout
        while time.monotonic() < deadline and not all(p.matched() is not False for p in publishers):
            time.sleep(0.01)
        unmatched = [
            t for t, p in zip(selection.topics, publishers, strict=True) if not p.matched()
        ]
        if unmatched and not ns.quiet:
            print(f"replay: no subscriber yet on {', '.join(unmatched)}", file=sys.stderr)
        node.queryable(CONTROL, player.control)
        if not ns.quiet:
            tty = sys.stderr.isatty()
            node.every(
                1.0,
                lambda: print(
                    onto_live + _progress(player), end="\r" if tty else "\n", file=sys.stderr
                ),
                name="progress",
            )
        # The player runs on its own thread; this one waits for it or for ^C / SIGTERM.
        done: dict[str, Any] = {}
        thread = threading.Thread(
            target=lambda: done.update(player.run()), name="replay", daemon=True
        )
        thread.start()
        while thread.is_alive() and not node.stopping:
            thread.join(0.1)
        player.stop()
        thread.join(2.0)
        final = done or player.status()
    if ns.json:
        print(json.dumps(final, indent=2))
    elif not ns.quiet:
        print(_progress(player, final=True), file=sys.stderr)
    if final.get("skipped"):
        where = ", ".join(f"{t} {n}" for t, n in sorted(final["skipped_by_topic"].items()))
        print(f"replay: skipped {final['skipped']} undecodable records ({where})", file=sys.stderr)
    return 0
