"""Following (DBSoC II-B): two people walk together and the robot follows them.

A virtual pair centre drives round random waypoints inside the room with a
limited turn rate and acceleration, sometimes stopping; the two people track
slots beside it (side by side) or in front of and behind it (in line), and the
formation changes over the episode. One of the two is the target. The two keep
together: the pace slows to a stroll for whoever falls behind their slot, and a
side-by-side pair at a brisk pace turns gently, so neither has to jog to keep up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.sim.scenarios.common import (
    BystanderConfig,
    Bystanders,
    Ids,
    Point,
    Room,
    Scenario,
    _check_range,
    clearance,
    distance_to_segment,
    people_points,
    place_clutter,
    uniform,
)
from services.sim.state import Formation, Group, Person, RobotState, WorldState

#: The pair's centre never comes closer to a wall than this: both people stay clear of it.
_HARD_MARGIN = 1.2


@dataclass(frozen=True)
class FollowConfig:
    # Cruising speed of each leg: from a stroll to a brisk walk (the brief's 0.3-1.2 m/s).
    speed: tuple[float, float] = (0.3, 1.2)
    # Comfortable walking acceleration (~0.5 m/s²): stops and starts are gradual.
    accel: float = 0.5
    # How fast the pair turns (rad/s): curves of 0.4-1.5 m radius, no spins on the spot.
    turn_rate: float = 0.8
    # ... but a side-by-side pair walking briskly turns more gently, down to this.
    min_turn_rate: float = 0.25
    # Waypoints stay this far inside the walls, so the pair and a follower fit.
    waypoint_margin: float = 1.8
    # Each leg is at least this long.
    waypoint_min_distance: float = 2.5
    # The pair stops at a waypoint with this probability, for this long.
    stop_probability: float = 0.35
    stop_duration: tuple[float, float] = (1.0, 4.0)
    # Seconds between changes of formation (side by side <-> in line).
    formation_interval: tuple[float, float] = (8.0, 18.0)
    # Centre distances: shoulder to shoulder with a little room; one step apart in line.
    side_by_side_gap: float = 0.75
    in_line_gap: float = 1.0
    # Two people walking together wait for each other: one this far behind their slot
    # slows the pair's pace, down to a stroll (speed[0]) at twice it. Without it a member
    # held up by a leg, a bystander or the robot jogged after the pair at up to 1.8 m/s.
    wait_lag: float = 0.3
    # The robot starts this far behind the pair, facing the way they face.
    robot_distance: tuple[float, float] = (1.5, 2.5)
    bystanders: BystanderConfig = field(default_factory=BystanderConfig)

    def __post_init__(self) -> None:
        _check_range("speed", self.speed, 0.05)
        _check_range("stop_duration", self.stop_duration)
        _check_range("formation_interval", self.formation_interval, 0.1)
        _check_range("robot_distance", self.robot_distance)
        if self.accel <= 0 or self.turn_rate <= 0 or self.wait_lag <= 0:
            raise ValueError("accel, turn_rate and wait_lag must be positive")
        if not 0 < self.min_turn_rate <= self.turn_rate:
            raise ValueError(f"min_turn_rate must be in (0, turn_rate], got {self.min_turn_rate}")
        if not 0 <= self.stop_probability <= 1:
            raise ValueError(f"stop_probability must be in [0, 1], got {self.stop_probability}")


class FollowScenario(Scenario[FollowConfig]):
    task = "follow"

    def reset(self, rng: np.random.Generator, room: Room, config: FollowConfig) -> WorldState:
        self.cfg = cfg = config
        self.width, self.depth, self.dt = room.width, room.depth, room.dt
        self.ids = Ids()
        self.bystanders = Bystanders(cfg.bystanders)
        margin = min(cfg.waypoint_margin, self.width / 2 - 0.5, self.depth / 2 - 0.5)
        self.margin = margin
        self.centre = (
            uniform(rng, (margin, self.width - margin)),
            uniform(rng, (margin, self.depth - margin)),
        )
        self.waypoint = self._next_waypoint(rng)
        self.heading = math.atan2(
            self.waypoint[1] - self.centre[1], self.waypoint[0] - self.centre[0]
        )
        self.speed = 0.0
        self.leg_speed = uniform(rng, cfg.speed)
        self.stop_left = 0.0
        self.formation: Formation = "side-by-side" if rng.random() < 0.5 else "line"
        self.target_first = bool(rng.random() < 0.5)
        self.next_switch = uniform(rng, cfg.formation_interval)
        target, member = (
            Person(id=self.ids.new(), x=0, y=0, role="target", group=0, radius=room.person_radius),
            Person(id=self.ids.new(), x=0, y=0, role="member", group=0, radius=room.person_radius),
        )
        self.pair = (target, member)
        slots = self._slots()
        for person, slot in zip(self.pair, slots, strict=True):
            person.x, person.y, person.theta = slot[0], slot[1], self.heading
            person.goal, person.goal_velocity = slot, (0.0, 0.0)
            # The pull back to a slot on top of the fed-forward pace.
            person.speed = 0.8
        self.slots = slots
        group = Group(
            id=0,
            cx=self.centre[0],
            cy=self.centre[1],
            radius=0,
            formation=self.formation,
            members=[target.id, member.id],
        )
        robot = self._robot(rng, room)
        state = WorldState(
            t=0.0,
            robot=robot,
            people=[target, member],
            groups=[group],
            width=self.width,
            depth=self.depth,
            target_id=target.id,
            task="follow",
            start=(robot.x, robot.y, robot.theta),
            variant=self.formation,
        )
        self._sync_group(state)
        self.bystanders.spawn(rng, state, self.ids.new, room.person_radius)
        path_start, path_end = self.centre, self.waypoint
        state.clutter = place_clutter(
            rng,
            room.clutter,
            self.width,
            self.depth,
            lambda p: min(
                distance_to_segment(p, path_start, path_end),
                clearance(p, people_points(state.people, robot)),
            ),
        )
        return state

    def _robot(self, rng: np.random.Generator, room: Room) -> RobotState:
        back = uniform(rng, self.cfg.robot_distance)
        r = room.robot.radius + 0.2
        x = self.centre[0] - back * math.cos(self.heading)
        y = self.centre[1] - back * math.sin(self.heading)
        x, y = min(max(x, r), self.width - r), min(max(y, r), self.depth - r)
        return RobotState(x=x, y=y, theta=self.heading, radius=room.robot.radius)

    def _next_waypoint(self, rng: np.random.Generator) -> Point:
        m = self.margin
        best, best_d = self.centre, -1.0
        for _ in range(30):
            p = (uniform(rng, (m, self.width - m)), uniform(rng, (m, self.depth - m)))
            d = math.dist(p, self.centre)
            if d >= self.cfg.waypoint_min_distance:
                return p
            if d > best_d:
                best, best_d = p, d
        return best

    def _slots(self) -> tuple[Point, Point]:
        """(target's slot, member's slot) for the current centre, heading and formation."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        if self.formation == "side-by-side":
            half = self.cfg.side_by_side_gap / 2
            off = (-s * half, c * half)  # to the left
        else:
            half = self.cfg.in_line_gap / 2
            off = (c * half, s * half)  # ahead
        a = (self.centre[0] + off[0], self.centre[1] + off[1])
        b = (self.centre[0] - off[0], self.centre[1] - off[1])
        return (a, b) if self.target_first else (b, a)

    def update(self, state: WorldState, dt: float, rng: np.random.Generator) -> None:
        self._drive(dt, rng)
        if state.t >= self.next_switch:
            self.formation = "line" if self.formation == "side-by-side" else "side-by-side"
            self.target_first = bool(rng.random() < 0.5)
            self.next_switch = state.t + uniform(rng, self.cfg.formation_interval)
            state.variant = self.formation
        slots = self._slots()
        for person, old, new in zip(self.pair, self.slots, slots, strict=True):
            person.goal = new
            person.goal_velocity = ((new[0] - old[0]) / dt, (new[1] - old[1]) / dt)
        self.slots = slots
        # A formation change moves the slots in one jump: that is not a goal velocity.
        for person in self.pair:
            vx, vy = person.goal_velocity or (0.0, 0.0)
            if math.hypot(vx, vy) > self.cfg.speed[1] * 1.5 + self.cfg.turn_rate:
                person.goal_velocity = (
                    self.speed * math.cos(self.heading),
                    self.speed * math.sin(self.heading),
                )
        self._sync_group(state)
        self.bystanders.update(state, rng)

    def _drive(self, dt: float, rng: np.random.Generator) -> None:
        """Move the pair centre one step along its waypoint path."""
        cfg = self.cfg
        if self.stop_left > 0:
            self.stop_left -= dt
            target_speed = 0.0
        else:
            to = (self.waypoint[0] - self.centre[0], self.waypoint[1] - self.centre[1])
            dist = math.hypot(*to)
            error = math.remainder(math.atan2(to[1], to[0]) - self.heading, 2 * math.pi)
            # Side by side, the one on the outside of a turn walks faster than the pair:
            # turn no faster than keeps them within the brisk end of the pace range
            # (slowing, below, for the sharp turns).
            rate = cfg.turn_rate
            if self.formation == "side-by-side":
                spare = cfg.speed[1] - self.speed
                rate = max(cfg.min_turn_rate, min(rate, spare / (cfg.side_by_side_gap / 2)))
            turn = max(-rate * dt, min(rate * dt, error))
            self.heading += turn
            # Slow for sharp turns, as people do, and before a wall ahead.
            target_speed = max(cfg.speed[0], self.leg_speed * max(0.3, math.cos(error)))
            braking = self.speed**2 / (2 * cfg.accel) + 0.5
            if self._room_ahead() < braking:
                target_speed = cfg.speed[0]
            if dist < 1.0:
                if rng.random() < cfg.stop_probability:
                    self.stop_left = uniform(rng, cfg.stop_duration)
                self.waypoint = self._next_waypoint(rng)
                self.leg_speed = uniform(rng, cfg.speed)
            # Down to a stroll, not to a stop: a member kept from their slot (by the robot
            # standing where the pair turns back to, say) would otherwise hold the pair
            # there for good, each waiting for the other.
            target_speed = max(cfg.speed[0], target_speed * self._wait_factor())
        dv = max(-cfg.accel * dt, min(cfg.accel * dt, target_speed - self.speed))
        self.speed = max(0.0, self.speed + dv)
        x = self.centre[0] + self.speed * dt * math.cos(self.heading)
        y = self.centre[1] + self.speed * dt * math.sin(self.heading)
        hard = _HARD_MARGIN
        self.centre = (min(max(x, hard), self.width - hard), min(max(y, hard), self.depth - hard))

    def _wait_factor(self) -> float:
        """1 while both keep up; falling to 0 as the one further behind their slot
        (along the way the pair walks) drops from `wait_lag` to twice it behind. The
        pace it scales is floored at a stroll (see `_drive`)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        lag = max(
            (slot[0] - p.x) * c + (slot[1] - p.y) * s
            for p, slot in zip(self.pair, self.slots, strict=True)
        )
        return min(1.0, max(0.0, 2.0 - lag / self.cfg.wait_lag))

    def _room_ahead(self) -> float:
        """How far the centre can go along its heading before the hard margin."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        x, y = self.centre
        room = math.inf
        if c > 1e-9:
            room = min(room, (self.width - _HARD_MARGIN - x) / c)
        elif c < -1e-9:
            room = min(room, (_HARD_MARGIN - x) / c)
        if s > 1e-9:
            room = min(room, (self.depth - _HARD_MARGIN - y) / s)
        elif s < -1e-9:
            room = min(room, (_HARD_MARGIN - y) / s)
        return max(0.0, room)

    def _sync_group(self, state: WorldState) -> None:
        group = state.groups[0]
        a, b = self.pair
        group.cx, group.cy = (a.x + b.x) / 2, (a.y + b.y) / 2
        group.radius = math.dist((a.x, a.y), (b.x, b.y)) / 2
        group.formation = self.formation
