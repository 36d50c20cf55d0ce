"""The world step and the walking model: determinism, robot limits, walls, social force."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sim.state import Person, RobotState, WorldState
from services.sim.walking import SocialForce, WalkingConfig
from services.sim.world import (
    RobotLimits,
    World,
    WorldConfig,
    advance_robot,
)
from telesocial.config import ConfigError, from_dict, with_overrides
from telesocial.robot import ramp

LIMITS = RobotLimits()
DT = WorldConfig().dt
EPS = 1e-9


def snapshot(state: WorldState) -> dict:
    return dataclasses.asdict(state)


def random_commands(seed: int, n: int) -> np.ndarray:
    """Commands well outside the limits too, changing abruptly."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-1.0, 1.5, n), rng.uniform(-3.0, 3.0, n)], axis=1)


def run(world: World, commands: np.ndarray) -> list[dict]:
    return [snapshot(world.step(float(v), float(w))) for v, w in commands]


@pytest.mark.parametrize("task", ["group", "follow", "approach"])
def test_same_seed_gives_identical_trajectories(task: str) -> None:
    commands = random_commands(7, 150)
    a = run(World(task, seed=11), commands)
    b = run(World(task, seed=11), commands)
    assert a == b
    c = run(World(task, seed=12), commands)
    assert a != c


def test_reset_draws_from_seed_and_episode() -> None:
    world = World("group", seed=3)
    first = snapshot(world.reset(seed=5, episode=2))
    run(world, random_commands(1, 30))
    again = snapshot(world.reset(seed=5, episode=2))
    assert first == again
    assert again["episode"] == 2 and again["t"] == 0.0 and again["collisions"] == 0
    assert snapshot(world.reset(seed=5, episode=3)) != first
    # seed None keeps the last seed.
    assert snapshot(world.reset(episode=2)) == first


def test_robot_obeys_velocity_and_acceleration_limits() -> None:
    config = WorldConfig()
    world = World("group", config, seed=2)
    r = config.robot.radius
    v_old, w_old = 0.0, 0.0
    for v_cmd, w_cmd in random_commands(3, 1500):
        robot = world.step(float(v_cmd), float(w_cmd)).robot
        assert LIMITS.v_min - EPS <= robot.v <= LIMITS.v_max + EPS
        assert abs(robot.omega) <= LIMITS.omega_max + EPS
        assert abs(robot.omega - w_old) <= LIMITS.alpha * DT + EPS
        at_wall = min(robot.x - r, robot.y - r, config.width - r - robot.x) < EPS or (
            config.depth - r - robot.y < EPS
        )
        if not at_wall:
            dv = robot.v - v_old
            speeding_up = abs(robot.v) > abs(v_old) and robot.v * v_old >= 0
            bound = LIMITS.accel if speeding_up else LIMITS.decel
            assert abs(dv) <= bound * DT + EPS
        v_old, w_old = robot.v, robot.omega


@settings(max_examples=300, deadline=None)
@given(
    current=st.floats(-0.2, 0.6),
    target=st.floats(-0.2, 0.6),
)
def test_ramp_reaches_towards_target_within_bounds(current: float, target: float) -> None:
    new = ramp(current, target, LIMITS.accel, LIMITS.decel, DT)
    # Never past the target, never faster than the larger rate allows.
    assert min(current, target) - EPS <= new <= max(current, target) + EPS
    assert abs(new - current) <= LIMITS.decel * DT + EPS
    if abs(new) > abs(current) and new * current >= 0:
        assert abs(new - current) <= LIMITS.accel * DT + EPS
    if current * target < 0:
        # Through zero: brake at decel first, so never more than decel*dt of braking.
        assert abs(new) <= max(abs(current), LIMITS.accel * DT) + EPS


