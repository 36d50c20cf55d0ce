"""Scenario scripts: group F-formations and events, following pair, approach configurations."""

from __future__ import annotations

import itertools
import math
from collections import Counter

import numpy as np
import pytest

from services.sim.scenarios import make_scenario
from services.sim.scenarios.common import distance_to_segment
from services.sim.scenarios.group import GroupScenario, formations_for, slot_angles
from services.sim.state import WorldState
from services.sim.world import World, WorldConfig
from telesocial.config import with_overrides


def episode(world: World, every: int = 1) -> list[WorldState]:
    """Run the episode with the robot parked; deep-ish copies of every `every`-th state."""
    import copy

    states = []
    steps = 0
    while not world.done:
        state = world.step(0.0, 0.0)
        steps += 1
        if steps % every == 0:
            states.append(copy.deepcopy(state))
    return states


def test_unknown_scenario_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"known: approach, follow, group"):
        make_scenario("party")


# --- group -----------------------------------------------------------------------------


def test_formation_layouts() -> None:
    half = 0.7
    assert slot_angles("vis-a-vis", 2, half).tolist() == [0.0, math.pi]
    assert slot_angles("L", 2, half).tolist() == [0.0, math.pi / 2]
    assert slot_angles("side-by-side", 2, half).tolist() == [-half, half]
    # A circle of n keeps one of n + 1 slots free.
    assert np.diff(slot_angles("circle", 4, half)) == pytest.approx([2 * math.pi / 5] * 3)
    assert formations_for(1) == ("vis-a-vis",)
    assert set(formations_for(2)) == {"circle", "vis-a-vis", "L", "side-by-side"}
    assert formations_for(5) == ("circle",)


def test_group_starts_in_formation_facing_the_centre() -> None:
    formations = Counter()
    for seed in range(30):
        state = World("group", seed=seed).state
        (group,) = state.groups
        formations[group.formation] += 1
        assert state.target_id in group.members
        assert 1 <= len(group.members) <= 5
        assert 0.6 <= group.radius <= 1.2
        for pid in group.members:
            p = state.person(pid)
            assert p is not None and p.group == group.id
            assert math.hypot(p.x - group.cx, p.y - group.cy) == pytest.approx(group.radius)
            towards = math.atan2(group.cy - p.y, group.cx - p.x)
            assert abs(math.remainder(p.theta - towards, math.tau)) < 1e-9
        for p in state.people:
            if p.role == "bystander":
                assert p.group is None and p.id not in group.members
    assert set(formations) >= {"circle", "vis-a-vis"}
    assert len(formations) >= 3


def test_group_people_join_and_leave_the_target_stays() -> None:
    events: Counter[str] = Counter()
    for seed in range(4):
        world = World("group", seed=seed)
        target = world.state.target_id
        while not world.done:
            state = world.step(0.0, 0.0)
            (group,) = state.groups
            assert target in group.members
            assert state.person(target) is not None
            assert state.person(target).role == "target"  # type: ignore[union-attr]
            ids = {p.id for p in state.people}
            assert set(group.members) <= ids
        scenario = world.scenario
        assert isinstance(scenario, GroupScenario)
        events.update(kind for _, kind in scenario.events)
    assert events["join"] >= 1 and events["leave"] >= 1
    assert events["shift"] >= 1 and events["reform"] >= 1


def test_group_settles_on_its_circle_after_each_event() -> None:
    # Events far enough apart that everyone has arrived before the next one.
    config = with_overrides(WorldConfig(), {"group": {"event_interval": [12.0, 14.0]}})
    checked = 0
    for seed in range(4):
        world = World("group", config, seed=seed)
        # The robot waits in a corner: this is about the script, not about avoiding it.
        world.state.robot.x, world.state.robot.y = 0.3, 0.3
        scenario = world.scenario
        assert isinstance(scenario, GroupScenario)
        while not world.done:
            state = world.step(0.0, 0.0)
            last_event = max((t for t, _ in scenario.events), default=0.0)
            if not 10.0 <= state.t - last_event <= 10.05:
                continue
            (group,) = state.groups
            for pid in group.members:
                p = state.person(pid)
                assert p is not None
                off_circle = math.hypot(p.x - group.cx, p.y - group.cy) - group.radius
                towards = math.atan2(group.cy - p.y, group.cx - p.x)
                facing_error = abs(math.remainder(p.theta - towards, math.tau))
                assert abs(off_circle) < 0.25, (seed, state.t, pid, off_circle)
                assert facing_error < math.radians(20), (seed, state.t, pid, facing_error)
                checked += 1
    assert checked >= 10


