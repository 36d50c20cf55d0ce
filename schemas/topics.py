"""The topic table: every key under the robot prefix, its type and its QoS.

Keys here are relative; `key(robot, name)` puts them under a robot prefix so
several robots can share one Zenoh network.

Two kinds of topic. A *stream* (sensors, tracks, commands) is only worth its
newest messages while they are fresh. A *state* (the pilot's target, the
active policy, the e-stop state, the clock) holds until it is published
again, so a subscriber that starts, restarts or reconnects after the publish
must still get it: the Node publishes state topics through a Zenoh advanced
publisher that caches the last sample and announces itself, and subscribes
to them with an advanced subscriber that asks every publisher's cache, also
of publishers that appear later (a router restart included).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal

from schemas.messages import (
    Clock,
    Detections,
    EStop,
    Feedback,
    Message,
    Odometry,
    PolicyInput,
    PolicyStatus,
    SafetyStatus,
    SimTruth,
    TargetSelection,
    Tracks,
    TrialEvent,
    Twist,
)

DEFAULT_ROBOT = "robot"
ROBOT_ENV = "TELESOCIAL_ROBOT"

Priority = Literal["real_time", "interactive_high", "data", "background"]
Kind = Literal["stream", "state"]


@dataclass(frozen=True)
class Qos:
    """Zenoh QoS of a topic. Commands are real-time and express (no batching)."""

    priority: Priority = "data"
    express: bool = False
    # Commands block rather than drop when the network is congested: a lost
    # stop is worse than a late one. Bulk data drops instead.
    block_when_congested: bool = False


COMMAND = Qos(priority="real_time", express=True, block_when_congested=True)
CONTROL = Qos(priority="interactive_high", express=True)
SENSOR = Qos(priority="data")
STATUS = Qos(priority="background")
#: The QoS classes by the name docs/DESIGN.md's topic table gives them.
QOS_CLASSES: dict[str, Qos] = {
    "command": COMMAND,
    "control": CONTROL,
    "sensor": SENSOR,
    "status": STATUS,
}


@dataclass(frozen=True)
class Topic:
    name: str
    type: type[Message]
    qos: Qos
    rate: str
    doc: str
    #: "state": the last message holds until the next, and late joiners get it.
    kind: Kind = "stream"
    #: The roles that may put it (telesocial/access.py); the router denies all others.
    put_by: tuple[str, ...] = ()
    #: The services that subscribe it; the reading roles (recorder, operator,
    #: visitor, monitor) read every topic besides.
    read_by: tuple[str, ...] = ()

    @property
    def is_state(self) -> bool:
        return self.kind == "state"


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(
            "sensors/laser",
            Detections,
            SENSOR,
            "10 Hz",
            "laser people detections",
            put_by=("sim", "ros2", "replay"),
            read_by=("perception", "safety"),
        ),
        Topic(
            "sensors/rgbd",
            Detections,
            SENSOR,
            "10 Hz",
            "RGB-D people detections",
            put_by=("sim", "replay"),
            read_by=("perception",),
        ),
        Topic(
            "base/odom",
            Odometry,
            SENSOR,
            "10-50 Hz",
            "odometry of the base",
            put_by=("sim", "ros2", "replay"),
            read_by=("perception",),
        ),
        Topic(
            "pilot/cmd_vel",
            Twist,
            COMMAND,
            "10 Hz when piloting",
            "pilot teleop; the labels",
            put_by=("sim", "operator"),
            read_by=("safety",),
        ),
        Topic(
            "pilot/target",
            TargetSelection,
            CONTROL,
            "on change, refreshed each tick",
            "primary target choice, refreshed with where the person is now",
            kind="state",
            put_by=("sim", "operator"),
            read_by=("perception",),
        ),
        Topic(
            "perception/tracks",
            Tracks,
            SENSOR,
            "per sensor frame",
            "tracked people",
            put_by=("perception",),
            read_by=("policy", "safety"),
        ),
        Topic(
            "policy/cmd_vel",
            Twist,
            COMMAND,
            "per tracks msg",
            "active policy's command",
            put_by=("policy",),
            read_by=("safety",),
        ),
        Topic(
            "policy/shadow/cmd_vel",
            Twist,
            SENSOR,
            "per tracks msg",
            "shadow policy",
            put_by=("policy",),
            read_by=(),
        ),
        Topic(
            "policy/status",
            PolicyStatus,
            STATUS,
            "1 Hz + on change",
            "the active policy",
            kind="state",
            put_by=("policy",),
        ),
        Topic(
            "policy/input",
            PolicyInput,
            SENSOR,
            "5 Hz when painting",
            "the active policy's painted input image (DBSoC, CONV)",
            put_by=("policy",),
            read_by=(),
        ),
        Topic(
            "safety/estop",
            EStop,
            COMMAND,
            "on event",
            "engage the e-stop latch",
            put_by=("operator",),
            read_by=("safety",),
        ),
        Topic(
            "base/cmd_vel",
            Twist,
            COMMAND,
            "20 Hz + on each fresh command, never silent",
            "what the base executes",
            put_by=("safety",),
            read_by=("sim", "ros2"),
        ),
        Topic(
            "safety/status",
            SafetyStatus,
            STATUS,
            "5 Hz + on change",
            "limiter and e-stop state",
            kind="state",
            put_by=("safety",),
        ),
        Topic(
            "trial/event",
            TrialEvent,
            CONTROL,
            "on event",
            "trial annotations",
            put_by=("sim", "policy", "operator", "perception"),
            read_by=(),
        ),
        Topic(
            "trial/feedback",
            Feedback,
            CONTROL,
            "on press/release",
            "visitor's button",
            put_by=("sim", "operator", "visitor"),
            read_by=(),
        ),
        Topic(
            "sim/truth",
            SimTruth,
            SENSOR,
            "10 Hz",
            "simulation ground truth",
            put_by=("sim", "replay"),
            read_by=(),
        ),
        Topic(
            "clock",
            Clock,
            SENSOR,
            "each sim tick",
            "sim time for every service",
            kind="state",
            put_by=("sim", "replay"),
            read_by=("sim", "perception", "policy", "safety", "recorder", "ros2"),
        ),
    )
}

#: Queryables (JSON request in, JSON reply out), relative to the robot prefix, and
#: the one service that answers each; only the operator role may ask them.
ANSWERED_BY: dict[str, str] = {
    "policy/control": "policy",
    "recorder/control": "recorder",
    "safety/control": "safety",
    "sim/control": "sim",
    # `telesocial replay` (telesocial/replay.py): its own role (telesocial/access.py).
    "replay/control": "replay",
}
QUERYABLES = tuple(ANSWERED_BY)
#: The topics that steer the robot: its velocity commands, the e-stop and the pilot's
#: target. `telesocial replay` never plays them unless told to (`--commands`).
COMMAND_TOPICS = (
    "pilot/cmd_vel",
    "pilot/target",
    "policy/cmd_vel",
    "safety/estop",
    "base/cmd_vel",
)
ALIVE = "alive"
#: Every node answers its counters here (runtime-internal, not a published topic).
NODE_STATS = "node/{service}/stats"


def state_topics() -> tuple[str, ...]:
    """The names of the state topics, in table order."""
    return tuple(name for name, t in TOPICS.items() if t.is_state)


def default_robot() -> str:
    return os.environ.get(ROBOT_ENV, DEFAULT_ROBOT)


def validate_robot(robot: str) -> str:
    """`robot`, if it is a prefix of its own: one key chunk, and none that rmw_zenoh uses
    (a ROS 2 domain's keys start with its id, `0/...`, and its graph's with `@ros2_lv`:
    a robot named `0` would share keys with ROS domain 0, and the router's rules with it)."""
    if not robot or any(c in robot for c in "/*$?#") or robot != robot.strip():
        raise ValueError(f"robot prefix {robot!r} must be one non-empty key chunk, no / * $ ? #")
    if robot.isdigit() or robot.startswith("@"):
        raise ValueError(
            f"robot prefix {robot!r} collides with ROS 2 keys (a domain id, or an `@` chunk): "
            "pick a name with a letter, such as robot1"
        )
    return robot


def key(robot: str, name: str) -> str:
    """The full Zenoh key of a relative topic or queryable name."""
    return f"{robot}/{name}"


def relative(robot: str, full_key: str) -> str | None:
    """The topic name of a full key under `robot`, or None if it is elsewhere."""
    prefix = f"{robot}/"
    return full_key[len(prefix) :] if full_key.startswith(prefix) else None


def topic(name: str) -> Topic:
    """The table entry of a relative key; KeyError lists the known keys."""
    try:
        return TOPICS[name]
    except KeyError:
        raise KeyError(f"unknown topic {name!r}; known: {', '.join(TOPICS)}") from None
