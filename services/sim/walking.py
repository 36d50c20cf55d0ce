"""How simulated people walk and stand: a small social-force model (Helbing & Molnár 1995).

Each person is driven towards a desired velocity with a relaxation time, and
pushed by exponential repulsions from other people, the robot, the walls,
furniture legs (clutter) and the o-spaces of groups they are not part of.
Near a fixed goal the desired speed falls off linearly, so people arrive and
stop instead of orbiting; once standing they turn to their `facing` heading.
A moving goal (a slot in a walking pair) is tracked with its velocity fed
forward, so followers keep formation without lag.

Why not pysocialforce (PySocialForce 1.1.2, the last release, October 2020): it
requires numba and toml (numba alone is a large, version-pinned compiled
dependency), its groups are walking groups held by coherence and gaze forces,
with no standing F-formation or facing, it has no robot agent for people to
avoid, and its obstacles are line segments only. What we need is
a few hundred lines of vectorised numpy: standing groups that face their
o-space centre, people who step away from a robot, a keep-right bias so
head-on meetings resolve, and no randomness at all (determinism lives in the
scenario's one generator).

All arrays are world frame, 2-D vectors as complex numbers (x + iy): positions
in m, velocities in m/s. Complex arithmetic halves the number of numpy calls,
and at ~10 people numpy's per-call overhead is the whole cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.sim.state import Group, Person, RobotState

#: A source this far (in sine of its bearing) to the right still gets passed on its left,
#: and the sidestep's switch from one side to the other is this wide: keep right.
_KEEP_RIGHT = 0.05
_STEER_WIDTH = 0.1


@dataclass(frozen=True)
class WalkingConfig:
    # Helbing & Molnár's relaxation time: how fast a person reaches the velocity they want.
    tau: float = 0.5
    # Within speed*arrive_time of a fixed goal people slow down linearly (about two steps).
    arrive_time: float = 0.6
    # Hard cap on a person's speed: a brisk walk (Helbing's v_max is ~1.3 v0 at v0 1.3 m/s).
    max_speed: float = 1.8
    # Person-person repulsion at contact (m/s²) and its range (m): between Helbing &
    # Molnár 1995 (2.1 m²/s², 0.3 m: soft, people overlap) and Helbing 2000 (25 m/s²,
    # 0.08 m: needs ms steps); firm at contact yet stable at 10 Hz.
    person_strength: float = 5.0
    person_range: float = 0.2
    # People react less to someone behind them (Helbing 2000's anisotropy λ).
    anisotropy: float = 0.35
    # Share of a frontal repulsion turned into a sidestep: head-on meetings resolve.
    side_bias: float = 0.4
    # Members of one group tolerate closer neighbours (personal vs social distance).
    group_scale: float = 0.4
    # Someone standing (in conversation) holds their ground: pushes count this much, so
    # a robot at a conversational 1-1.2 m moves them by centimetres only.
    standing_scale: float = 0.5
    # A robot pushes harder and from further than a person: walkers keep clear of it.
    # At 0.3 m range, bystanders at 1 m/s still walked into a robot that had stopped
    # (11 collision steps in 200 follow episodes); at 0.5 m none did.
    robot_strength: float = 5.0
    robot_range: float = 0.5
    # Nobody walks into the robot: this close to touching it, the part of a walker's
    # velocity towards it is dropped, and they stop short or slide past. Forces alone
    # let a bystander squeezed between a conversation's o-space push and a robot that
    # had braked to 0.06 m/s walk into it (4 collision steps in 1600 follow episodes).
    robot_hold: float = 0.05
    # Walls are hard and short-ranged, so people can still stand near one.
    wall_strength: float = 3.0
    wall_range: float = 0.15
    # Furniture legs: point obstacles of this radius.
    clutter_radius: float = 0.05
    clutter_strength: float = 2.0
    clutter_range: float = 0.2
    # Outsiders keep out of a group's o-space and off its members' ring: the push starts
    # this margin beyond the ring (their own radius added), and walks them round it.
    ospace_strength: float = 4.0
    ospace_range: float = 0.3
    ospace_margin: float = 0.3
    # A ceiling on the summed push (m/s²), so an overlap never launches anyone.
    max_accel: float = 6.0
    # How fast a person turns their body (rad/s), and the speed above which
    # they face where they walk.
    turn_rate: float = 4.0
    heading_speed: float = 0.2

    def __post_init__(self) -> None:
        positive = (
            "tau",
            "arrive_time",
            "max_speed",
            "person_range",
            "robot_range",
            "wall_range",
            "clutter_range",
            "ospace_range",
            "max_accel",
            "turn_rate",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.robot_hold < 0:
            raise ValueError(f"robot_hold must be >= 0, got {self.robot_hold}")
        if not 0.0 <= self.anisotropy <= 1.0:
            raise ValueError(f"anisotropy must be in [0, 1], got {self.anisotropy}")


@dataclass
class Crowd:
    """The people of one step as arrays (built from `Person`s), vectors complex."""

    pos: np.ndarray  # (N,) complex
    vel: np.ndarray  # (N,) complex
    goal: np.ndarray  # (N,) complex; a person without a goal has their own position
    goal_vel: np.ndarray  # (N,) complex
    pull_max: np.ndarray  # (N,) preferred speed; 0 for a person without a goal
    radius: np.ndarray  # (N,)


def crowd_of(people: list[Person]) -> Crowd:
    rows = [
        (
            p.x,
            p.y,
            p.vx,
            p.vy,
            *(p.goal if p.goal is not None else (p.x, p.y)),
            *(p.goal_velocity if p.goal_velocity is not None else (0.0, 0.0)),
            p.speed if p.goal is not None else 0.0,
            p.radius,
        )
        for p in people
    ]
    table = np.array(rows)
    # Rows of (x, y) pairs viewed as complex, transposed so each vector is contiguous.
    vectors = np.ascontiguousarray(table[:, :8]).view(complex).T.copy()
    return Crowd(
        pos=vectors[0],
        vel=vectors[1],
        goal=vectors[2],
        goal_vel=vectors[3],
        pull_max=table[:, 8],
        radius=table[:, 9],
    )


@dataclass
class Sources:
    """Everything that repels each person, as one (N, K) problem.

    Columns: the N people themselves (their positions change every substep),
    then the robot, the clutter legs and the o-space discs, which stay put
    within a step. Per pair: the contact distance over the range, the push at
    contact (strength times a scale: 0 for oneself, less within one's group,
    0 for a disc of one's own group) and 1 / range.
    """

    fixed: np.ndarray  # (K - N,) complex positions of the robot, clutter, discs
    contact_over_reach: np.ndarray  # (N, K)
    amplitude: np.ndarray  # (N, K) m/s²
    inv_reach: np.ndarray  # (K,)
    wall_offset: np.ndarray  # (N, 4), see `_walls`
    lowest: np.ndarray  # (N, 1) the least x and y of each person's centre (their radius)
    highest: np.ndarray  # (N, 2) the greatest x and y
    ospace_base: np.ndarray  # (N, K_discs) the disc columns' contact/range less the disc radius
    robot_hold: np.ndarray  # (N,) centre distance to the robot within which nobody closes in


def sources_of(
    people: list[Person],
    robot_radius: float,
    groups: list[Group],
    clutter: list[tuple[float, float]],
    width: float,
    depth: float,
    cfg: WalkingConfig,
) -> Sources:
    """The step-invariant part of the repulsion problem (positions left to fill)."""
    n, n_clutter, n_discs = len(people), len(clutter), len(groups)
    radius = np.array([p.radius for p in people])
    group = np.array([-1 if p.group is None else p.group for p in people])
    same_group = (group[:, None] == group[None, :]) & (group[:, None] >= 0)
    person_scale = np.where(same_group, cfg.group_scale, 1.0)
    np.fill_diagonal(person_scale, 0.0)
    contact = np.concatenate(
        [
            radius[:, None] + radius[None, :],
            (radius + robot_radius)[:, None],
            np.repeat((radius + cfg.clutter_radius)[:, None], n_clutter, axis=1),
            # An o-space pushes from beyond its members' ring (the disc radius, set per step).
            np.repeat((radius + cfg.ospace_margin)[:, None], n_discs, axis=1),
        ],
        axis=1,
    )
    outsider = np.array([[p.id not in g.members for g in groups] for p in people], dtype=float)
    amplitude = np.concatenate(
        [
            cfg.person_strength * person_scale,
            np.full((n, 1), cfg.robot_strength),
            np.full((n, n_clutter), cfg.clutter_strength),
            cfg.ospace_strength * outsider.reshape(n, n_discs),
        ],
        axis=1,
    )
    inv_reach = 1.0 / np.concatenate(
        [
            np.full(n, cfg.person_range),
            [cfg.robot_range],
            np.full(n_clutter, cfg.clutter_range),
            np.full(n_discs, cfg.ospace_range),
        ]
    )
    # Robot first, then clutter, then discs; robot and discs are filled in per step.
    ospace_base = contact[:, n + 1 + n_clutter :] * (1.0 / cfg.ospace_range)
    fixed = np.array([0j] + [complex(x, y) for x, y in clutter] + [0j] * n_discs)
    walls = wall_offset(radius, width, depth, cfg)
    hold = radius + robot_radius + cfg.robot_hold
    lowest = radius[:, None]
    highest = np.array([width, depth]) - lowest
    return Sources(
        fixed, contact * inv_reach, amplitude, inv_reach, walls, lowest, highest, ospace_base, hold
    )


def desired_velocity(crowd: Crowd, cfg: WalkingConfig) -> np.ndarray:
    """Goal velocity fed forward plus a capped pull towards the goal that fades on arrival.

    Not capped here: the walking speed is capped once, after integration.
    """
    to_goal = crowd.goal - crowd.pos
    dist = np.abs(to_goal) + 1e-12
    pull = np.minimum(crowd.pull_max, dist * (1.0 / cfg.arrive_time))
    return crowd.goal_vel + to_goal * (pull / dist)


def social_acceleration(
    crowd: Crowd,
    sources: Sources,
    width: float,
    depth: float,
    v_des: np.ndarray,
    cfg: WalkingConfig,
) -> np.ndarray:
    """Driving term plus every repulsion, (N,) complex m/s², capped at `max_accel`.

    A source ahead weighs fully, one behind by `anisotropy`; a share
    `side_bias` of a frontal push becomes a sidestep away from it. Someone who
    wants to go slower than `heading_speed` is partly isotropic and, standing,
    feels pushes at `standing_scale`.
    """
    speed_des = np.abs(v_des)
    heading = v_des / np.maximum(speed_des, cfg.heading_speed)
    # 1 for a walker, standing_scale for someone who wants to stay put; folded into the
    # anisotropy weight  resolve * (b + a * ahead).
    resolve = np.minimum(speed_des * (1.0 / cfg.heading_speed), 1.0)
    resolve = resolve * (1.0 - cfg.standing_scale) + cfg.standing_scale
    weight_a = (resolve * (0.5 - 0.5 * cfg.anisotropy))[:, None]
    weight_b = (resolve * (0.5 + 0.5 * cfg.anisotropy))[:, None]
    diff = crowd.pos[:, None] - np.concatenate([crowd.pos, sources.fixed])
    dist = np.abs(diff) + 1e-12
    away = diff / dist
    # An overlap pushes harder still; `max_accel` keeps that from launching anyone.
    push = sources.amplitude * np.exp(sources.contact_over_reach - dist * sources.inv_reach)
    n_discs = sources.ospace_base.shape[1]
    if n_discs:
        # Inside an o-space's ring (someone who just left the group) the push stays at
        # its strength: they are eased out, not thrown out.
        np.minimum(push[:, -n_discs:], cfg.ospace_strength, out=push[:, -n_discs:])
    # Where the source is, seen from the walker: ahead > 0 in front, left > 0 to their left.
    relative = away * -heading.conj()[:, None]
    ahead, left = relative.real, relative.imag
    push *= ahead * weight_a + weight_b
    # Sidestep: away from the side the source is on, to the right when it is dead ahead
    # (keep right, so two walkers meeting head-on agree). +1 steers left.
    side = np.tanh((left + _KEEP_RIGHT) * (-1.0 / _STEER_WIDTH))
    steer = (push * np.maximum(ahead, 0.0) * side).sum(axis=1)
    acc = (push * away).sum(axis=1) + (1j * cfg.side_bias) * heading * steer
    acc += (v_des - crowd.vel) * (1.0 / cfg.tau)
    acc += _walls(crowd.pos, sources.wall_offset, cfg)
    return _cap(acc, cfg.max_accel)


def wall_offset(radius: np.ndarray, width: float, depth: float, cfg: WalkingConfig) -> np.ndarray:
    """(N, 4) exponent offsets of the four wall pushes (see `_walls`)."""
    inv = 1.0 / cfg.wall_range
    log_strength = math.log(cfg.wall_strength) if cfg.wall_strength > 0 else -math.inf
    r = radius[:, None]
    return np.concatenate([r + [0.0, 0.0], r - [width, depth]], axis=1) * inv + log_strength


def _walls(pos: np.ndarray, offset: np.ndarray, cfg: WalkingConfig) -> np.ndarray:
    """Pushes from the four walls, strength * exp(-clearance / range) each (complex, m/s²).

    The clearance to the west and south walls is (x, y) - r, to the east and
    north (width, depth) - r - (x, y); `offset` holds the constant part.
    People are clamped inside the room, so the exponent never goes positive.
    """
    xy = pos.view(float).reshape(-1, 2)
    push = np.exp(np.concatenate([xy, -xy], axis=1) * (-1.0 / cfg.wall_range) + offset)
    return (push[:, :2] - push[:, 2:]).view(complex)[:, 0]


def _cap(vectors: np.ndarray, limit: float) -> np.ndarray:
    return vectors * np.minimum(1.0, limit / (np.abs(vectors) + 1e-12))


def _hold_off(pos: np.ndarray, vel: np.ndarray, sources: Sources, dt: float) -> np.ndarray:
    """`vel`, its part towards the robot cut so that nobody ends the step closer than
    `robot_hold` (they stop short, or keep only the part of their walk that slides past)."""
    rel = pos - sources.fixed[0]
    dist = np.abs(rel) + 1e-12
    closing = -(vel * rel.conj()).real / dist  # speed towards the robot, m/s
    allowed = np.maximum(dist - sources.robot_hold, 0.0) * (1.0 / dt)
    over = closing - allowed
    if not (over > 0.0).any():
        return vel
    return vel + np.maximum(over, 0.0) * (rel / dist)


def integrate(
    crowd: Crowd,
    sources: Sources,
    width: float,
    depth: float,
    cfg: WalkingConfig,
    dt: float,
    hold: bool = True,
) -> None:
    """One semi-implicit Euler step of `dt`; people stay inside the walls and, with
    `hold` (False when nobody can get near the robot this step), off the robot."""
    acc = social_acceleration(crowd, sources, width, depth, desired_velocity(crowd, cfg), cfg)
    vel = _cap(crowd.vel + acc * dt, cfg.max_speed)
    if hold:
        vel = _hold_off(crowd.pos, vel, sources, dt)
    pos = crowd.pos + vel * dt
    xy = pos.view(float).reshape(-1, 2)
    inside = np.minimum(np.maximum(xy, sources.lowest), sources.highest)
    clamped = inside != xy
    if clamped.any():
        # Against a wall the normal velocity is lost, as it would be.
        vel.view(float).reshape(-1, 2)[clamped] = 0.0
        pos = inside.view(complex)[:, 0]
    crowd.pos, crowd.vel = pos, vel


class SocialForce:
    """The walking model of one episode; caches what only changes with who is where.

    The repulsion problem's shape (who is in which group, the clutter) is
    rebuilt only when it changes, which is rare; positions are read each step.
    """

    def __init__(self, config: WalkingConfig | None = None) -> None:
        self.config = config if config is not None else WalkingConfig()
        self._key: tuple[object, ...] | None = None
        self._sources: Sources | None = None
        self._radii: tuple[float, ...] | None = None

    def step(
        self,
        people: list[Person],
        robot: RobotState,
        groups: list[Group],
        clutter: list[tuple[float, float]],
        width: float,
        depth: float,
        dt: float,
        substeps: int = 1,
    ) -> None:
        """Advance `people` (in place) by `dt`, in `substeps` force evaluations."""
        if not people:
            return
        cfg = self.config
        sources = self._sources_for(people, robot, groups, clutter, width, depth)
        n_discs = len(groups)
        sources.fixed[0] = complex(robot.x, robot.y)
        if n_discs:
            sources.fixed[-n_discs:] = [complex(g.cx, g.cy) for g in groups]
            radii = tuple(g.radius for g in groups)
            if radii != self._radii:
                sources.contact_over_reach[:, -n_discs:] = (
                    np.array(radii) * sources.inv_reach[-n_discs:] + sources.ospace_base
                )
                self._radii = radii
        crowd = crowd_of(people)
        h = dt / substeps
        # Mostly nobody is within a step's walk of the robot: skip the hold-off then.
        reach = np.abs(crowd.pos - sources.fixed[0]) - sources.robot_hold
        hold = bool((reach < cfg.max_speed * dt).any())
        for _ in range(substeps):
            integrate(crowd, sources, width, depth, cfg, h, hold)
        max_turn = cfg.turn_rate * dt
        moving = cfg.heading_speed
        for person, z, v in zip(people, crowd.pos.tolist(), crowd.vel.tolist(), strict=True):
            person.x, person.y, person.vx, person.vy = z.real, z.imag, v.real, v.imag
            if abs(v) > moving:
                want = math.atan2(v.imag, v.real)
            elif person.facing is not None:
                want = person.facing
            else:
                continue
            # Turn the short way, at most max_turn this step.
            error = math.remainder(want - person.theta, math.tau)
            turn = error if -max_turn <= error <= max_turn else math.copysign(max_turn, error)
            person.theta = math.remainder(person.theta + turn, math.tau)

    def _sources_for(
        self,
        people: list[Person],
        robot: RobotState,
        groups: list[Group],
        clutter: list[tuple[float, float]],
        width: float,
        depth: float,
    ) -> Sources:
        key = (
            tuple((p.id, p.group, p.radius) for p in people),
            tuple((g.id, tuple(g.members)) for g in groups),
            tuple(clutter),
            robot.radius,
            width,
            depth,
        )
        if key != self._key or self._sources is None:
            self._radii = None
            self._sources = sources_of(
                people, robot.radius, groups, clutter, width, depth, self.config
            )
            self._key = key
        return self._sources


def step_people(
    people: list[Person],
    robot: RobotState,
    groups: list[Group],
    clutter: list[tuple[float, float]],
    width: float,
    depth: float,
    dt: float,
    cfg: WalkingConfig,
    substeps: int = 1,
) -> None:
    """One-off `SocialForce(cfg).step(...)`: no caching across calls."""
    SocialForce(cfg).step(people, robot, groups, clutter, width, depth, dt, substeps)
