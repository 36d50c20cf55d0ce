"""The expert pilot: its geometry and controllers on hand-built states, its human
imperfections, Wizard-of-Oz mode, and closed-loop episodes with the real world."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from evaluation.expert_quality import run_episode, summarise
from services.sim.expert import WIZARD_ACTIONS, ExpertPilot, PilotConfig
from services.sim.expert.control import PoseController
from services.sim.expert.follow import FollowBehaviour
from services.sim.expert.geometry import (
    OSpace,
    RingRules,
    best_ring_spot,
    cuts,
    estimate_ospace,
    plan_path,
    ring_radii,
    ring_radius_at,
)
from services.sim.expert.human import JoystickHand
from services.sim.expert.navigator import Navigator, View
from services.sim.state import Group, Person, RobotState, WorldState, wrap_angle
from services.sim.world import RobotLimits, advance_robot
from telesocial.config import ConfigError, from_dict, with_overrides
from tests.helpers import LOADED

BOUNDS = (0.5, 0.5, 9.5, 9.5)
RULES = RingRules(
    social_distance=1.3,
    max_ring_offset=1.2,
    ring_offset_cost=0.5,
    travel_cost=0.0,
    bounds=BOUNDS,
    clutter_distance=0.5,
)


def on_circle(
    centre: tuple[float, float], radius: float, degrees: list[float], first_id: int = 0
) -> list[Person]:
    """People standing on a circle, facing its centre; the first is the target."""
    people = []
    for k, deg in enumerate(degrees):
        a = math.radians(deg)
        people.append(
            Person(
                id=first_id + k,
                x=centre[0] + radius * math.cos(a),
                y=centre[1] + radius * math.sin(a),
                theta=a + math.pi,
                role="target" if k == 0 else "member",
                group=0,
            )
        )
    return people


def group_state(people: list[Person], robot: RobotState, **kw: object) -> WorldState:
    """A group-task state. The group's own centre is deliberately wrong: the pilot must
    estimate the o-space from the people, not read it."""
    members = [p.id for p in people if p.group == 0]
    group = Group(id=0, cx=-50.0, cy=-50.0, radius=9.0, formation="circle", members=members)
    return WorldState(t=0.0, robot=robot, people=people, groups=[group], target_id=0, **kw)


def drive(pilot: ExpertPilot, state: WorldState, seconds: float, trail: list | None = None) -> list:
    """Closed loop of the pilot and the base's own dynamics; people stand still. The
    robot's positions go to `trail`, if given."""
    limits = RobotLimits()
    actions = []
    for _ in range(round(seconds / 0.1)):
        action = pilot.act(state)
        actions.append(action)
        advance_robot(state.robot, action.v, action.omega, limits, 0.1, state.width, state.depth)
        state.t = round(state.t + 0.1, 6)
        if trail is not None:
            trail.append((state.robot.x, state.robot.y))
    return actions


# --- geometry ---------------------------------------------------------------


def test_ospace_is_where_facings_meet() -> None:
    people = on_circle((4.0, 5.0), 1.0, [0, 90, 180])
    space = estimate_ospace([(p.x, p.y) for p in people], [p.theta for p in people], 0.65)
    # Within a centimetre: the weak pull towards the members' votes biases it a little.
    assert (space.cx, space.cy) == pytest.approx((4.0, 5.0), abs=0.01)
    assert space.radius == pytest.approx(1.0, abs=0.01)


def test_ospace_of_a_pair_and_of_one_person() -> None:
    pair = on_circle((2.0, 3.0), 0.6, [30, 210])  # vis-à-vis: collinear rays
    space = estimate_ospace([(p.x, p.y) for p in pair], [p.theta for p in pair], 0.65)
    assert (space.cx, space.cy) == pytest.approx((2.0, 3.0), abs=1e-9)
    alone = estimate_ospace([(1.0, 1.0)], [0.0], 0.65)
    assert (alone.cx, alone.cy, alone.radius) == pytest.approx((1.65, 1.0, 0.65))


def test_ospace_estimate_tolerates_sloppy_facings() -> None:
    rng = np.random.default_rng(1)
    people = on_circle((5.0, 5.0), 1.0, [0, 72, 144, 216])
    headings = [p.theta + rng.normal(0, math.radians(8)) for p in people]
    space = estimate_ospace([(p.x, p.y) for p in people], headings, 0.65)
    assert math.dist((space.cx, space.cy), (5.0, 5.0)) < 0.15


