"""Unicycle control for the pilot: reach a pose, pass waypoints, follow, and never bump.

Plain functions and one small stateful class; no randomness (the pilot's imperfection
is added downstream, in `human.py`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from services.sim.expert.config import PilotConfig
from services.sim.state import wrap_angle

#: The robot's pose as the controller sees it: (x, y, theta).
Pose = tuple[float, float, float]
#: An obstacle for the brake: (x, y, radius, vx, vy, the gap the brake keeps from it).
Obstacle = tuple[float, float, float, float, float, float]


def clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def cone_gate(alpha: float, cone: float) -> float:
    """1 when heading straight at the target, falling to 0 at the cone's edge: the pilot
    turns towards the target first and only then drives."""
    c = math.cos(cone)
    return clip((math.cos(alpha) - c) / (1.0 - c), 0.0, 1.0)


def stopping_speed(distance: float, cfg: PilotConfig) -> float:
    """The speed the pilot approaches a stop `distance` ahead with: a braking curve far
    out, proportional to the distance close in, so that it creeps onto the goal."""
    distance = max(0.0, distance)
    return min(cfg.k_rho * distance, math.sqrt(2.0 * cfg.brake_decel * distance))


def drive_towards(
    pose: Pose,
    target: tuple[float, float],
    remaining: float,
    v_cap: float,
    cfg: PilotConfig,
    allow_reverse: bool = True,
) -> tuple[float, float]:
    """(v, omega) heading for a point and braking to stop `remaining` metres on (the path
    length to the final goal, which may lie beyond this waypoint)."""
    x, y, theta = pose
    dx, dy = target[0] - x, target[1] - y
    rho = math.hypot(dx, dy)
    alpha = wrap_angle(math.atan2(dy, dx) - theta)
    direction = 1.0
    if allow_reverse and remaining < cfg.reverse_distance and abs(alpha) > 2.0 * math.pi / 3.0:
        # A goal just behind: back up to it rather than turn round twice.
        direction, alpha = -1.0, wrap_angle(alpha + math.pi)
    omega = clip(cfg.k_alpha * alpha, -cfg.omega_max, cfg.omega_max)
    if rho < 1e-9:
        return 0.0, omega
    # A floor on the speed: the pilot pushes the stick onto the goal, it does not creep.
    speed = max(min(v_cap, stopping_speed(remaining, cfg)), cfg.creep_speed)
    speed *= cone_gate(alpha, cfg.drive_cone)
    if direction < 0:
        return max(cfg.v_min, -speed), omega
    return speed, omega


def align_rate(theta: float, goal_theta: float, cfg: PilotConfig) -> float:
    """Turn rate towards a heading: proportional, but never slower than `creep_turn`, so
    the last few degrees do not take seconds."""
    error = wrap_angle(goal_theta - theta)
    rate = min(cfg.omega_max, max(cfg.creep_turn, cfg.k_theta * abs(error)))
    return math.copysign(rate, error)


@dataclass
class PoseController:
    """Turn towards the goal, drive there, then align to its heading; hysteresis on both
    arrival and alignment so that nothing dithers at the goal."""

    cfg: PilotConfig
    arrived: bool = False
    aligned: bool = False

    def reset(self) -> None:
        self.arrived = False
        self.aligned = False

    def command(self, pose: Pose, goal: Pose, v_cap: float) -> tuple[float, float]:
        cfg = self.cfg
        x, y, theta = pose
        rho = math.hypot(goal[0] - x, goal[1] - y)
        if self.arrived and rho > cfg.leave_radius:
            self.arrived = False
        if not self.arrived and rho < cfg.arrive_radius:
            self.arrived, self.aligned = True, False
        if not self.arrived:
            return drive_towards(pose, (goal[0], goal[1]), rho, v_cap, cfg)
        error = abs(wrap_angle(goal[2] - theta))
        if self.aligned and error > cfg.realign_tolerance:
            self.aligned = False
        if not self.aligned and error < cfg.align_tolerance:
            self.aligned = True
        if self.aligned:
            return 0.0, 0.0
        return 0.0, align_rate(theta, goal[2], cfg)


def social_speed_cap(nearest: float, cfg: PilotConfig, top: float | None = None) -> float:
    """`top` (the cruise speed unless given; never over the base's v_max) in free space,
    a slow stroll near people (distance centre to centre)."""
    top = min(cfg.v_max, cfg.cruise_speed if top is None else top)
    slow = min(cfg.slow_speed, top)
    s = clip((nearest - cfg.slow_distance) / (cfg.free_distance - cfg.slow_distance), 0.0, 1.0)
    return slow + s * (top - slow)


def brake_for_obstacles(
    v: float,
    pose: Pose,
    robot_radius: float,
    obstacles: Iterable[Obstacle],
    room: tuple[float, float],
    cfg: PilotConfig,
    lag: float,
    omega: float = 0.0,
) -> float:
    """`v` reduced so that the robot can stop before touching anything ahead (or behind,
    when reversing): people and clutter as (x, y, radius, vx, vy, margin), and the
    room's walls.

    What is checked is the sweep of the robot's body along the arc it is driving, the
    turn rate `omega` held: a straight sweep misses the leg beside the robot that a turn
    at speed swings it into. The gap kept is the obstacle's own margin; the obstacle's
    closing speed and the pilot's reaction lag eat into the stopping distance.
    """
    if v == 0.0:
        return 0.0
    x, y, theta = pose
    c, s = math.cos(theta), math.sin(theta)
    sign = 1.0 if v > 0 else -1.0
    limit = abs(v)
    # The path's curvature, left of the direction of motion positive: reversing, that
    # direction is behind the robot, and its left is the robot's right.
    kappa = omega / abs(v)
    for ox, oy, radius, ovx, ovy, margin in obstacles:
        dx, dy = ox - x, oy - y
        ahead = sign * (c * dx + s * dy)
        side = sign * (-s * dx + c * dy)
        contact = robot_radius + radius
        # The margin shrinks to what is left of it, so that something already within it
        # (beside the robot) does not freeze it; touching is never allowed.
        now = math.sqrt(dx * dx + dy * dy)
        width = max(contact + 0.005, min(contact + margin, now - 0.02))
        free = free_along_arc(ahead, side, kappa, width)
        if free == math.inf:
            continue
        # How fast they draw away from the robot (> 0), along the line between the two: not
        # along the robot's heading, for someone crossing close in front walks on ahead of
        # it and still closes the gap (follow seed 249, episode 42, walked into its side).
        away = (dx * ovx + dy * ovy) / max(now, 1e-9)
        # Someone drawing away may stop at any moment, but needs room to: what they travel
        # while stopping is room the robot has too. Someone coming closer eats it.
        if away > 0.0:
            free += away * away / (2.0 * cfg.person_decel)
        else:
            free += away * lag
        limit = min(limit, _safe_speed(free, cfg, lag))
    wall = _wall_distance(x, y, sign * c, sign * s, room) - robot_radius - cfg.collision_margin
    limit = min(limit, _safe_speed(wall, cfg, lag))
    return sign * limit


def free_along_arc(ahead: float, side: float, kappa: float, width: float) -> float:
    """How far the robot's centre travels along an arc of curvature `kappa` (turning
    left of its direction of motion positive) before it comes within `width` of a
    point `ahead` of it and to its `side` (left positive); inf if it does not within
    half a turn (the pilot does not hold a turn that long)."""
    if abs(kappa) < 1e-3:  # straight, to a millimetre in a metre
        if ahead <= 0.0 or abs(side) >= width:
            return math.inf
        return ahead - math.sqrt(width * width - side * side)
    if kappa < 0.0:  # a right turn is a left turn mirrored
        kappa, side = -kappa, -side
    r = 1.0 / kappa
    # Round the turn's centre, (0, r) from the robot: the point's distance from it, and
    # the angle the robot goes round before it is level with the point.
    d = math.hypot(ahead, r - side)
    if abs(d - r) >= width:
        return math.inf
    level = math.atan2(ahead, r - side) % (2.0 * math.pi)
    # Within `width` for this half-angle either side of level (the law of cosines).
    half = math.acos(clip((r * r + d * d - width * width) / (2.0 * r * d), -1.0, 1.0))
    first = level - half
    if first > math.pi:
        return math.inf
    return max(first, 0.0) * r


def _safe_speed(free: float, cfg: PilotConfig, lag: float) -> float:
    if free <= 0.0:
        return 0.0
    # Solve v*lag + v^2/(2b) = free for v: the lag's travel plus the braking distance.
    b = cfg.emergency_decel
    return -b * lag + math.sqrt((b * lag) ** 2 + 2.0 * b * free)


def _wall_distance(x: float, y: float, ux: float, uy: float, room: tuple[float, float]) -> float:
    """Distance from (x, y) along the unit vector (ux, uy) to the room's boundary."""
    width, depth = room
    distances = []
    if ux > 1e-9:
        distances.append((width - x) / ux)
    elif ux < -1e-9:
        distances.append(-x / ux)
    if uy > 1e-9:
        distances.append((depth - y) / uy)
    elif uy < -1e-9:
        distances.append(-y / uy)
    return min(distances) if distances else math.inf
