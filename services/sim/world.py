"""The simulated world step: a telepresence base among scripted, walking people.

`World` owns one episode's `WorldState`. Each `step(v, ω)` advances it by
`dt`: the command is clamped to the base's limits and acceleration limits,
the unicycle is integrated exactly (an arc), the robot is kept inside the
walls, the scenario script updates people's goals, people walk (social force,
`services.sim.walking`), and robot-person disc overlaps are counted.

Everything random comes from one `numpy.random.Generator` seeded from
(seed, episode), so the same seed gives bit-identical states.

The state is updated in place: `step` returns the same object each time.
Copy it (`copy.deepcopy`) to keep a history.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from services.sim.scenarios import (
    ApproachConfig,
    ClutterConfig,
    FollowConfig,
    GroupConfig,
    Room,
    Scenario,
    make_scenario,
)
from services.sim.state import TASKS, RobotState, Task, WorldState
from services.sim.walking import SocialForce, WalkingConfig
from telesocial.robot import RobotLimits

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeConfig:
    """Episode length per task, in seconds."""

    # A conversation long enough for several joins, leaves and re-forms.
    group: float = 60.0
    # A walk with several turns, stops and formation changes.
    follow: float = 60.0
    # A cap only: the episode ends when the robot has gone to the target and come back.
    approach: float = 90.0

    def __post_init__(self) -> None:
        for task in TASKS:
            if getattr(self, task) <= 0:
                raise ValueError(f"{task} must be positive, got {getattr(self, task)}")


@dataclass(frozen=True)
class WorldConfig:
    # A 10 x 10 m room, walls all round: space for a group, a walk and bystanders.
    width: float = 10.0
    depth: float = 10.0
    # 10 Hz, the control rate of the papers' robots.
    dt: float = 0.1
    # Force evaluations per step for the walking model: 10 Hz is stable at these stiffnesses.
    substeps: int = 1
    # Shoulder half-width of an adult, as a disc.
    person_radius: float = 0.25
    robot: RobotLimits = field(default_factory=RobotLimits)
    walking: WalkingConfig = field(default_factory=WalkingConfig)
    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    group: GroupConfig = field(default_factory=GroupConfig)
    follow: FollowConfig = field(default_factory=FollowConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    duration: EpisodeConfig = field(default_factory=EpisodeConfig)

    def __post_init__(self) -> None:
        if self.width < 3 or self.depth < 3:
            raise ValueError(f"the room must be at least 3 x 3 m, got {self.width} x {self.depth}")
        if self.dt <= 0 or self.substeps < 1 or self.person_radius <= 0:
            raise ValueError("dt and person_radius must be positive and substeps at least 1")

    def room(self) -> Room:
        """The part of this config every scenario reads."""
        return Room(self.width, self.depth, self.dt, self.person_radius, self.robot, self.clutter)


class World:
    """One task's simulated world; `reset` starts an episode, `step` advances it."""

    def __init__(self, task: Task, config: WorldConfig | None = None, seed: int = 0) -> None:
        self.task = task
        self.config = config if config is not None else WorldConfig()
        self.seed = seed
        make_scenario(task)  # fail early, naming the known tasks
        self._steps = 0
        self.reset(seed)

    def reset(self, seed: int | None = None, episode: int = 0) -> WorldState:
        """A fresh episode drawn from (seed, episode); `seed` None keeps the last one."""
        if seed is not None:
            self.seed = seed
        if self.seed < 0 or episode < 0:
            raise ValueError(f"seed and episode must be non-negative, got {self.seed}, {episode}")
        self._rng = np.random.default_rng(np.random.SeedSequence([self.seed, episode]))
        self._scenario: Scenario = make_scenario(self.task)
        self._walking = SocialForce(self.config.walking)
        own = getattr(self.config, self.task)  # the task's config: config.group, ...
        self._state = self._scenario.reset(self._rng, self.config.room(), own)
        self._state.episode = episode
        self._state.t = 0.0
        self._state.collision = False
        self._state.collisions = 0
        self._steps = 0
        log.debug("episode %d of %s (seed %d): %s", episode, self.task, self.seed, self.variant)
        return self._state

    @property
    def state(self) -> WorldState:
        return self._state

    @property
    def scenario(self) -> Scenario:
        return self._scenario

    @property
    def seconds(self) -> float:
        """Sim time since the episode began."""
        return self._state.t

    @property
    def collisions(self) -> int:
        return self._state.collisions

    @property
    def variant(self) -> str:
        return self._state.variant

    @property
    def duration(self) -> float:
        return float(getattr(self.config.duration, self.task))

    @property
    def done(self) -> bool:
        """The episode is over: its duration ran out or its scenario ended it."""
        return self._state.t >= self.duration - 1e-9 or self._scenario.done(self._state)

    def step(self, v_cmd: float, omega_cmd: float) -> WorldState:
        """Advance one `dt` under the command (v m/s, ω rad/s)."""
        if not (math.isfinite(v_cmd) and math.isfinite(omega_cmd)):
            raise ValueError(f"non-finite command v={v_cmd!r} omega={omega_cmd!r}")
        cfg, state = self.config, self._state
        advance_robot(state.robot, v_cmd, omega_cmd, cfg.robot, cfg.dt, cfg.width, cfg.depth)
        self._steps += 1
        # Time from the step count, so that it never drifts by accumulated rounding.
        state.t = self._steps * cfg.dt
        self._scenario.update(state, cfg.dt, self._rng)
        if self._scenario.moves_people:
            self._walking.step(
                state.people,
                state.robot,
                state.groups,
                state.clutter,
                cfg.width,
                cfg.depth,
                cfg.dt,
                cfg.substeps,
            )
        state.collision = collides(state)
        state.collisions += int(state.collision)
        return state


def collides(state: WorldState) -> bool:
    """Whether the robot's disc overlaps anyone's."""
    robot = state.robot
    return any(
        (p.x - robot.x) ** 2 + (p.y - robot.y) ** 2 < (p.radius + robot.radius) ** 2
        for p in state.people
    )


def advance_robot(
    robot: RobotState,
    v_cmd: float,
    omega_cmd: float,
    limits: RobotLimits,
    dt: float,
    width: float,
    depth: float,
) -> None:
    """Clamp, rate-limit and integrate one step of the unicycle (in place)."""
    v_target, w_target = limits.clamp(v_cmd, omega_cmd)
    v, omega = limits.ramp(robot.v, robot.omega, v_target, w_target, dt)
    theta = robot.theta
    if abs(omega) > 1e-9:
        # Exact arc of constant (v, ω) over the step.
        theta_new = theta + omega * dt
        x = robot.x + v / omega * (math.sin(theta_new) - math.sin(theta))
        y = robot.y - v / omega * (math.cos(theta_new) - math.cos(theta))
    else:
        theta_new = theta
        x = robot.x + v * dt * math.cos(theta)
        y = robot.y + v * dt * math.sin(theta)
    r = robot.radius
    x_in, y_in = min(width - r, max(r, x)), min(depth - r, max(r, y))
    if (x_in, y_in) != (x, y):
        # A wall stops the base dead where it touches: odometry sees v = 0.
        v = 0.0
    robot.x, robot.y, robot.theta = x_in, y_in, math.remainder(theta_new, 2 * math.pi)
    robot.v, robot.omega = v, omega
