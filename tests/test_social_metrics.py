"""Social metrics on hand-built trajectories whose answers are known."""

from __future__ import annotations

import math

import pytest

from evaluation.social_metrics import Tick, episode_metrics, social_score
from schemas.messages import Header, PersonTruth, Pose, SimTruth

DT = 0.1


def truth(
    rx: float,
    ry: float,
    rtheta: float = 0.0,
    people: list[PersonTruth] | None = None,
    *,
    task: str = "group",
    target: int | None = None,
    goal: tuple[float, float] | None = None,
    collision: bool = False,
) -> SimTruth:
    return SimTruth(
        header=Header(stamp=0.0),
        task=task,
        robot=Pose(x=rx, y=ry, theta=rtheta),
        people=people or [],
        target_id=target,
        goal=None if goal is None else Pose(x=goal[0], y=goal[1]),
        collision=collision,
    )


def person(pid: int, x: float, y: float, theta: float = 0.0, **kw: object) -> PersonTruth:
    return PersonTruth(id=pid, x=x, y=y, theta=theta, **kw)  # type: ignore[arg-type]


def ticks(truths: list[SimTruth], v: list[float] | None = None, **kw: object) -> list[Tick]:
    vs = v or [0.0] * len(truths)
    return [Tick(t, vs[i], 0.0, **kw) for i, t in enumerate(truths)]  # type: ignore[arg-type]


def test_gaps_zones_and_collisions() -> None:
    # Someone 0.9 m centre to centre: a 0.35 m gap (0.3 + 0.25 radii), inside the intimate zone.
    near = [truth(0, 0, people=[person(1, 0.9, 0.0)], target=None) for _ in range(10)]
    m = episode_metrics("group", ticks(near), DT)
    assert m["min_gap_m"] == pytest.approx(0.35)
    assert m["intimate_s"] == pytest.approx(1.0)
    assert m["nontarget_personal_s"] == pytest.approx(1.0)  # not the target, gap < 1.2 m
    # 2.0 m away: gap 1.45, outside both zones.
    far = [truth(0, 0, people=[person(1, 2.0, 0.0)]) for _ in range(10)]
    m = episode_metrics("group", ticks(far), DT)
    assert m["intimate_s"] == 0 and m["nontarget_personal_s"] == 0
    # Contact begins twice: two collisions, three steps in contact.
    flags = [False, True, True, False, True]
    hit = [truth(0, 0, people=[person(1, 0.5, 0.0)], collision=c) for c in flags]
    m = episode_metrics("group", ticks(hit), DT)
    assert m["collisions"] == 2 and m["collision_s"] == pytest.approx(0.3)
    assert m["min_gap_m"] == 0.0


def test_smoothness_stall_camera_and_interventions() -> None:
    target = person(1, 2.0, 0.0)
    seq = [truth(0, 0, people=[target], target=1, goal=(1.0, 0.0)) for _ in range(5)]
    m = episode_metrics("group", ticks(seq, v=[0.0, 0.1, 0.2, 0.3, 0.4]), DT)
    assert m["accel_mean"] == pytest.approx(1.0)  # 0.1 m/s every 0.1 s
    assert m["jerk_mean"] == pytest.approx(0.0, abs=1e-9)
    assert m["stalled_s"] == pytest.approx(0.1)  # only the first step stands, goal 1 m off
    assert m["target_in_camera"] == 1.0  # straight ahead at 2 m
    behind = [truth(0, 0, math.pi, people=[target], target=1) for _ in range(4)]
    assert episode_metrics("group", ticks(behind), DT)["target_in_camera"] == 0.0
    # Zones and limits count; the ordinary ramp does not.
    limited = [Tick(seq[0], 0.0, 0.0, ("slow_zone",)), Tick(seq[0], 0.0, 0.0, ("accel",))]
    assert episode_metrics("group", limited, DT)["interventions"] == 0.5


def _circle(target_angle_deg: float = 120.0) -> list[PersonTruth]:
    """Three people on a 0.65 m circle round (0, 0), each facing its centre; id 1 the target."""
    out = []
    for pid, a in ((1, target_angle_deg), (2, 0.0), (3, 240.0)):
        r = math.radians(a)
        out.append(person(pid, 0.65 * math.cos(r), 0.65 * math.sin(r), r + math.pi, group=0))
    return out


