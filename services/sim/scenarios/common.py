"""What every scenario shares: the scenario interface, room geometry, clutter, bystanders."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from services.sim.state import Person, RobotState, Task, WorldState
from telesocial.robot import RobotLimits

Point = tuple[float, float]


def _check_range(name: str, bounds: tuple[float, float], low: float = 0.0) -> None:
    if not low <= bounds[0] <= bounds[1]:
        raise ValueError(f"{name} must be an interval [a, b] with {low} <= a <= b, got {bounds}")


@dataclass(frozen=True)
class ClutterConfig:
    # How many furniture legs a room holds (0-6): false positives for the laser.
    count: tuple[int, int] = (0, 6)
    # Legs stand against or near walls as often as in the middle, but not in them.
    wall_margin: float = 0.3
    # Keep legs off people's standing spots, the robot and the scenario's paths.
    clearance: float = 0.8

    def __post_init__(self) -> None:
        _check_range("count", self.count)
        if self.wall_margin < 0 or self.clearance < 0:
            raise ValueError("wall_margin and clearance must be non-negative")


@dataclass(frozen=True)
class BystanderConfig:
    # People crossing the room who are never part of the interaction (0-3).
    count: tuple[int, int] = (0, 3)
    # An unhurried indoor walk; the Helbing models' mean desired speed is ~1.3 m/s.
    speed: tuple[float, float] = (0.8, 1.3)
    # Where a crossing starts and ends: this far inside a wall.
    edge_margin: float = 0.5

    def __post_init__(self) -> None:
        _check_range("count", self.count)
        _check_range("speed", self.speed, 0.05)


@dataclass(frozen=True)
class Room:
    """What a scenario reads of the world besides its own config (WorldConfig.room())."""

    width: float
    depth: float
    dt: float
    person_radius: float
    robot: RobotLimits
    clutter: ClutterConfig


#: A scenario's own config: GroupConfig, FollowConfig, ApproachConfig.
C = TypeVar("C")


class Scenario(Generic[C]):
    """A scripted episode: initial state, scripted events, and (optionally) an end.

    `reset` builds a fresh state from the world's generator, the room and the
    scenario's own config; `update` runs once per world step, after the robot
    moved and before people walk, and may change people's goals, add or remove
    people and rewrite `state.groups`.
    """

    task: Task = "group"
    #: False where people stand like statues (approach): the world skips walking.
    moves_people: bool = True

    def reset(self, rng: np.random.Generator, room: Room, config: C) -> WorldState:
        raise NotImplementedError

    def update(self, state: WorldState, dt: float, rng: np.random.Generator) -> None:
        """Scripted events; nothing by default."""

    def done(self, state: WorldState) -> bool:
        """Whether the scenario itself ended the episode (besides its duration)."""
        return False


@dataclass
class Ids:
    """Person ids of one episode: never reused, so a track id never means two people."""

    next_id: int = 0

    def new(self) -> int:
        self.next_id += 1
        return self.next_id - 1


def uniform(rng: np.random.Generator, bounds: Sequence[float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def integer(rng: np.random.Generator, bounds: Sequence[int]) -> int:
    return int(rng.integers(bounds[0], bounds[1] + 1))


def inside(point: Point, width: float, depth: float, margin: float) -> bool:
    return margin <= point[0] <= width - margin and margin <= point[1] <= depth - margin


def clearance(point: Point, others: Sequence[Point]) -> float:
    """Distance from `point` to the nearest of `others` (inf if none)."""
    return min((math.dist(point, o) for o in others), default=math.inf)


def sample_free(
    rng: np.random.Generator,
    draw: Callable[[], Point],
    occupied: Sequence[Point],
    min_clearance: float,
    tries: int = 40,
) -> Point:
    """A drawn point at least `min_clearance` from every occupied one.

    If none of `tries` draws fits, the roomiest draw: crowded rooms degrade
    gracefully instead of failing an episode.
    """
    best, best_gap = draw(), -1.0
    for _ in range(tries):
        point = draw()
        gap = clearance(point, occupied)
        if gap >= min_clearance:
            return point
        if gap > best_gap:
            best, best_gap = point, gap
    return best


def edge_point(
    rng: np.random.Generator, width: float, depth: float, margin: float, wall: int | None = None
) -> tuple[Point, int]:
    """A point `margin` inside a wall (0 west, 1 east, 2 south, 3 north), and the wall."""
    if wall is None:
        wall = int(rng.integers(4))
    span = width if wall >= 2 else depth
    along = float(rng.uniform(min(margin + 0.5, span / 2), max(span - margin - 0.5, span / 2)))
    if wall == 0:
        return (margin, along), wall
    if wall == 1:
        return (width - margin, along), wall
    if wall == 2:
        return (along, margin), wall
    return (along, depth - margin), wall


def nearest_wall(point: Point, width: float, depth: float) -> int:
    gaps = (point[0], width - point[0], point[1], depth - point[1])
    return int(np.argmin(gaps))


def distance_to_segment(point: Point, a: Point, b: Point) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    length2 = dx * dx + dy * dy
    s = 0.0 if length2 == 0 else ((point[0] - ax) * dx + (point[1] - ay) * dy) / length2
    s = min(1.0, max(0.0, s))
    return math.hypot(point[0] - ax - s * dx, point[1] - ay - s * dy)


def place_clutter(
    rng: np.random.Generator,
    cfg: ClutterConfig,
    width: float,
    depth: float,
    keep_clear: Callable[[Point], float],
) -> list[Point]:
    """Furniture legs; `keep_clear(p)` is the distance from p to what must stay free."""
    legs: list[Point] = []
    for _ in range(integer(rng, cfg.count)):
        for _attempt in range(30):
            point = (
                float(rng.uniform(cfg.wall_margin, width - cfg.wall_margin)),
                float(rng.uniform(cfg.wall_margin, depth - cfg.wall_margin)),
            )
            if keep_clear(point) >= cfg.clearance and clearance(point, legs) >= 0.3:
                legs.append(point)
                break
    return legs


def people_points(people: Sequence[Person], robot: RobotState | None = None) -> list[Point]:
    points = [(p.x, p.y) for p in people]
    if robot is not None:
        points.append((robot.x, robot.y))
    return points


@dataclass
class Bystanders:
    """People who cross the room from wall to wall, over and over, ignoring the rest."""

    cfg: BystanderConfig
    ids: list[int] = field(default_factory=list)

    def spawn(
        self,
        rng: np.random.Generator,
        state: WorldState,
        new_id: Callable[[], int],
        person_radius: float,
    ) -> None:
        margin = self.cfg.edge_margin
        for _ in range(integer(rng, self.cfg.count)):

            def draw() -> Point:
                return (
                    float(rng.uniform(margin, state.width - margin)),
                    float(rng.uniform(margin, state.depth - margin)),
                )

            start = sample_free(rng, draw, people_points(state.people, state.robot), 1.2)
            wall = nearest_wall(start, state.width, state.depth)
            goal, _ = edge_point(rng, state.width, state.depth, margin, wall ^ 1)
            person = Person(
                id=new_id(),
                x=start[0],
                y=start[1],
                theta=math.atan2(goal[1] - start[1], goal[0] - start[0]),
                radius=person_radius,
                role="bystander",
                goal=goal,
                speed=uniform(rng, self.cfg.speed),
            )
            state.people.append(person)
            self.ids.append(person.id)

    def update(self, state: WorldState, rng: np.random.Generator) -> None:
        """A bystander who reached one wall heads for another (never the same one)."""
        for person in state.people:
            if person.id not in self.ids or person.goal is None:
                continue
            if math.dist((person.x, person.y), person.goal) > 0.3:
                continue
            here = nearest_wall(person.goal, state.width, state.depth)
            # Mostly straight across, sometimes round a corner: either way through the room.
            wall = (
                here ^ 1
                if rng.random() < 0.6
                else int(rng.choice([w for w in range(4) if w // 2 != here // 2]))
            )
            person.goal, _ = edge_point(rng, state.width, state.depth, self.cfg.edge_margin, wall)
