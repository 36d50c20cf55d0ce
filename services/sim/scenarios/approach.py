"""Approach (feature-relevance paper, section 2 and Fig. 3): go to a person and come back.

The robot starts at a start pose; the interaction target stands across the
room, facing the robot; two confederates stand still in one of three
configurations (the paper's static scenarios: everyone "remains standing in the
scene at the same place"). The figure itself is not in the text, which only
says that in one configuration "two persons are interacting". Our reading:

1. **interacting** — the two confederates talk to each other in a vis-à-vis
   F-formation straddling the straight path, between robot and target: the
   straight line crosses their o-space, which the robot must go round.
2. **side-by-side** — the two stand shoulder to shoulder just beside the path,
   both facing the target (waiting their turn), not talking to each other:
   close to the path but no o-space to respect, only personal space.
3. **apart** — one confederate on each side of the path, at different
   distances along it, facing arbitrary ways, not interacting: the robot
   threads between two individuals.

The episode ends once the robot has come within `reach_distance` of the
target and then back within `return_distance` of its start (or at the cap);
which leg the robot is on is the expert's business.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.sim.scenarios.common import (
    Ids,
    Point,
    Room,
    Scenario,
    _check_range,
    clearance,
    distance_to_segment,
    inside,
    place_clutter,
    uniform,
)
from services.sim.state import Group, Person, RobotState, WorldState

VARIANTS = {1: "1-interacting", 2: "2-side-by-side", 3: "3-apart"}


@dataclass(frozen=True)
class ApproachConfig:
    # Which of the paper's three configurations to draw from, uniformly.
    configurations: tuple[int, ...] = (1, 2, 3)
    # Start-to-target distance: the paper's room was 6 x 4 m.
    path_length: tuple[float, float] = (4.0, 6.5)
    # The start and the target stay this far inside the walls.
    wall_margin: float = 1.0
    # Config 1: the confederates stand this far apart (o-space radius half of it) ...
    vis_a_vis_gap: float = 1.3
    # ... centred at this fraction of the path, this far (m) to its side.
    vis_a_vis_along: tuple[float, float] = (0.4, 0.6)
    vis_a_vis_lateral: tuple[float, float] = (-0.25, 0.25)
    # Config 2: centre distance of the two standing shoulder to shoulder ...
    side_by_side_gap: float = 0.7
    # ... where along the path, and how far to its side the nearer one stands.
    side_by_side_along: tuple[float, float] = (0.35, 0.65)
    side_by_side_lateral: tuple[float, float] = (0.7, 1.1)
    # Config 3: each one's place along the path and distance to its side.
    apart_along: tuple[float, float] = (0.3, 0.7)
    apart_lateral: tuple[float, float] = (0.8, 1.4)
    # The go leg is done this close to the target: a social approach distance plus slack.
    reach_distance: float = 1.5
    # The return leg is done this close to the start.
    return_distance: float = 0.4

    def __post_init__(self) -> None:
        bad = [c for c in self.configurations if c not in VARIANTS]
        if bad or not self.configurations:
            raise ValueError(
                f"configurations must be a non-empty subset of (1, 2, 3), got {self.configurations}"
            )
        _check_range("path_length", self.path_length, 0.5)
        for name in ("vis_a_vis_along", "side_by_side_along", "apart_along"):
            _check_range(name, getattr(self, name))
        _check_range("side_by_side_lateral", self.side_by_side_lateral)
        _check_range("apart_lateral", self.apart_lateral)
        if self.vis_a_vis_lateral[0] > self.vis_a_vis_lateral[1]:
            raise ValueError(f"vis_a_vis_lateral must be ascending, got {self.vis_a_vis_lateral}")
        if self.reach_distance <= 0 or self.return_distance <= 0:
            raise ValueError("reach_distance and return_distance must be positive")


class ApproachScenario(Scenario[ApproachConfig]):
    task = "approach"
    moves_people = False

    def reset(self, rng: np.random.Generator, room: Room, config: ApproachConfig) -> WorldState:
        self.cfg = cfg = config
        self.reached = False
        self.returned = False
        self.configuration = int(rng.choice(cfg.configurations))
        ids = Ids()
        margin = max(cfg.wall_margin, room.robot.radius + 0.1)
        for _ in range(200):
            start, target, heading = self._path(rng, room, margin)
            spots = self._confederates(rng, start, target)
            r = room.person_radius + 0.05
            if all(inside(p[:2], room.width, room.depth, r) for p in spots):
                break
        target_facing = math.atan2(start[1] - target[1], start[0] - target[0])
        people = [_standing(ids.new(), target, target_facing, "target", None, room.person_radius)]
        for x, y, facing in spots:
            group = 0 if self.configuration == 1 else None
            people.append(
                _standing(ids.new(), (x, y), facing, "confederate", group, room.person_radius)
            )
        groups = []
        if self.configuration == 1:
            a, b = people[1], people[2]
            groups.append(
                Group(
                    id=0,
                    cx=(a.x + b.x) / 2,
                    cy=(a.y + b.y) / 2,
                    radius=math.dist((a.x, a.y), (b.x, b.y)) / 2,
                    formation="vis-a-vis",
                    members=[a.id, b.id],
                )
            )
        robot = RobotState(x=start[0], y=start[1], theta=heading, radius=room.robot.radius)
        self.start = start
        state = WorldState(
            t=0.0,
            robot=robot,
            people=people,
            groups=groups,
            width=room.width,
            depth=room.depth,
            target_id=people[0].id,
            task="approach",
            start=(start[0], start[1], heading),
            variant=VARIANTS[self.configuration],
        )
        points = [(p.x, p.y) for p in people] + [start]
        state.clutter = place_clutter(
            rng,
            room.clutter,
            room.width,
            room.depth,
            lambda p: min(distance_to_segment(p, start, target), clearance(p, points)),
        )
        return state

    def _path(
        self, rng: np.random.Generator, room: Room, margin: float
    ) -> tuple[Point, Point, float]:
        """Start, target and the robot's start heading (towards the target, roughly)."""
        w, d = room.width, room.depth
        for _ in range(200):
            start = (uniform(rng, (margin, w - margin)), uniform(rng, (margin, d - margin)))
            bearing = rng.uniform(-math.pi, math.pi)
            length = uniform(rng, self.cfg.path_length)
            target = (start[0] + length * math.cos(bearing), start[1] + length * math.sin(bearing))
            if inside(target, w, d, margin):
                return start, target, bearing + rng.uniform(-0.3, 0.3)
        # A room too small for the drawn length: across its diagonal.
        start, target = (margin, margin), (w - margin, d - margin)
        return start, target, math.atan2(target[1] - start[1], target[0] - start[0])

    def _confederates(
        self, rng: np.random.Generator, start: Point, target: Point
    ) -> list[tuple[float, float, float]]:
        """The two confederates as (x, y, facing), for the drawn configuration."""
        cfg = self.cfg
        length = math.dist(start, target)
        ux, uy = (target[0] - start[0]) / length, (target[1] - start[1]) / length
        nx, ny = -uy, ux  # left of the path

        def at(along: float, lateral: float) -> Point:
            return (
                start[0] + ux * along * length + nx * lateral,
                start[1] + uy * along * length + ny * lateral,
            )

        if self.configuration == 1:
            cx, cy = at(uniform(rng, cfg.vis_a_vis_along), uniform(rng, cfg.vis_a_vis_lateral))
            half = cfg.vis_a_vis_gap / 2
            # Slightly skewed so the pair's axis is not always square to the path.
            skew = rng.uniform(-0.3, 0.3)
            ax, ay = (
                math.cos(skew) * nx - math.sin(skew) * ny,
                math.sin(skew) * nx + math.cos(skew) * ny,
            )
            a = (cx + ax * half, cy + ay * half)
            b = (cx - ax * half, cy - ay * half)
            return [
                (*a, math.atan2(b[1] - a[1], b[0] - a[0])),
                (*b, math.atan2(a[1] - b[1], a[0] - b[0])),
            ]
        side = 1.0 if rng.random() < 0.5 else -1.0
        if self.configuration == 2:
            along = uniform(rng, cfg.side_by_side_along)
            near = uniform(rng, cfg.side_by_side_lateral)
            spots = [at(along, side * near), at(along, side * (near + cfg.side_by_side_gap))]
            return [(x, y, math.atan2(target[1] - y, target[0] - x)) for x, y in spots]
        spots = [
            at(uniform(rng, cfg.apart_along), side * uniform(rng, cfg.apart_lateral)),
            at(uniform(rng, cfg.apart_along), -side * uniform(rng, cfg.apart_lateral)),
        ]
        return [(x, y, float(rng.uniform(-math.pi, math.pi))) for x, y in spots]

    def update(self, state: WorldState, dt: float, rng: np.random.Generator) -> None:
        robot = state.robot
        target = state.person(state.target_id) if state.target_id is not None else None
        if not self.reached and target is not None:
            self.reached = (
                math.hypot(target.x - robot.x, target.y - robot.y) <= self.cfg.reach_distance
            )
        elif self.reached and not self.returned:
            self.returned = math.dist((robot.x, robot.y), self.start) <= self.cfg.return_distance

    def done(self, state: WorldState) -> bool:
        return self.returned


def _standing(
    pid: int, at: Point, facing: float, role: str, group: int | None, radius: float
) -> Person:
    return Person(
        id=pid,
        x=at[0],
        y=at[1],
        theta=facing,
        radius=radius,
        role=role,  # type: ignore[arg-type]
        group=group,
        goal=at,
        facing=facing,
    )
