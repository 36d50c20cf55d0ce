"""The pilot's brake (services/sim/expert/control.py) and how it agrees with the planner.

The follower used to crawl for seconds beside furniture legs: its heading planner passed
a leg at a clearance the brake, keeping a person's margin, would not let it drive at.
And a brake that swept only the straight line ahead let a fast turn swing the robot into
the leg beside it. These tests pin both down.
"""

from __future__ import annotations

import math

import pytest

from evaluation.expert_quality import touches_furniture
from services.sim.expert import PilotConfig
from services.sim.expert.behaviour import other_keepouts
from services.sim.expert.control import brake_for_obstacles, free_along_arc
from services.sim.expert.navigator import CLUTTER_RADIUS, View, clear_of_furniture
from services.sim.state import Person, RobotState, WorldState

CFG = PilotConfig()
ROOM = (10.0, 10.0)


def _state(clutter: list[tuple[float, float]], people: list[Person] | None = None) -> WorldState:
    robot = RobotState(x=5.0, y=5.0, theta=0.0)
    return WorldState(t=0.0, robot=robot, people=people or [], clutter=clutter)


def _brake(state: WorldState, v: float, omega: float = 0.0, lag: float = 0.1) -> float:
    view = View.of(state, CFG)
    r = state.robot
    pose = (r.x, r.y, r.theta)
    return brake_for_obstacles(v, pose, r.radius, view.obstacles, ROOM, CFG, lag, omega)


def test_straight_arc_is_the_straight_sweep() -> None:
    # A point 1 m ahead, 0.1 m to the side, kept 0.4 m from: sqrt(0.4² - 0.1²) short of it.
    straight = 1.0 - math.sqrt(0.4**2 - 0.1**2)
    assert free_along_arc(1.0, 0.1, 0.0, 0.4) == pytest.approx(straight)
    assert free_along_arc(1.0, 0.1, 0.01, 0.4) == pytest.approx(straight, abs=2e-3)
    assert free_along_arc(1.0, 0.1, -0.01, 0.4) == pytest.approx(straight, abs=2e-3)
    assert free_along_arc(-1.0, 0.0, 0.0, 0.4) == math.inf  # behind


def test_a_turn_reaches_what_is_beside_and_not_what_is_on_the_other_side() -> None:
    # 0.3 m ahead and 0.6 m to the left: outside the straight sweep of a 0.4 m body.
    assert free_along_arc(0.3, 0.6, 0.0, 0.4) == math.inf
    left = free_along_arc(0.3, 0.6, 1.5, 0.4)
    assert 0.0 < left < 1.0
    assert free_along_arc(0.3, 0.6, -1.5, 0.4) == math.inf
    # Mirrored: the same point on the right is reached by the right turn, as far.
    assert free_along_arc(0.3, -0.6, -1.5, 0.4) == pytest.approx(left)
    # Turning round the point itself never comes near it.
    assert free_along_arc(0.0, 0.5, 2.0, 0.4) == math.inf


def test_the_brake_holds_a_fast_turn_into_a_leg_beside_it() -> None:
    # A leg ahead-left, off the straight sweep; the robot at 0.9 m/s turning left into it.
    state = _state([(5.3, 5.42)])
    assert _brake(state, 0.9, omega=0.0) == pytest.approx(0.9)
    assert _brake(state, 0.9, omega=1.2) < 0.6
    assert _brake(state, 0.9, omega=-1.2) == pytest.approx(0.9)


def test_reversing_checks_the_arc_behind() -> None:
    # Backing and turning left swings the tail to the right: a leg behind-right is in the way.
    state = _state([(4.7, 4.4)])
    assert _brake(state, -1.0, omega=0.0) == pytest.approx(-1.0)
    assert _brake(state, -1.0, omega=5.0) > -0.8
    assert _brake(state, -1.0, omega=-5.0) == pytest.approx(-1.0)


def test_a_pass_at_the_planners_hard_clearance_is_not_braked() -> None:
    """The planner's least clearance is outside the brake's margin, leg or person: what it
    chooses, the robot drives at speed."""
    leg_hard = View.of(_state([(9.0, 9.0)]), CFG).furniture[0].hard
    state = _state([(5.6, 5.0 + leg_hard)])
    assert _brake(state, 0.8) == pytest.approx(0.8)
    # A person keeps the larger margin: a leg's clearance (body to body) is too close.
    standing = Person(id=1, x=5.6, y=5.0 + leg_hard + 0.25 - CLUTTER_RADIUS)
    assert _brake(_state([], [standing]), 0.8) < 0.7
    state = _state([], [Person(id=1, x=9.0, y=9.0)])
    person_hard = other_keepouts(state, View.of(state, CFG), set(), CFG)[0].hard
    passing = Person(id=1, x=5.6, y=5.0 + person_hard)
    assert _brake(_state([], [passing]), 0.8) == pytest.approx(0.8)


def test_the_navigator_steers_off_a_leg_it_cut_too_close_to() -> None:
    # Inside the planner's clearance of a leg, with the next waypoint just past it.
    state = _state([(5.3, 5.25)])
    view = View.of(state, CFG)
    aim = clear_of_furniture(view.pose, (7.0, 5.5), view)
    assert aim != (7.0, 5.5)
    assert math.dist(aim, (5.0, 5.0)) == pytest.approx(math.dist((7.0, 5.5), (5.0, 5.0)))
    # Turned away from the leg (to the right), not through it.
    assert math.atan2(aim[1] - 5.0, aim[0] - 5.0) < math.atan2(0.5, 2.0)
    # With the leg out of the way the waypoint stands.
    far = View.of(_state([(5.0, 8.0)]), CFG)
    assert clear_of_furniture(far.pose, (7.0, 5.5), far) == (7.0, 5.5)


def test_touching_a_leg_is_counted() -> None:
    reach = RobotState(x=0, y=0, theta=0).radius + CLUTTER_RADIUS
    assert touches_furniture(_state([(5.0 + reach - 0.01, 5.0)]))
    assert not touches_furniture(_state([(5.0 + reach + 0.01, 5.0)]))


def test_someone_crossing_close_in_front_is_braked_for() -> None:
    # Follow seed 249, episode 42: a bystander 1 cm off the robot's front-left, walking
    # on ahead of it (0.25 m/s along its heading) but across its front (0.5 m/s to its
    # right). Credited with walking away ahead, the robot drove on at 0.14 m/s into them.
    robot_radius, radius = 0.3, 0.25
    bearing = math.atan2(0.22, 0.515)
    d = robot_radius + radius + 0.01
    walker = Person(
        id=1, x=5.0 + d * math.cos(bearing), y=5.0 + d * math.sin(bearing), vx=0.25, vy=-0.5
    )
    state = _state([], [walker])
    v = _brake(state, 0.14, omega=-0.18)
    # What it may still drive at closes the gap no faster than they open it.
    opening = walker.vx * math.cos(bearing) + walker.vy * math.sin(bearing)
    assert v * math.cos(bearing) <= max(opening, 0.0) + 0.05
    # Walking away straight ahead instead, the same gap is room to follow into.
    ahead = Person(id=1, x=5.0 + d, y=5.0, vx=0.8, vy=0.0)
    assert _brake(_state([], [ahead]), 0.14) == pytest.approx(0.14)
