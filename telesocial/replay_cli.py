"""`telesocial replay FILE.mcap`: a recording's messages back on their keys, at their pace.

    telesocial replay rec.mcap --topics 'sensors/*' base/odom pilot/target --speed 2

It logs in as the user `replay` (role `sim`, the robot side: `telesocial up`
makes it), since what one replays is what the robot side sends: sensors,
odometry, the pilot. `--user` picks another; a topic that user's role may not
put is refused before anything is sent, naming it (the router would drop it
without a word). Pause, resume, seek and speed: the `replay/control` queryable
(telesocial/replay.py `Player.control`); progress once a second on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from schemas.codec import encode
from schemas.messages import Message
from telesocial.client import add_client_args, not_allowed
from telesocial.node import Node
from telesocial.replay import Player, ReplayError, select
from telesocial.secrets import Secrets
from telesocial.zenoh_config import zenoh_args

#: Who `telesocial replay` is when no --user is given (telesocial/access.py TOOL_USERS).
REPLAY_USER = "replay"
CONTROL = "replay/control"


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


def replay_main(ns: argparse.Namespace) -> int:
    try:
        selection = select(ns.file, ns.topics, ns.exclude, ns.from_robot)
    except (ReplayError, OSError) as exc:
        print(f"telesocial replay: {exc}", file=sys.stderr)
        return 1
    if ns.robot is None:
        ns.robot = selection.robot or "robot"
    _login(ns)
    denied = [d for d in (not_allowed(ns, "put", t) for t in selection.topics) if d]
    if denied:
        for line in denied:
            print(f"telesocial replay: {line}", file=sys.stderr)
        print(
            "telesocial replay: leave them out (--exclude) or log in as a user of the robot's"
            " role (the `replay` user, role sim)",
            file=sys.stderr,
        )
        return 1
    args = zenoh_args(ns)
    node = Node(f"replay-{ns.robot}", args, announce=False, open_timeout=ns.open_timeout)
    with node:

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
            print(f"telesocial replay: {exc}", file=sys.stderr)
            return 1
        if not ns.quiet:
            for name, why in selection.skipped.items():
                print(f"replay: not playing {name} ({why})", file=sys.stderr)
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
                lambda: print(_progress(player), end="\r" if tty else "\n", file=sys.stderr),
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