def test_ring_spot_is_in_the_largest_gap_at_social_distance_facing_in() -> None:
    people = on_circle((5.0, 5.0), 1.0, [0, 90, 180])
    space = OSpace(5.0, 5.0, 1.0)
    xy = np.array([(p.x, p.y) for p in people])
    angles = np.arctan2(xy[:, 1] - 5.0, xy[:, 0] - 5.0)
    spot = best_ring_spot(space, angles, xy, np.empty((0, 2)), (5.0, 1.0), RULES, math.radians(5))
    assert spot is not None
    # The gap runs from 180° to 360°: its middle is 270°.
    assert math.degrees(math.atan2(spot.y - 5.0, spot.x - 5.0)) == pytest.approx(-90, abs=5)
    assert min(math.dist((spot.x, spot.y), (p.x, p.y)) for p in people) >= 1.3 - 1e-9
    assert spot.radius >= 1.0
    assert wrap_angle(spot.theta - math.atan2(5.0 - spot.y, 5.0 - spot.x)) == pytest.approx(0)


def test_ring_spot_keeps_its_distance_from_a_bystander_in_the_gap() -> None:
    people = on_circle((5.0, 5.0), 1.0, [0, 90, 180])
    bystander = (5.0, 3.2)  # standing right where the gap's middle would be
    xy = np.array([(p.x, p.y) for p in people] + [bystander])
    angles = np.radians([0.0, 90.0, 180.0])
    spot = best_ring_spot(
        OSpace(5.0, 5.0, 1.0), angles, xy, np.empty((0, 2)), (5.0, 1.0), RULES, math.radians(5)
    )
    assert spot is not None
    assert min(math.dist((spot.x, spot.y), tuple(p)) for p in xy) >= 1.3 - 1e-9
    assert math.dist((spot.x, spot.y), bystander) >= 1.3 - 1e-9


def test_scalar_ring_radius_matches_the_vectorised_one() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        space = OSpace(5.0, 5.0, float(rng.uniform(0.5, 1.2)))
        people = rng.uniform(3.0, 7.0, size=(int(rng.integers(1, 10)), 2))
        angles = rng.uniform(-math.pi, math.pi, size=8)
        many = ring_radii(angles, space, people, 1.3)
        one = [ring_radius_at(float(a), space, [tuple(p) for p in people], 1.3) for a in angles]
        assert many == pytest.approx(one)


def _path_points(start: tuple[float, float], path: list[tuple[float, float]]) -> list:
    points, here = [], start
    for point in path:
        points += [
            (here[0] + s * (point[0] - here[0]), here[1] + s * (point[1] - here[1]))
            for s in np.linspace(0, 1, 20)
        ]
        here = point
    return points


def test_path_goes_round_a_disc_and_is_straight_when_clear() -> None:
    disc = (5.0, 5.0, 1.5)
    path = plan_path((1.0, 5.2), (9.0, 5.0), [disc], BOUNDS)
    assert len(path) > 1
    assert min(math.dist(p, disc[:2]) for p in _path_points((1.0, 5.2), path)) >= 1.5 - 1e-6
    assert plan_path((1.0, 1.0), (9.0, 1.0), [disc], BOUNDS) == [(9.0, 1.0)]


def test_path_into_a_group_enters_from_outside_its_circle() -> None:
    disc = (5.0, 5.0, 2.0)  # the o-space and its members, with room to pass them
    goal = (5.0, 3.6)  # a spot on the circle, inside the disc
    start = (5.0, 8.0)  # across the group: a straight line would cut through it
    assert cuts(start, goal, disc)
    path = plan_path(start, goal, [disc], BOUNDS)
    deepest = min(math.dist(p, disc[:2]) for p in _path_points(start, path))
    assert deepest >= math.dist(goal, disc[:2]) - 0.2 - 1e-6


# --- control ----------------------------------------------------------------


