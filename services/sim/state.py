"""The simulated world's state: what is really there, in the world (room) frame.

This is the contract between the world step, the scenario scripts, the sensor
models, the expert pilot and the lockstep runner. It knows nothing of Zenoh;
`to_truth` turns it into the `sim/truth` wire message.

Frames: the world frame has its origin in a room corner, x along the room's
width, y along its depth, angles counter-clockwise from +x. The robot frame is
x forward, y left (docs/DESIGN.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from schemas.messages import Header, PersonTruth, Pose, SimTruth

Role = Literal["target", "member", "bystander", "confederate", "walker"]
Task = Literal["group", "follow", "approach"]
TASKS: tuple[Task, ...] = ("group", "follow", "approach")
Formation = Literal["circle", "vis-a-vis", "L", "side-by-side", "line"]


@dataclass
class RobotState:
    x: float
    y: float
    theta: float
    v: float = 0.0
    omega: float = 0.0
    radius: float = 0.3


@dataclass
class Person:
    """One simulated person. `goal` is where the scenario wants them to stand
    or walk to; `facing` (if set) is the heading they turn to when they stand
    (towards their group's o-space centre)."""

    id: int
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    theta: float = 0.0
    radius: float = 0.25
    role: Role = "member"
    group: int | None = None
    goal: tuple[float, float] | None = None
    facing: float | None = None
    #: Preferred walking speed, m/s.
    speed: float = 1.0
    #: Velocity of a moving goal (a slot in a walking formation), world frame, m/s;
    #: None for a fixed goal. The walking model feeds it forward so the person keeps up.
    goal_velocity: tuple[float, float] | None = None


@dataclass
class Group:
    """An F-formation: its o-space centre and radius, and who is in it."""

    id: int
    cx: float
    cy: float
    radius: float
    formation: Formation
    members: list[int] = field(default_factory=list)


@dataclass
class WorldState:
    t: float
    robot: RobotState
    people: list[Person]
    groups: list[Group] = field(default_factory=list)
    #: Static clutter (furniture legs) as (x, y) points: seen by the laser, not people.
    clutter: list[tuple[float, float]] = field(default_factory=list)
    width: float = 10.0
    depth: float = 10.0
    target_id: int | None = None
    task: Task = "group"
    episode: int = 0
    collision: bool = False
    #: Robot-person collisions so far this episode (steps with a disc overlap).
    collisions: int = 0
    #: The robot's pose (x, y, theta) at the episode's start: approach goes there and back.
    start: tuple[float, float, float] | None = None
    #: Which variant of the task's scenario is on: the approach configuration
    #: ("1-interacting", "2-side-by-side", "3-apart"), or the current formation of the
    #: group (circle, vis-a-vis, L, side-by-side) or the following pair (side-by-side, line).
    variant: str = ""

    def person(self, person_id: int) -> Person | None:
        return next((p for p in self.people if p.id == person_id), None)

    def group_of(self, person_id: int) -> Group | None:
        return next((g for g in self.groups if person_id in g.members), None)


def to_robot_frame(robot: RobotState, x: float, y: float) -> tuple[float, float]:
    """A world point in the robot frame (x forward, y left)."""
    dx, dy = x - robot.x, y - robot.y
    c, s = math.cos(robot.theta), math.sin(robot.theta)
    return c * dx + s * dy, -s * dx + c * dy


def rotate_to_robot(robot: RobotState, vx: float, vy: float) -> tuple[float, float]:
    """A world vector (a velocity) expressed in the robot frame."""
    c, s = math.cos(robot.theta), math.sin(robot.theta)
    return c * vx + s * vy, -s * vx + c * vy


def wrap_angle(angle: float) -> float:
    """An angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def to_truth(
    state: WorldState,
    header: Header,
    *,
    goal: tuple[float, float, float] | None = None,
    wizard_action: str = "",
) -> SimTruth:
    """The `sim/truth` message of a state (world frame)."""
    return SimTruth(
        header=header,
        task=state.task,
        episode=state.episode,
        robot=Pose(x=state.robot.x, y=state.robot.y, theta=wrap_angle(state.robot.theta)),
        robot_v=state.robot.v,
        robot_omega=state.robot.omega,
        people=[
            PersonTruth(
                id=p.id,
                x=p.x,
                y=p.y,
                theta=wrap_angle(p.theta),
                vx=p.vx,
                vy=p.vy,
                group=p.group,
                role=p.role,
            )
            for p in state.people
        ],
        target_id=state.target_id,
        goal=None if goal is None else Pose(x=goal[0], y=goal[1], theta=wrap_angle(goal[2])),
        wizard_action=wizard_action,
        collision=state.collision,
        width=state.width,
        depth=state.depth,
        clutter=[Pose(x=x, y=y) for x, y in state.clutter],
    )