def test_bystanders_walk_through_the_room() -> None:
    config = with_overrides(WorldConfig(), {"group": {"bystanders": {"count": [2, 2]}}})
    states = episode(World("group", config, seed=1), every=5)
    ids = [p.id for p in states[0].people if p.role == "bystander"]
    assert len(ids) == 2
    for pid in ids:
        track = [(p.x, p.y) for s in states if (p := s.person(pid)) is not None]
        length = sum(math.dist(a, b) for a, b in itertools.pairwise(track))
        span = max(math.dist(track[0], q) for q in track)
        assert length > 15.0, f"bystander {pid} walked only {length:.1f} m in 60 s"
        assert span > 4.0
        assert all(s.person(pid).group is None for s in states)  # type: ignore[union-attr]


# --- follow ----------------------------------------------------------------------------


def test_follow_pair_walks_together_at_a_walking_pace() -> None:
    formations = set()
    for seed in range(4):
        world = World("follow", seed=seed)
        # The robot waits in a corner, out of the pair's way (waypoints keep off the walls).
        world.state.robot.x, world.state.robot.y = 0.3, 0.3
        scenario = world.scenario
        target_id = world.state.target_id
        paces, separations, mean_speeds = [], [], []
        history: list[tuple[tuple[float, float], bool]] = []
        while not world.done:
            state = world.step(0.0, 0.0)
            target = state.person(target_id)
            (group,) = state.groups
            other = next(p for p in state.people if p.id in group.members and p.id != target_id)
            assert target is not None and target.role == "target" and other.role == "member"
            assert target.group == other.group == group.id
            formations.add(state.variant)
            separations.append(math.hypot(target.x - other.x, target.y - other.y))
            walking = scenario.stop_left <= 0 and scenario.speed >= scenario.cfg.speed[0]
            history.append((((target.x + other.x) / 2, (target.y + other.y) / 2), walking))
            if walking:
                paces.append(scenario.speed)
            # The pair's midpoint speed over 2 s, once it has cruised for 1 s already.
            if len(history) > 30 and all(w for _, w in history[-31:]):
                mean_speeds.append(math.dist(history[-21][0], history[-1][0]) / 2.0)
            for p in (target, other):
                assert 0.5 <= p.x <= state.width - 0.5 and 0.5 <= p.y <= state.depth - 0.5
        assert paces and min(paces) >= 0.3 - 1e-9 and max(paces) <= 1.2 + 1e-9
        assert max(separations) < 1.6, f"seed {seed}: pair {max(separations):.2f} m apart"
        assert np.percentile(separations, 95) < 1.35
        assert np.percentile(mean_speeds, 5) > 0.2 and np.percentile(mean_speeds, 95) < 1.3
    assert formations == {"side-by-side", "line"}


def test_follow_pair_slows_to_a_stroll_for_a_member_held_back() -> None:
    """Whoever falls behind their slot slows the pair's pace to a stroll: two people
    walking together do not leave one behind to jog after them, nor stop for good."""
    world = World("follow", seed=3)
    scenario = world.scenario
    stroll = scenario.cfg.speed[0]
    world.state.robot.x, world.state.robot.y = 0.3, 0.3
    while scenario.speed < 0.6 and not world.done:
        world.step(0.0, 0.0)
    assert scenario.speed >= 0.6, "the pair never walked briskly"
    held = scenario.pair[1]
    start = scenario.centre
    speeds = []
    for _ in range(50):  # 5 s, held on the spot (by a crowd, say)
        x, y = held.x, held.y
        world.step(0.0, 0.0)
        held.x, held.y, held.vx, held.vy = x, y, 0.0, 0.0
        if scenario.stop_left <= 0:
            speeds.append(scenario.speed)
    assert speeds[-1] == pytest.approx(stroll), f"the pair walked on at {speeds[-1]:.2f} m/s"
    assert min(speeds) >= stroll - 1e-9, "the pair stopped dead for a member held back"
    assert math.dist(start, scenario.centre) > stroll * 2.0