@pytest.mark.parametrize("start", [(3.0, 0.0, 0.0), (-2.0, 1.5, 2.5), (0.4, -0.3, -2.0)])
def test_pose_controller_converges_without_dithering(start: tuple[float, float, float]) -> None:
    cfg = PilotConfig()
    controller = PoseController(cfg)
    robot = RobotState(x=5.0 + start[0], y=5.0 + start[1], theta=start[2])
    goal = (5.0, 5.0, math.radians(60))
    omegas = []
    for _ in range(250):
        v, omega = controller.command((robot.x, robot.y, robot.theta), goal, 0.4)
        omegas.append(omega)
        advance_robot(robot, v, omega, RobotLimits(), 0.1, 10.0, 10.0)
    assert math.dist((robot.x, robot.y), goal[:2]) < 0.1
    assert abs(math.degrees(wrap_angle(goal[2] - robot.theta))) < 3.0
    last = np.array(omegas[-50:])
    assert np.count_nonzero(np.diff(np.sign(last[last != 0]))) <= 1
    assert abs(robot.v) < 1e-6 and abs(robot.omega) < 1e-6


def test_expert_joins_a_group_in_its_largest_gap() -> None:
    people = on_circle((5.0, 5.0), 0.9, [0, 90, 180])
    state = group_state(people, RobotState(x=6.5, y=8.0, theta=-2.0))
    pilot = ExpertPilot("group", PilotConfig(), seed=3)
    pilot.reset(state)
    trail: list[tuple[float, float]] = []
    actions = drive(pilot, state, 40.0, trail)
    goal = actions[-1].goal
    assert goal is not None and actions[-1].target_id == 0
    robot = state.robot
    assert math.degrees(math.atan2(goal[1] - 5.0, goal[0] - 5.0)) == pytest.approx(-90, abs=10)
    assert min(math.dist(goal[:2], (p.x, p.y)) for p in people) >= 1.3 - 1e-6
    assert math.dist((robot.x, robot.y), goal[:2]) <= 0.15
    facing = math.atan2(5.0 - robot.y, 5.0 - robot.x)
    assert abs(math.degrees(wrap_angle(facing - robot.theta))) <= 10.0
    # The way there went round the group, never through its circle nor close by anyone.
    assert min(math.dist(xy, (5.0, 5.0)) for xy in trail) > 0.9
    assert min(math.dist(xy, (p.x, p.y)) for xy in trail for p in people) > 0.8


def test_group_spot_holds_through_sway_and_moves_when_taken() -> None:
    people = on_circle((5.0, 5.0), 0.9, [0, 90, 180])
    state = group_state(people, RobotState(x=5.0, y=3.3, theta=math.pi / 2))
    pilot = ExpertPilot("group", PilotConfig(), seed=0)
    pilot.reset(state)
    first = drive(pilot, state, 10.0)[-1].goal
    people[1].x += 0.05  # someone shifts their weight: the spot stays (its heading may turn)
    assert drive(pilot, state, 5.0)[-1].goal[:2] == pytest.approx(first[:2])
    # Someone steps into the robot's place: the old spot has gone bad.
    people[1].x, people[1].y = 5.0 + 0.9 * math.cos(-1.2), 5.0 + 0.9 * math.sin(-1.2)
    people[1].theta = math.atan2(5.0 - people[1].y, 5.0 - people[1].x)
    moved = drive(pilot, state, 5.0)[-1].goal
    assert moved is not None and math.dist(moved[:2], first[:2]) > 0.3
    assert min(math.dist(moved[:2], (p.x, p.y)) for p in people) >= 1.3 - 1e-6


# --- human imperfection -----------------------------------------------------


def test_reaction_delay_holds_commands_back() -> None:
    cfg = PilotConfig(reaction_delay_min=0.2, reaction_delay_max=0.2, noise_v=0, noise_omega=0)
    hand = JoystickHand(cfg)
    hand.reset(np.random.default_rng(0))
    out = [hand.apply(0.3, 0.0)[0] for _ in range(5)]
    assert out[:2] == [0.0, 0.0]  # the first 0.2 s the pilot is still reacting
    assert out[2] == pytest.approx(cfg.accel * cfg.dt)  # then it ramps, as the base can
    half = JoystickHand(
        PilotConfig(reaction_delay_min=0.25, reaction_delay_max=0.25, noise_v=0, noise_omega=0)
    )
    half.reset(np.random.default_rng(0))
    assert [half.apply(0.05, 0.0)[0] for _ in range(4)] == pytest.approx([0, 0, 0.025, 0.05])