def test_constant_command_drives_an_exact_arc() -> None:
    robot = RobotState(x=5.0, y=5.0, theta=0.3, v=0.4, omega=0.8)
    points = []
    for _ in range(40):
        advance_robot(robot, 0.4, 0.8, LIMITS, DT, 100.0, 100.0)
        points.append((robot.x, robot.y))
    # Centre of the circle: left of the start heading at radius v/omega.
    radius = 0.4 / 0.8
    cx, cy = 5.0 - radius * math.sin(0.3), 5.0 + radius * math.cos(0.3)
    for x, y in points:
        assert math.hypot(x - cx, y - cy) == pytest.approx(radius, abs=1e-9)


def test_robot_stays_in_the_room_and_stops_at_walls() -> None:
    config = WorldConfig()
    world = World("follow", config, seed=4)
    r = config.robot.radius
    rng = np.random.default_rng(0)
    touched = 0
    for _ in range(1200):
        robot = world.step(0.6, float(rng.uniform(-0.3, 0.3))).robot
        assert r - EPS <= robot.x <= config.width - r + EPS
        assert r - EPS <= robot.y <= config.depth - r + EPS
        touched += robot.v == 0.0
    assert touched > 0, "two minutes at full speed should meet a wall"


def test_non_finite_commands_are_refused() -> None:
    world = World("group")
    with pytest.raises(ValueError, match="non-finite"):
        world.step(math.nan, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        world.step(0.0, math.inf)


def test_unknown_task_names_the_known_ones() -> None:
    with pytest.raises(
        ValueError, match=r"unknown task 'dance' \(known: approach, follow, group\)"
    ):
        World("dance")  # type: ignore[arg-type]


def test_config_overrides_and_errors() -> None:
    config = from_dict(
        WorldConfig, {"dt": 0.05, "robot": {"v_max": 0.5}, "group": {"others": [1, 2]}}
    )
    assert config.dt == 0.05 and config.robot.v_max == 0.5 and config.group.others == (1, 2)
    assert with_overrides(config, {"walking": {"tau": 0.4}}).walking.tau == 0.4
    with pytest.raises(ConfigError, match=r"robot\.vmax"):
        from_dict(WorldConfig, {"robot": {"vmax": 1.0}})
    with pytest.raises(ConfigError, match=r"v_min <= 0"):
        from_dict(WorldConfig, {"robot": {"v_min": 0.1}})
    with pytest.raises(ConfigError, match="others"):
        from_dict(WorldConfig, {"group": {"others": [0, 7]}})


def test_group_and_follow_episodes_last_their_duration() -> None:
    for task in ("group", "follow"):
        world = World(task, seed=1)
        steps = 0
        while not world.done:
            world.step(0.0, 0.0)
            steps += 1
        assert steps == 600
        assert world.seconds == pytest.approx(60.0)


def test_collisions_are_flagged_and_counted() -> None:
    world = World("approach", seed=0)
    state = world.state
    target = state.person(state.target_id)
    assert target is not None
    state.robot.theta = math.atan2(target.y - state.robot.y, target.x - state.robot.x)
    flagged = []
    for _ in range(200):
        flagged.append(world.step(0.6, 0.0).collision)
    assert any(flagged)
    assert world.collisions == sum(flagged) == state.collisions
    # Backing off clears the flag.
    for _ in range(30):
        world.step(-0.2, 0.0)
    assert not world.state.collision


def test_approach_ends_after_going_and_returning() -> None:
    world = World("approach", seed=5)
    state = world.state
    target = state.person(state.target_id)
    assert target is not None and state.start is not None
    world.step(0.0, 0.0)
    assert not world.done
    # Put the robot beside the target, then back home: the scenario notices both legs.
    state.robot.x = target.x + 1.2 * math.cos(target.theta)
    state.robot.y = target.y + 1.2 * math.sin(target.theta)
    world.step(0.0, 0.0)
    assert not world.done
    state.robot.x, state.robot.y = state.start[0], state.start[1]
    world.step(0.0, 0.0)
    assert world.done


# --- the walking model ----------------------------------------------------------------


def walker(pid: int, start: tuple[float, float], goal: tuple[float, float]) -> Person:
    return Person(id=pid, x=start[0], y=start[1], role="walker", goal=goal, speed=1.2)


def walk(
    people: list[Person], robot: RobotState, seconds: float, config: WalkingConfig | None = None
) -> list[list[tuple[float, float]]]:
    model = SocialForce(config)
    track = []
    for _ in range(round(seconds / DT)):
        model.step(people, robot, [], [], 10.0, 10.0, DT)
        track.append([(p.x, p.y) for p in people])
    return track


def test_people_walk_round_a_parked_robot() -> None:
    robot = RobotState(x=5.0, y=5.0, theta=0.0)
    person = walker(0, (1.0, 5.0), (9.0, 5.0))
    track = walk([person], robot, 20.0)
    closest = min(math.dist(p[0], (robot.x, robot.y)) for p in track)
    assert closest > robot.radius + person.radius
    assert math.dist((person.x, person.y), (9.0, 5.0)) < 0.1
    # They went round it, not through it: the path bulged off the straight line.
    assert max(abs(p[0][1] - 5.0) for p in track) > 0.3


def test_nobody_walks_into_a_parked_robot_even_unrepelled() -> None:
    # With the robot's push off, only the hold-off stands between a walker aimed
    # (almost) through it and an overlap: they stop short, slide past, and arrive.
    robot = RobotState(x=5.0, y=5.0, theta=0.0)
    person = walker(0, (5.0, 8.0), (5.15, 2.0))
    config = WalkingConfig(robot_strength=0.0, robot_hold=0.05)
    track = walk([person], robot, 20.0, config)
    closest = min(math.dist(p[0], (robot.x, robot.y)) for p in track)
    assert closest >= robot.radius + person.radius + config.robot_hold - 1e-9
    assert math.dist((person.x, person.y), (5.15, 2.0)) < 0.1


def test_head_on_walkers_pass_each_other() -> None:
    a, b = walker(0, (1.0, 5.0), (9.0, 5.0)), walker(1, (9.0, 5.0), (1.0, 5.0))
    robot = RobotState(x=0.5, y=0.5, theta=0.0)
    track = walk([a, b], robot, 20.0)
    assert min(math.dist(*step) for step in track) > 0.4
    assert math.dist((a.x, a.y), (9.0, 5.0)) < 0.1
    assert math.dist((b.x, b.y), (1.0, 5.0)) < 0.1


def test_standing_people_turn_to_face_and_stop() -> None:
    person = Person(id=0, x=3.0, y=3.0, theta=0.0, goal=(4.0, 3.0), facing=math.pi / 2, speed=1.0)
    walk([person], RobotState(x=8.0, y=8.0, theta=0.0), 6.0)
    assert math.dist((person.x, person.y), (4.0, 3.0)) < 0.02
    assert math.hypot(person.vx, person.vy) < 0.02
    assert person.theta == pytest.approx(math.pi / 2, abs=1e-6)


def test_walls_keep_people_in() -> None:
    person = walker(0, (5.0, 5.0), (12.0, 5.0))  # a goal outside the room
    track = walk([person], RobotState(x=1.0, y=1.0, theta=0.0), 10.0)
    assert all(p[0][0] <= 10.0 - person.radius + EPS for p in track)


@pytest.mark.parametrize("task", ["group", "follow"])
def test_people_do_not_overlap_much(task: str) -> None:
    for seed in range(4):
        world = World(task, seed=seed)
        closest = math.inf
        while not world.done:
            state = world.step(0.0, 0.0)
            for a, b in itertools.combinations(state.people, 2):
                closest = min(closest, math.hypot(a.x - b.x, a.y - b.y))
        assert closest > 0.3, f"seed {seed}: two people {closest:.2f} m apart"


def test_state_is_updated_in_place() -> None:
    world = World("group", seed=0)
    before = copy.deepcopy(world.state)
    assert world.step(0.1, 0.0) is world.state
    assert world.state.t == pytest.approx(DT) and before.t == 0.0
