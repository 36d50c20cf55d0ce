"""From "I want to stand there" to (v, ω): what the pilot sees, waypoints, arrival, overshoot.

A behaviour says what it wants as an `Intent` (a goal pose and the discs to keep
out of, or a direct command); the `Navigator` plans a detour, passes its waypoints,
brings the pose controller in for the last leg, and now and then brakes late and
overshoots, as a person on a joystick does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.sim.expert.config import PilotConfig
from services.sim.expert.control import (
    Obstacle,
    Pose,
    PoseController,
    drive_towards,
    social_speed_cap,
)
from services.sim.expert.geometry import Bounds, Circle, path_length, plan_path
from services.sim.expert.heading import Keepout, clear_heading
from services.sim.state import Person, WorldState

#: Furniture legs are thin: they brake the robot as discs this big.
CLUTTER_RADIUS = 0.05
#: A path at a keep-out's hard clearance passes this much outside the brake's margin,
#: so that the brake lets through at speed what the planner chose (heading.py).
PASS_SLACK = 0.01
#: How far ahead the navigator checks its heading against the furniture legs' hard
#: clearance: about a second at the pilot's pace.
ESCAPE_HORIZON = 0.5
#: The path is planned again this often, and at once when the goal moves this far.
REPLAN_PERIOD = 1.0
GOAL_MOVED = 0.1
#: A goal that jumps this far is a new goal: a new approach, perhaps a new overshoot.
NEW_GOAL = 0.3
#: A goal that moves this far is a nudged goal: the arrival at it must be made again.
GOAL_CREPT = 0.03


@dataclass
class View:
    """What the pilot takes in at a glance this step (world frame)."""

    pose: Pose
    people: list[Person]
    #: Positions of the people standing still: the ones spots and paths respect.
    standing_xy: list[tuple[float, float]]
    standing_ids: list[int]
    obstacles: list[Obstacle]
    clutter_xy: list[tuple[float, float]]
    #: Furniture legs as keep-outs: the planner's clearance (the robot's body and a
    #: margin), and the least the brake lets the robot pass at (body to body, the
    #: brake's margin and PASS_SLACK).
    furniture: list[Keepout]
    bounds: Bounds
    room: tuple[float, float]

    @classmethod
    def of(cls, state: WorldState, cfg: PilotConfig, lookahead: float = 0.0) -> View:
        """The pilot's view, the robot's own pose led by `lookahead` seconds of its
        current motion (a practised pilot steers where the robot is about to be)."""
        robot = state.robot
        theta = robot.theta + robot.omega * lookahead
        mid = robot.theta + robot.omega * lookahead / 2
        x = robot.x + robot.v * lookahead * math.cos(mid)
        y = robot.y + robot.v * lookahead * math.sin(mid)
        standing = [p for p in state.people if math.hypot(p.vx, p.vy) < cfg.walking_speed]
        margin = cfg.collision_margin
        obstacles = [(p.x, p.y, p.radius, p.vx, p.vy, margin) for p in state.people]
        margin = cfg.furniture_margin
        obstacles += [(lx, ly, CLUTTER_RADIUS, 0.0, 0.0, margin) for lx, ly in state.clutter]
        m = cfg.wall_margin
        hard = robot.radius + CLUTTER_RADIUS + cfg.furniture_margin + PASS_SLACK
        soft = max(cfg.clutter_clearance, hard)
        return cls(
            pose=(x, y, theta),
            people=state.people,
            standing_xy=[(p.x, p.y) for p in standing],
            standing_ids=[p.id for p in standing],
            obstacles=obstacles,
            clutter_xy=state.clutter,
            furniture=[Keepout(cx, cy, soft, hard) for cx, cy in state.clutter],
            bounds=(m, m, state.width - m, state.depth - m),
            room=(state.width, state.depth),
        )

    @property
    def clutter_circles(self) -> list[Circle]:
        """Furniture legs as discs for the path planner: at the planner's clearance."""
        return [(k.x, k.y, k.soft) for k in self.furniture]

    @property
    def clutter(self) -> np.ndarray:
        """Furniture legs as an (M, 2) array, for the vectorised scans."""
        return np.array(self.clutter_xy, dtype=float).reshape(-1, 2)

    @property
    def standing(self) -> np.ndarray:
        """`standing_xy` as an (N, 2) array, for the vectorised scans."""
        return np.array(self.standing_xy, dtype=float).reshape(-1, 2)

    def nearest(self, exclude: frozenset[int] = frozenset()) -> float:
        """Distance to the nearest person (centre to centre), leaving out `exclude`."""
        x, y, _ = self.pose
        return min(
            (math.hypot(p.x - x, p.y - y) for p in self.people if p.id not in exclude),
            default=math.inf,
        )


@dataclass
class Intent:
    """What a behaviour (or the wizard) wants this step."""

    #: The pose to steer to, world frame; also what the pilot reports as its goal.
    goal: Pose | None
    #: Discs the path must go round.
    circles: list[Circle] = field(default_factory=list)
    #: Points to pass on the way, in order, instead of a planned detour.
    via: list[tuple[float, float]] | None = None
    #: Speed limit; None: the social one (slow near people).
    v_cap: float | None = None
    #: A command to give as it is (following, turning away), bypassing the navigator.
    command: tuple[float, float] | None = None
    #: Whether a late brake (overshoot) may happen on this goal.
    may_overshoot: bool = True


