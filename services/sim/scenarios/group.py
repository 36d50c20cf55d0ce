"""Group interaction (DBSoC II-A): a conversation group that people join and leave.

The primary interaction target and 0-4 others stand in an F-formation on a
circle round the o-space centre, facing it. Over the episode the target's
script (as in the paper, where the target instructed the volunteers) makes
people join (walk in from a wall) and leave (walk out to a wall and vanish),
shifts the group's centre and re-forms it. Bystanders cross the room and are
never part of the group. The target never leaves.

A circle keeps one slot free, where a new member (or the robot) fits.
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
    edge_point,
    integer,
    nearest_wall,
    people_points,
    place_clutter,
    sample_free,
    uniform,
)
from services.sim.state import Formation, Group, Person, RobotState, WorldState, wrap_angle

EVENTS = ("join", "leave", "shift", "reform")


@dataclass(frozen=True)
class GroupConfig:
    # Others in the group besides the target: the paper's "one or more volunteers", up to 4.
    others: tuple[int, int] = (0, 4)
    # O-space radius = base + per_person * size, clipped: 0.6 m for a pair, 1.2 m for six.
    radius_base: float = 0.45
    radius_per_person: float = 0.15
    radius_range: tuple[float, float] = (0.6, 1.2)
    # Half the angle between two side-by-side people seen from the o-space centre.
    side_by_side_half_angle: float = 0.7
    # Seconds between scripted events: long enough for the group (and robot) to settle.
    event_interval: tuple[float, float] = (6.0, 12.0)
    # Relative odds of each event, among those possible at the time.
    # Joins and leaves (the paper's "people coming and going") are the commonest.
    join_weight: float = 1.5
    leave_weight: float = 1.5
    shift_weight: float = 1.0
    reform_weight: float = 1.0
    # How far a shift moves the o-space centre.
    shift_distance: tuple[float, float] = (0.5, 1.5)
    # Pace of people joining, leaving or shuffling round: an unhurried indoor walk.
    walk_speed: tuple[float, float] = (0.7, 1.2)
    # The o-space's edge stays this far from the walls (room for people and the robot).
    wall_margin: float = 1.2
    # The robot starts this far from the o-space centre.
    robot_distance: tuple[float, float] = (1.8, 3.0)
    bystanders: BystanderConfig = field(default_factory=BystanderConfig)

    def __post_init__(self) -> None:
        _check_range("others", self.others)
        if self.others[1] > 4:
            raise ValueError(f"others: at most 4 people besides the target, got {self.others}")
        _check_range("radius_range", self.radius_range, 0.1)
        _check_range("event_interval", self.event_interval, 0.1)
        _check_range("shift_distance", self.shift_distance)
        _check_range("walk_speed", self.walk_speed, 0.05)
        _check_range("robot_distance", self.robot_distance)
        if min(self.join_weight, self.leave_weight, self.shift_weight, self.reform_weight) < 0:
            raise ValueError("event weights must be non-negative")


def group_radius(cfg: GroupConfig, size: int) -> float:
    lo, hi = cfg.radius_range
    return min(hi, max(lo, cfg.radius_base + cfg.radius_per_person * size))


def formations_for(size: int) -> tuple[Formation, ...]:
    """F-formations the humans of a group of `size` can stand in."""
    if size <= 1:
        return ("vis-a-vis",)  # the target alone faces the robot's side of the o-space
    if size == 2:
        return ("circle", "vis-a-vis", "L", "side-by-side")
    return ("circle",)


def slot_angles(formation: Formation, size: int, half_angle: float) -> np.ndarray:
    """Bearings of the members from the o-space centre, before rotation, ascending."""
    if formation == "circle":
        return 2 * math.pi * np.arange(size) / (size + 1)
    if formation == "vis-a-vis":
        return np.array([0.0, math.pi][:size])
    if formation == "L":
        return np.array([0.0, math.pi / 2])
    if formation == "side-by-side":
        return np.array([-half_angle, half_angle])
    raise ValueError(f"no group layout for formation {formation!r}")


def assign_slots(
    centre: Point,
    radius: float,
    angles: np.ndarray,
    current: np.ndarray,
    rotations: np.ndarray | None = None,
    avoid: list[Point] | None = None,
    clearance: float = 0.8,
) -> np.ndarray:
    """Slot positions (n, 2) for members now at `current` (n, 2), in their order.

    Members keep their cyclic order round the centre (nobody walks through the
    group). Slots keep `clearance` from `avoid` (the robot, clutter) where they can. With
    `rotations` None, the layout's rotation and cyclic shift are those that move
    people least; otherwise the first of `rotations` that keeps clear of `avoid`
    (a re-form chose it), with the least moving cyclic shift.
    """
    n = len(angles)
    c = complex(*centre)
    cur = current[:, 0] + 1j * current[:, 1]
    order = np.argsort(np.angle(cur - c))
    preferred = rotations is not None
    rots = np.asarray(rotations) if preferred else np.linspace(0, 2 * math.pi, 48, endpoint=False)
    # (shift, rotation, member) slot positions.
    shifted = np.stack([np.roll(angles, k) for k in range(n)])
    slots = c + radius * np.exp(1j * (shifted[:, None, :] + rots[None, :, None]))
    move = (np.abs(slots - cur[order]) ** 2).sum(axis=2)
    if not avoid:
        crowding = np.zeros_like(move)
    else:
        points = np.array([complex(x, y) for x, y in avoid])
        gap = np.abs(slots[..., None] - points)
        crowding = (np.maximum(0.0, clearance - gap) ** 2).sum(axis=(2, 3))
    if preferred:
        # The first rotation (in the given order) with the least crowding, then least moving.
        per_rotation = crowding.min(axis=0)
        rot = int(np.argmax(per_rotation <= per_rotation.min() + 1e-9))
        shift = int(np.argmin(move[:, rot] + 1e3 * crowding[:, rot]))
    else:
        shift, rot = np.unravel_index(int(np.argmin(move + 1e3 * crowding)), move.shape)
    best = slots[shift, rot]
    out = np.empty_like(current)
    out[order, 0], out[order, 1] = best.real, best.imag
    return out


class GroupScenario(Scenario[GroupConfig]):
    task = "group"

    def reset(self, rng: np.random.Generator, room: Room, config: GroupConfig) -> WorldState:
        self.cfg = config
        self.person_radius = room.person_radius
        self.ids = Ids()
        self.leaving: dict[int, Point] = {}
        self.bystanders = Bystanders(self.cfg.bystanders)
        self.events: list[tuple[float, str]] = []
        width, depth = room.width, room.depth
        size = 1 + integer(rng, self.cfg.others)
        radius = group_radius(self.cfg, size)
        margin = min(self.cfg.wall_margin + radius, width / 2, depth / 2)
        centre = (uniform(rng, (margin, width - margin)), uniform(rng, (margin, depth - margin)))
        formation = _pick(rng, formations_for(size))
        group = Group(id=0, cx=centre[0], cy=centre[1], radius=radius, formation=formation)
        angles = slot_angles(formation, size, self.cfg.side_by_side_half_angle)
        angles = angles + rng.uniform(0, 2 * math.pi)
        people = []
        for k, angle in enumerate(angles.tolist()):
            x, y = centre[0] + radius * math.cos(angle), centre[1] + radius * math.sin(angle)
            person = Person(
                id=self.ids.new(),
                x=x,
                y=y,
                theta=wrap_angle(angle + math.pi),
                radius=room.person_radius,
                role="target" if k == 0 else "member",
                group=0,
                goal=(x, y),
                facing=wrap_angle(angle + math.pi),
                speed=uniform(rng, self.cfg.walk_speed),
            )
            people.append(person)
            group.members.append(person.id)
        robot = self._robot(rng, room, centre, radius, people)
        state = WorldState(
            t=0.0,
            robot=robot,
            people=people,
            groups=[group],
            width=width,
            depth=depth,
            target_id=people[0].id,
            task="group",
            start=(robot.x, robot.y, robot.theta),
            variant=formation,
        )
        self.bystanders.spawn(rng, state, self.ids.new, room.person_radius)
        state.clutter = place_clutter(
            rng,
            room.clutter,
            width,
            depth,
            lambda p: min(
                math.dist(p, centre) - radius, clearance(p, people_points(state.people, robot))
            ),
        )
        self.next_event = uniform(rng, self.cfg.event_interval)
        return state

    def _robot(
        self,
        rng: np.random.Generator,
        room: Room,
        centre: Point,
        radius: float,
        people: list[Person],
    ) -> RobotState:
        margin = room.robot.radius + 0.3

        def draw() -> Point:
            for _ in range(50):
                bearing = rng.uniform(0, 2 * math.pi)
                dist = max(uniform(rng, self.cfg.robot_distance), radius + 0.8)
                p = (centre[0] + dist * math.cos(bearing), centre[1] + dist * math.sin(bearing))
                if margin <= p[0] <= room.width - margin and margin <= p[1] <= room.depth - margin:
                    return p
            return (
                min(max(p[0], margin), room.width - margin),
                min(max(p[1], margin), room.depth - margin),
            )

        x, y = sample_free(rng, draw, people_points(people), 0.9)
        towards = math.atan2(centre[1] - y, centre[0] - x)
        theta = wrap_angle(towards + rng.uniform(-0.8, 0.8))
        return RobotState(x=x, y=y, theta=theta, radius=room.robot.radius)

    # --- events -------------------------------------------------------------

    def update(self, state: WorldState, dt: float, rng: np.random.Generator) -> None:
        if state.t >= self.next_event:
            self._event(state, rng)
            self.next_event = state.t + uniform(rng, self.cfg.event_interval)
        self._remove_departed(state)
        self.bystanders.update(state, rng)
        # Face the o-space centre from where one actually stands (a neighbour or the
        # robot may have nudged them off their slot).
        for group in state.groups:
            for person in state.people:
                if person.id in group.members:
                    person.facing = math.atan2(group.cy - person.y, group.cx - person.x)

    def _event(self, state: WorldState, rng: np.random.Generator) -> None:
        group = state.groups[0]
        size = len(group.members)
        weights = {
            "join": self.cfg.join_weight if size < 1 + self.cfg.others[1] else 0.0,
            "leave": self.cfg.leave_weight if size > 1 + self.cfg.others[0] else 0.0,
            "shift": self.cfg.shift_weight,
            "reform": self.cfg.reform_weight,
        }
        total = sum(weights.values())
        if total <= 0:
            return
        event = str(rng.choice(EVENTS, p=[weights[e] / total for e in EVENTS]))
        getattr(self, f"_{event}")(state, group, rng)
        self.events.append((state.t, event))

    def _join(self, state: WorldState, group: Group, rng: np.random.Generator) -> None:
        # Joiners come in by one of the two walls nearest the group: a short walk.
        gaps = (group.cx, state.width - group.cx, group.cy, state.depth - group.cy)
        near = [int(w) for w in np.argsort(gaps)[:2]]

        def draw() -> Point:
            return edge_point(rng, state.width, state.depth, 0.5, near[int(rng.integers(2))])[0]

        x, y = sample_free(rng, draw, people_points(state.people, state.robot), 1.0)
        person = Person(
            id=self.ids.new(),
            x=x,
            y=y,
            theta=math.atan2(group.cy - y, group.cx - x),
            radius=self.person_radius,
            role="member",
            group=group.id,
            speed=uniform(rng, self.cfg.walk_speed),
        )
        state.people.append(person)
        group.members.append(person.id)
        formation = group.formation
        if formation not in formations_for(len(group.members)):
            formation = _pick(rng, formations_for(len(group.members)))
        self._layout(state, group, (group.cx, group.cy), formation, None)

    def _leave(self, state: WorldState, group: Group, rng: np.random.Generator) -> None:
        candidates = [m for m in group.members if m != state.target_id]
        person = state.person(int(rng.choice(candidates)))
        assert person is not None
        group.members.remove(person.id)
        # Out by the wall nearest a point beyond them, away from the group.
        beyond = (2 * person.x - group.cx, 2 * person.y - group.cy)
        wall = nearest_wall(beyond, state.width, state.depth)
        exit_point, _ = edge_point(rng, state.width, state.depth, 0.4, wall)
        person.role, person.group, person.goal, person.facing = "walker", None, exit_point, None
        self.leaving[person.id] = exit_point
        formation = group.formation
        if formation not in formations_for(len(group.members)):
            formation = _pick(rng, formations_for(len(group.members)))
        self._layout(state, group, (group.cx, group.cy), formation, None)

    def _shift(self, state: WorldState, group: Group, rng: np.random.Generator) -> None:
        margin = min(self.cfg.wall_margin + group.radius, state.width / 2, state.depth / 2)
        for _ in range(20):
            bearing = rng.uniform(0, 2 * math.pi)
            dist = uniform(rng, self.cfg.shift_distance)
            cx, cy = group.cx + dist * math.cos(bearing), group.cy + dist * math.sin(bearing)
            if margin <= cx <= state.width - margin and margin <= cy <= state.depth - margin:
                break
        else:
            cx, cy = group.cx, group.cy
        self._layout(state, group, (cx, cy), group.formation, None)

    def _reform(self, state: WorldState, group: Group, rng: np.random.Generator) -> None:
        options = [f for f in formations_for(len(group.members)) if f != group.formation]
        if options:
            self._layout(state, group, (group.cx, group.cy), _pick(rng, options), None)
        elif len(group.members) == 1:
            # The target alone turns to face another way; the o-space turns with them.
            target = state.person(group.members[0])
            assert target is not None
            facing = (target.facing or 0.0) + rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 2.5)
            centre = (
                target.x + group.radius * math.cos(facing),
                target.y + group.radius * math.sin(facing),
            )
            self._layout(state, group, centre, group.formation, [facing + math.pi])
        else:
            # A circle re-forms by turning: its free slot (the robot's place) moves on.
            members = [p for p in state.people if p.id in group.members]
            first = members[0]
            bearing = math.atan2(first.y - group.cy, first.x - group.cx)
            rotation = bearing + rng.uniform(math.pi / 3, 5 * math.pi / 3)
            # Nearby alternatives, should the drawn one put someone on the robot.
            offsets = np.array([0.0, 0.3, -0.3, 0.6, -0.6, 0.9, -0.9])
            self._layout(state, group, (group.cx, group.cy), group.formation, rotation + offsets)

    def _layout(
        self,
        state: WorldState,
        group: Group,
        centre: Point,
        formation: Formation,
        rotations: list[float] | np.ndarray | None,
    ) -> None:
        """New goals and facings for every member of `group`, clear of robot and clutter."""
        members = [p for p in state.people if p.id in group.members]
        radius = group_radius(self.cfg, len(members))
        angles = slot_angles(formation, len(members), self.cfg.side_by_side_half_angle)
        current = np.array([(p.x, p.y) for p in members])
        avoid = [(state.robot.x, state.robot.y), *state.clutter]
        rotations = None if rotations is None else np.asarray(rotations, dtype=float)
        slots = assign_slots(centre, radius, angles, current, rotations, avoid)
        for person, (x, y) in zip(members, slots.tolist(), strict=True):
            person.goal = (x, y)
            person.facing = math.atan2(centre[1] - y, centre[0] - x)
        group.cx, group.cy, group.radius, group.formation = centre[0], centre[1], radius, formation
        state.variant = formation

    def _remove_departed(self, state: WorldState) -> None:
        if not self.leaving:
            return
        gone = {
            pid
            for pid, exit_point in self.leaving.items()
            if (p := state.person(pid)) is None or math.dist((p.x, p.y), exit_point) < 0.3
        }
        if gone:
            state.people = [p for p in state.people if p.id not in gone]
            for pid in gone:
                del self.leaving[pid]


def _pick(rng: np.random.Generator, options: tuple[Formation, ...] | list[Formation]) -> Formation:
    return options[int(rng.integers(len(options)))]