def test_hand_noise_wanders_but_a_centred_stick_is_still() -> None:
    hand = JoystickHand(PilotConfig())
    hand.reset(np.random.default_rng(0))
    moving = np.array([hand.apply(0.4, 0.0) for _ in range(200)])[10:]
    assert 0.003 < moving[:, 0].std() < 0.05
    # Low-pass: successive samples are strongly correlated, not white.
    assert np.corrcoef(moving[:-1, 1], moving[1:, 1])[0, 1] > 0.5
    hand.reset(np.random.default_rng(0))
    assert all(hand.apply(0.0, 0.0) == (0.0, 0.0) for _ in range(30))


def test_same_seed_same_demonstration() -> None:
    def run(seed: int) -> list[tuple[float, float]]:
        people = on_circle((5.0, 5.0), 0.9, [0, 120])
        state = group_state(people, RobotState(x=2.0, y=2.0, theta=0.0))
        pilot = ExpertPilot("group", PilotConfig(), seed=seed)
        pilot.reset(state)
        return [(a.v, a.omega) for a in drive(pilot, state, 8.0)]

    assert run(1) == run(1)
    assert run(1) != run(2)


# --- Wizard of Oz -----------------------------------------------------------


def test_wizard_misbehaves_now_and_then_and_says_so() -> None:
    people = on_circle((5.0, 5.0), 0.9, [0, 90, 180])
    state = group_state(people, RobotState(x=5.0, y=3.2, theta=math.pi / 2))
    pilot = ExpertPilot("group", PilotConfig(wizard_rate=20.0), seed=0)
    pilot.reset(state)
    labels = [a.wizard_action for a in drive(pilot, state, 120.0)]
    performed = {label for label in labels if label}
    assert performed and performed <= set(WIZARD_ACTIONS)
    assert labels.count("") > len(labels) / 4  # good behaviour in between
    runs = [len(run) for run in "".join("x" if a else " " for a in labels).split()]
    assert min(runs) >= 30  # each lasts its few seconds (3 s at least)
    quiet_state = group_state(
        on_circle((5.0, 5.0), 0.9, [0, 90]), RobotState(x=2.0, y=2.0, theta=0.0)
    )
    quiet = ExpertPilot("group", PilotConfig(), seed=0)  # wizard_rate 0: off
    quiet.reset(quiet_state)
    assert not any(a.wizard_action for a in drive(quiet, quiet_state, 60.0))


def test_wizard_too_close_intrudes_without_touching() -> None:
    people = on_circle((5.0, 5.0), 0.9, [0, 90, 180])
    state = group_state(people, RobotState(x=7.5, y=5.0, theta=math.pi))
    cfg = PilotConfig(wizard_rate=60.0, wizard_actions=("too_close",), wizard_cooldown=0.0)
    pilot = ExpertPilot("group", cfg, seed=0)
    pilot.reset(state)
    closest = math.inf
    for action in drive(pilot, state, 30.0):
        if action.wizard_action == "too_close":
            target = people[0]
            closest = min(closest, math.dist((target.x, target.y), (state.robot.x, state.robot.y)))
    assert 0.55 < closest < 1.0


# --- config and API ---------------------------------------------------------


def test_config_is_typed_and_checked() -> None:
    assert from_dict(PilotConfig, {"wizard_rate": 2}).wizard_rate == 2.0
    assert with_overrides(PilotConfig(), {"noise_v": 0.0}).noise_v == 0.0
    with pytest.raises(ConfigError, match="wizzard_rate"):
        from_dict(PilotConfig, {"wizzard_rate": 2})
    with pytest.raises(ConfigError, match="reaction_delay"):
        from_dict(PilotConfig, {"reaction_delay_min": 0.5, "reaction_delay_max": 0.3})
    with pytest.raises(ConfigError, match="dance"):
        from_dict(PilotConfig, {"wizard_actions": ["dance"]})
    with pytest.raises(ValueError, match="approach"):
        ExpertPilot("dance")  # type: ignore[arg-type]


def test_act_is_cheap_with_ten_people() -> None:
    people = on_circle((5.0, 5.0), 1.2, [0, 60, 120, 180, 240])
    people += [
        Person(id=10 + k, x=1.0 + 1.5 * k, y=8.8, vx=0.5, role="bystander") for k in range(5)
    ]
    state = group_state(
        people, RobotState(x=2.0, y=2.0, theta=0.0), clutter=[(8.0, 2.0), (1.0, 6.0)]
    )
    pilot = ExpertPilot("group", PilotConfig(), seed=0)
    pilot.reset(state)
    drive(pilot, state, 2.0)
    started = time.perf_counter()
    drive(pilot, state, 30.0)
    per_step = (time.perf_counter() - started) / 300
    # About 0.1-0.2 ms on a laptop core; the bound only catches a regression
    # (expert_quality's act_us_mean measures it).
    assert per_step < 2e-3 * LOADED