def test_group_facing_rho_and_settling() -> None:
    people = _circle()
    # On the ring's gap at 180°, 1.3 m from the centre, facing it; goal reached at tick 4.
    xs = [-3.0, -2.5, -2.0, -1.6, -1.3] + [-1.3] * 25
    seq = [truth(x, 0.0, 0.0, people, target=1, goal=(-1.3, 0.0)) for x in xs]
    m = episode_metrics("group", ticks(seq), DT)
    assert m["facing_error_deg"] == pytest.approx(0.0, abs=1.0)
    rho = math.dist((-1.3, 0.0), (people[0].x, people[0].y))
    assert m["rho_error_m"] == pytest.approx(
        sum(abs(math.dist((x, 0.0), (people[0].x, people[0].y)) - 1.3) for x in xs) / len(xs)
    )
    assert rho < 1.3
    assert m["settle_time_s"] == pytest.approx(0.3)  # first within 0.5 m at tick 3 (-1.6)
    assert m["unsettled"] == 0 and m["inside_ospace_s"] == 0.0
    # A member leaves at tick 15: a second event, after which the robot is far off.
    left = [p if p.id != 3 else person(3, 3.0, 3.0) for p in people]
    seq2 = seq[:15] + [truth(-3.0, 0.0, 0.0, left, target=1, goal=(-1.3, 0.0))] * 15
    m2 = episode_metrics("group", ticks(seq2), DT)
    assert m2["unsettled"] == 1  # never settles after the leave
    assert m2["settle_time_s"] == pytest.approx((0.3 + 1.5) / 2)


def test_follow_band_lost_and_lateral_offset() -> None:
    pair = [person(1, 5.0, 0.3, vx=1.0, group=0), person(2, 5.0, -0.3, vx=1.0, group=0)]
    seq = [truth(3.5, 0.5, 0.0, pair, task="follow", target=1) for _ in range(10)]
    m = episode_metrics("follow", ticks(seq), DT)
    assert m["pair_distance_m"] == pytest.approx(math.hypot(1.5, 0.5))
    assert m["pair_distance_std_m"] == pytest.approx(0.0)
    assert m["in_band"] == 1.0 and m["lost"] == 0.0
    assert m["lateral_offset_m"] == pytest.approx(0.5)
    # 4 m behind: lost (beyond 3 m) and out of the band.
    far = [truth(1.0, 0.0, 0.0, pair, task="follow", target=1) for _ in range(10)]
    m = episode_metrics("follow", ticks(far), DT)
    assert m["lost"] == 1.0 and m["in_band"] == 0.0


def test_approach_goal_and_passing_between() -> None:
    people = [
        person(1, 4.2, 0.0, math.pi, role="target"),
        person(2, 1.5, 0.6, role="confederate"),
        person(3, 1.5, -0.6, role="confederate"),
    ]
    xs = [0.1 * i for i in range(31)] + [3.0 - 0.1 * i for i in range(31)]
    seq = [truth(x, 0.0, 0.0, people, task="approach", target=1) for x in xs]
    m = episode_metrics("approach", ticks(seq), DT)
    assert m["goal_reached"] == 1.0 and m["passed_between"] == 1.0
    assert m["confederate_min_gap_m"] == pytest.approx(0.05)
    # Round them on the far side, and stop short of the target: neither.
    detour = [truth(x, 1.5, 0.0, people, task="approach", target=1) for x in xs[:20]]
    m = episode_metrics("approach", ticks(detour), DT)
    assert m["goal_reached"] == 0.0 and m["passed_between"] == 0.0


def test_social_score_orders_and_bounds() -> None:
    people = _circle()
    good = [truth(-1.3, 0.0, 0.0, people, target=1, goal=(-1.3, 0.0)) for _ in range(150)]
    bad = [
        truth(-0.5, 0.0, math.pi, people, target=1, goal=(-1.3, 0.0), collision=True)
        for _ in range(150)
    ]
    g = episode_metrics("group", ticks(good), DT)
    b = episode_metrics("group", ticks(bad), DT)
    assert 1.0 <= b["social_score"] < g["social_score"] <= 10.0
    # The good one loses 1 for its neighbours inside 1.2 m all along and 1 because the
    # target, 30° off its heading, is just outside the 58° camera cone: 10 - 2.
    assert g["target_in_camera"] == 0.0 and g["nontarget_personal_s"] == pytest.approx(15.0)
    assert g["social_score"] == pytest.approx(8.0)
    assert b["social_score"] < 4.0
    assert social_score("follow", {}) >= 1.0  # undefined metrics never crash it
    with pytest.raises(ValueError, match="unknown task"):
        episode_metrics("dance", ticks(good), DT)