class Navigator:
    """Keeps a path to the current goal and drives it; owns the pose controller."""

    def __init__(self, cfg: PilotConfig) -> None:
        self.cfg = cfg
        self.controller = PoseController(cfg)
        self.rng = np.random.default_rng(0)
        self.reset(self.rng)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.controller.reset()
        self.goal: Pose | None = None
        self.path: list[tuple[float, float]] = []
        self._planned_at = -math.inf
        self._overshoot: tuple[float, float] | None = None  # the shifted goal point
        self._overshoot_due = False

    def forget_goal(self) -> None:
        """Start afresh on whatever goal comes next (after a wizard action, say)."""
        self.goal = None
        self.controller.reset()
        self._overshoot = None
        self._overshoot_due = False

    @property
    def arrived(self) -> bool:
        """At the goal and turned to its heading (not at an overshoot point)."""
        return self.controller.arrived and self.controller.aligned and self._overshoot is None

    def steer(self, intent: Intent, view: View, t: float) -> tuple[float, float]:
        """(v, ω) towards the intent's goal; (0, 0) with none."""
        goal = intent.goal
        if goal is None:
            self.forget_goal()
            return 0.0, 0.0
        self._track_goal(goal, intent, view, t)
        v_cap = (
            intent.v_cap if intent.v_cap is not None else social_speed_cap(view.nearest(), self.cfg)
        )
        pose = view.pose
        self._pass_waypoints(pose)
        if len(self.path) > 1:
            self.controller.reset()
            remaining = path_length(pose[:2], self.path)
            waypoint = clear_of_furniture(pose, self.path[0], view)
            return drive_towards(pose, waypoint, remaining, v_cap, self.cfg)
        return self._final_leg(pose, goal, v_cap, view)

    def _track_goal(self, goal: Pose, intent: Intent, view: View, t: float) -> None:
        moved = (
            math.inf
            if self.goal is None
            else math.hypot(goal[0] - self.goal[0], goal[1] - self.goal[1])
        )
        if moved > NEW_GOAL:
            self.controller.reset()
            self._overshoot = None
            far = math.hypot(goal[0] - view.pose[0], goal[1] - view.pose[1]) > 0.5
            self._overshoot_due = (
                intent.may_overshoot and far and self.rng.random() < self.cfg.overshoot_prob
            )
        elif moved > GOAL_CREPT:
            # A nudged goal: drive onto it afresh (an arrival at the old one does not count)
            # and drop a late brake aimed past the old one.
            self.controller.arrived = False
            self._overshoot = None
        if intent.via is not None:
            # A route given point by point is taken once, as given: not re-planned.
            if moved > GOAL_MOVED:
                self.path = [*intent.via, (goal[0], goal[1])]
        elif moved > GOAL_MOVED or t - self._planned_at >= REPLAN_PERIOD:
            self.path = plan_path(view.pose[:2], (goal[0], goal[1]), intent.circles, view.bounds)
            self._planned_at = t
        self.goal = goal

    def _pass_waypoints(self, pose: Pose) -> None:
        while len(self.path) > 1:
            x, y = self.path[0]
            if math.hypot(x - pose[0], y - pose[1]) > self.cfg.waypoint_radius:
                break
            self.path.pop(0)

    def _final_leg(self, pose: Pose, goal: Pose, v_cap: float, view: View) -> tuple[float, float]:
        if self._overshoot_due:
            # Brake late: aim a little past the goal, along the way in.
            self._overshoot_due = False
            dx, dy = goal[0] - pose[0], goal[1] - pose[1]
            dist = math.hypot(dx, dy)
            if dist > 0.3:
                extra = self.rng.uniform(self.cfg.overshoot_min, self.cfg.overshoot_max)
                self._overshoot = (goal[0] + extra * dx / dist, goal[1] + extra * dy / dist)
        if self._overshoot is not None:
            aim = clear_of_furniture(pose, self._overshoot, view)
            v, omega = self.controller.command(pose, (*aim, goal[2]), v_cap)
            if not self.controller.arrived:
                return v, omega
            # Carried past: notice, and come back to the real goal.
            self._overshoot = None
            self.controller.reset()
        aim = clear_of_furniture(pose, (goal[0], goal[1]), view)
        return self.controller.command(pose, (*aim, goal[2]), v_cap)


def clear_of_furniture(pose: Pose, point: tuple[float, float], view: View) -> tuple[float, float]:
    """`point`, or, where heading straight for it would pass a furniture leg closer than
    its hard clearance within ESCAPE_HORIZON, `point` turned about the robot (as far
    away) onto the nearest heading that does not. The planned path keeps the larger
    clearance; a robot that cut inside it on a turn would otherwise drive on at the leg,
    and the brake would hold it there for good."""
    x, y, _ = pose
    dx, dy = point[0] - x, point[1] - y
    distance = math.hypot(dx, dy)
    if distance < 1e-9 or not view.furniture:
        return point
    wanted = math.atan2(dy, dx)
    horizon = min(distance, ESCAPE_HORIZON)
    found = clear_heading((x, y), wanted, view.furniture, horizon, soft_cost=0.0)
    if found is None or found[0] == wanted:
        return point
    heading = found[0]
    return (x + distance * math.cos(heading), y + distance * math.sin(heading))