# --- closed loop with the real world ------------------------------------------


def test_closed_loop_group() -> None:
    summary = summarise("group", [run_episode("group", 0, e, PilotConfig()) for e in range(5)])
    assert summary["collisions"] == 0
    assert summary["furniture_contacts"] == 0
    assert summary["settled_fraction"] > 0.15
    assert summary["median_distance"] <= 0.25
    assert summary["median_facing_deg"] <= 20.0


def test_closed_loop_follow() -> None:
    summary = summarise("follow", [run_episode("follow", 0, e, PilotConfig()) for e in range(5)])
    assert summary["collisions"] == 0
    assert summary["furniture_contacts"] == 0
    assert 1.0 <= summary["mean_distance"] <= 1.9
    assert summary["in_range_fraction"] >= 0.93
    # The acceptance itself: never more than 2 s out of sensor range in an episode.
    assert summary["episodes_out_over_2s"] == 0, summary["longest_out_of_range_s"]
    assert summary["longest_out_of_range_s"] <= 2.0


def test_closed_loop_approach_goes_waits_and_comes_back() -> None:
    results = [run_episode("approach", 0, e, PilotConfig()) for e in range(4)]
    summary = summarise("approach", results)
    assert summary["collisions"] == 0
    assert summary["furniture_contacts"] == 0
    assert summary["returned_fraction"] == 1.0
    assert summary["max_ospace_intrusion"] == 0.0
    assert 1.0 <= summary["median_wait_distance"] <= 1.4


def test_approach_legs_run_in_order() -> None:
    from services.sim.world import World

    world = World("approach", seed=0)
    state = world.reset(seed=0, episode=1)
    pilot = ExpertPilot("approach", PilotConfig(), seed=0)
    pilot.reset(state)
    legs = [pilot.leg]
    while not world.done:
        action = pilot.act(state)
        state = world.step(action.v, action.omega)
        if pilot.leg != legs[-1]:
            legs.append(pilot.leg)
    assert legs[:3] == ["go", "wait", "return"]
    assert pilot.leg in ("return", "done")


# --- following past furniture -----------------------------------------------


def _pass_side(cfg: PilotConfig, pair_vy: float) -> tuple[int, float]:
    """The side (+1 left, -1 right) the follower goes round a leg on, and its command's
    speed, with the pair 1.6 m ahead walking on (and to the right for `pair_vy` < 0),
    and a leg 1 m ahead, a little right of the line to them."""
    robot = RobotState(x=3.0, y=5.0, theta=0.0)
    pair = [
        Person(id=0, x=4.6, y=5.25, vx=0.6, vy=pair_vy, role="target", group=0),
        Person(id=1, x=4.6, y=4.75, vx=0.6, vy=pair_vy, role="member", group=0),
    ]
    group = Group(id=0, cx=4.6, cy=5.0, radius=0.25, formation="side-by-side", members=[0, 1])
    state = WorldState(t=0.0, robot=robot, people=pair, groups=[group], target_id=0, task="follow")
    follow = FollowBehaviour(cfg)
    follow.reset(state)
    for _ in range(20):  # the pilot has watched them walk for a while
        follow.intent(state, View.of(state, cfg), Navigator(cfg))
    state.clutter = [(4.0, 4.65)]  # ...when the leg comes within its detour horizon
    intent = follow.intent(state, View.of(state, cfg), Navigator(cfg))
    return follow._side, intent.command[0]


def test_follower_goes_round_a_leg_on_the_inside_of_the_pairs_turn() -> None:
    cfg = PilotConfig()
    # Walking straight on, the smaller turn passes the leg on its left...
    assert _pass_side(cfg, 0.0)[0] == 1
    # ...but with the pair turning right, that would put the leg between them a second
    # on: it goes round on the right, and drives on rather than backing away.
    side, v = _pass_side(cfg, -0.8)
    assert side == -1 and v > 0.0
    # Judged by where the line of sight points now (the older pilot), it took the left.
    assert _pass_side(PilotConfig(detour_side_lookahead=0.0), -0.8)[0] == 1
