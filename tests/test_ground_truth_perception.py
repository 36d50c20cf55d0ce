"""The Track convention (services/perception/tracks.py) and ground-truth tracks: ids, ages."""

from __future__ import annotations

import math

import pytest

from evaluation.ground_truth import GroundTruthConfig, GroundTruthPerception
from schemas.codec import encode
from services.perception.tracks import make_track
from services.sim.state import Person, RobotState, WorldState
from telesocial.config import ConfigError

ROBOT = RobotState(4.0, 3.0, 0.7, v=0.5, omega=0.3)


def person_at(pid: int, rho: float, phi: float, vx: float = 0.0, vy: float = 0.0) -> Person:
    """A person at range rho, bearing phi from ROBOT, world velocity (vx, vy)."""
    a = ROBOT.theta + phi
    return Person(
        id=pid, x=ROBOT.x + rho * math.cos(a), y=ROBOT.y + rho * math.sin(a), vx=vx, vy=vy
    )


def state(people: list[Person], robot: RobotState = ROBOT) -> WorldState:
    return WorldState(t=0.0, robot=robot, people=people, width=20.0, depth=20.0)


def test_make_track_polar_part() -> None:
    track = make_track(3, 3.0, 4.0, 1.0, -2.0, 0.9, 1.5, True)
    assert track.rho == pytest.approx(5.0)
    assert track.phi == pytest.approx(math.atan2(4.0, 3.0))
    assert track.rho_dot == pytest.approx((3.0 * 1.0 + 4.0 * -2.0) / 5.0)
    assert track.phi_dot == pytest.approx((3.0 * -2.0 - 4.0 * 1.0) / 25.0)
    assert (track.id, track.confidence, track.age, track.is_target) == (3, 0.9, 1.5, True)
    still = make_track(1, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, False)
    assert (still.rho, still.rho_dot, still.phi_dot) == (0.0, 0.0, 0.0)


def test_polar_rates_match_finite_differences() -> None:
    """With the robot standing still, rho_dot and phi_dot are the rates of rho and phi."""
    robot = RobotState(1.0, 2.0, -2.0)
    velocity = (0.4, -0.7)
    p0 = Person(id=1, x=3.0, y=5.0, vx=velocity[0], vy=velocity[1])
    h = 1e-6
    p1 = Person(id=1, x=p0.x + velocity[0] * h, y=p0.y + velocity[1] * h)
    gt = GroundTruthPerception()
    a = gt.update(state([p0], robot), None, 0.0).tracks[0]
    b = gt.update(state([p1], robot), None, h).tracks[0]
    assert a.rho_dot == pytest.approx((b.rho - a.rho) / h, rel=1e-4)
    assert a.phi_dot == pytest.approx(math.remainder(b.phi - a.phi, 2 * math.pi) / h, rel=1e-4)


def test_tangential_and_radial_walkers() -> None:
    rho, phi, speed = 2.0, 0.4, 1.2
    a = ROBOT.theta + phi
    tangential = person_at(1, rho, phi, -speed * math.sin(a), speed * math.cos(a))
    out = ROBOT.theta - 1.0  # straight away from the robot, at bearing -1
    radial = person_at(2, 3.0, -1.0, speed * math.cos(out), speed * math.sin(out))
    tracks = GroundTruthPerception().update(state([tangential, radial]), None, 0.0).tracks
    t, r = tracks
    assert (t.rho, t.phi) == pytest.approx((rho, phi))
    assert t.rho_dot == pytest.approx(0.0, abs=1e-12)
    assert t.phi_dot == pytest.approx(speed / rho)  # counter-clockwise: positive
    assert math.hypot(t.vx, t.vy) == pytest.approx(speed)
    assert r.rho_dot == pytest.approx(speed)
    assert r.phi_dot == pytest.approx(0.0, abs=1e-12)


def test_velocity_is_ground_velocity_not_relative_to_the_robot() -> None:
    """A standing person has zero velocity however the robot moves; a walker's world
    velocity is only rotated into the robot frame."""
    standing = person_at(1, 2.0, 0.0)
    walker = person_at(2, 3.0, 1.0, vx=1.0, vy=0.0)
    a, b = GroundTruthPerception().update(state([standing, walker]), None, 0.0).tracks
    assert (a.vx, a.vy, a.rho_dot, a.phi_dot) == (0.0, 0.0, 0.0, 0.0)
    c, s = math.cos(ROBOT.theta), math.sin(ROBOT.theta)
    assert (b.vx, b.vy) == pytest.approx((c * 1.0, -s * 1.0))


def test_target_marking_header_and_valid_message() -> None:
    people = [person_at(7, 2.0, 0.1), person_at(3, 3.0, -0.5), person_at(5, 1.5, 2.0)]
    msg = GroundTruthPerception().update(state(people), 5, 12.5)
    assert [t.id for t in msg.tracks] == [3, 5, 7]
    assert [t.is_target for t in msg.tracks] == [False, True, False]
    assert msg.target_id == 5
    assert (msg.header.frame, msg.header.stamp) == ("base_link", 12.5)
    assert all(t.confidence == 1.0 for t in msg.tracks)
    encode(msg)  # validates every field
    none = GroundTruthPerception().update(state(people), None, 0.0)
    assert none.target_id is None and not any(t.is_target for t in none.tracks)


def test_ages_count_from_first_sight_and_restart() -> None:
    gt = GroundTruthPerception()
    near, far = person_at(1, 2.0, 0.0), person_at(2, 9.0, 0.0)
    assert [t.age for t in gt.update(state([near]), None, 10.0).tracks] == [0.0]
    tracks = gt.update(state([near, person_at(2, 3.0, 1.0)]), None, 10.5).tracks
    assert [(t.id, t.age) for t in tracks] == [(1, 0.5), (2, 0.0)]
    # Person 2 walks out of range, then comes back: a new track.
    assert [t.id for t in gt.update(state([near, far]), None, 11.0).tracks] == [1]
    tracks = gt.update(state([near, person_at(2, 3.0, 1.0)]), None, 11.5).tracks
    assert [(t.id, t.age) for t in tracks] == [(1, 1.5), (2, 0.0)]
    gt.reset()
    assert gt.update(state([near]), None, 12.0).tracks[0].age == 0.0
    # A stamp that goes back (a replay, a new run) starts the ages again.
    assert gt.update(state([near]), None, 1.0).tracks[0].age == 0.0
    assert gt.update(state([near]), None, 1.25).tracks[0].age == 0.25


def test_range_cut_and_occlusion_flag() -> None:
    people = [person_at(1, 7.9, 0.5), person_at(2, 8.1, -0.5)]
    assert [t.id for t in GroundTruthPerception().update(state(people), None, 0).tracks] == [1]
    short = GroundTruthPerception(GroundTruthConfig(range_max=5.0))
    assert short.update(state(people), None, 0).tracks == []
    behind = [person_at(1, 2.0, 0.3), person_at(2, 4.0, 0.3)]
    assert len(GroundTruthPerception().update(state(behind), None, 0).tracks) == 2
    hiding = GroundTruthPerception(GroundTruthConfig(hide_occluded=True))
    assert [t.id for t in hiding.update(state(behind), None, 0).tracks] == [1]
    with pytest.raises(ConfigError, match="range_max"):
        GroundTruthConfig(range_max=0.0)