def test_follow_side_by_side_turns_keep_the_outer_walker_at_a_walking_pace() -> None:
    """The slot on the outside of a turn moves at the pace plus the turn rate times half
    the gap; a brisk side-by-side pair turns gently so that it stays within the pace
    range (plus the gentlest turn)."""
    cfg = WorldConfig().follow
    limit = cfg.speed[1] + cfg.min_turn_rate * cfg.side_by_side_gap / 2
    fastest = 0.0
    for seed in range(3):
        world = World("follow", seed=seed)
        world.state.robot.x, world.state.robot.y = 0.3, 0.3
        scenario = world.scenario
        while not world.done:
            world.step(0.0, 0.0)
            if scenario.formation == "side-by-side":
                for p in scenario.pair:
                    fastest = max(fastest, math.hypot(*p.goal_velocity))
    assert 1.0 < fastest <= limit + 1e-6, f"a slot moved at {fastest:.2f} m/s"


# --- approach --------------------------------------------------------------------------


def _side(start: tuple[float, float], target: tuple[float, float], x: float, y: float) -> float:
    """Signed lateral offset of (x, y) from the start->target line (left positive)."""
    ux, uy = target[0] - start[0], target[1] - start[1]
    norm = math.hypot(ux, uy)
    return (ux * (y - start[1]) - uy * (x - start[0])) / norm


def test_approach_configurations() -> None:
    seen = Counter()
    for seed in range(40):
        world = World("approach", seed=seed)
        state = world.state
        seen[state.variant] += 1
        assert state.start is not None
        start = state.start[:2]
        target = state.person(state.target_id)
        assert target is not None and target.role == "target"
        confederates = [p for p in state.people if p.role == "confederate"]
        assert len(confederates) == 2
        for p in state.people:
            assert 0.25 <= p.x <= state.width - 0.25 and 0.25 <= p.y <= state.depth - 0.25
        sides = [_side(start, (target.x, target.y), p.x, p.y) for p in confederates]
        if state.variant == "1-interacting":
            (group,) = state.groups
            assert group.formation == "vis-a-vis"
            assert set(group.members) == {p.id for p in confederates}
            # The straight path crosses their o-space.
            path = distance_to_segment((group.cx, group.cy), start, (target.x, target.y))
            assert path < group.radius
            a, b = confederates
            assert abs(math.remainder(a.theta - math.atan2(b.y - a.y, b.x - a.x), math.tau)) < 1e-9
        elif state.variant == "2-side-by-side":
            assert not state.groups
            assert sides[0] * sides[1] > 0  # both on one side
            for p in confederates:
                assert (
                    abs(
                        math.remainder(
                            p.theta - math.atan2(target.y - p.y, target.x - p.x), math.tau
                        )
                    )
                    < 1e-9
                )
        else:
            assert state.variant == "3-apart" and not state.groups
            assert sides[0] * sides[1] < 0  # one on each side
            assert min(abs(s) for s in sides) >= 0.8 - 1e-9
    assert set(seen) == {"1-interacting", "2-side-by-side", "3-apart"}


def test_approach_people_are_static() -> None:
    world = World("approach", seed=2)
    before = [(p.x, p.y, p.theta) for p in world.state.people]
    rng = np.random.default_rng(0)
    for _ in range(300):
        world.step(float(rng.uniform(0, 0.6)), float(rng.uniform(-1, 1)))
    assert [(p.x, p.y, p.theta) for p in world.state.people] == before


# --- clutter ---------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["group", "follow", "approach"])
def test_clutter_present_static_and_clear(task: str) -> None:
    counts = []
    config = WorldConfig()
    for seed in range(12):
        world = World(task, config, seed=seed)
        legs = list(world.state.clutter)
        counts.append(len(legs))
        assert 0 <= len(legs) <= 6
        robot = world.state.robot
        for x, y in legs:
            assert 0.3 <= x <= config.width - 0.3 and 0.3 <= y <= config.depth - 0.3
            assert math.hypot(x - robot.x, y - robot.y) >= config.clutter.clearance - 1e-9
            for p in world.state.people:
                assert math.hypot(x - p.x, y - p.y) >= config.clutter.clearance - 1e-9
        for _ in range(50):
            world.step(0.3, 0.1)
        assert world.state.clutter == legs
    assert max(counts) >= 3 and min(counts) <= 2
