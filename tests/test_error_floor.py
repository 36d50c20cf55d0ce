"""The error floor: a collection re-run step for step, three references scored per episode."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from evaluation.error_floor import floor_over, measure, state_from_tracks
from schemas.mcap_io import McapWriter
from schemas.messages import Header, Tracks
from services.perception.tracks import make_track
from services.sim.state import Group, Person, RobotState, WorldState
from tests.helpers import collect_short_episodes


@pytest.fixture(scope="module")
def group_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """400 real lockstep steps of the group task with the Kalman tracker, in 10 s episodes."""
    from evaluation.collect import collect
    from services.sim.stepper import SimConfig
    from telesocial.config import with_overrides

    path = tmp_path_factory.mktemp("floor") / "group.mcap"
    config = with_overrides(SimConfig(), {"world": {"duration": {"group": 10.0}}})
    collect("group", 400, 21, path, config=config, progress=False, perception="tracker")
    return path


def test_the_floor_re_runs_the_collection_and_orders_its_references(group_mcap: Path) -> None:
    result = measure(group_mcap, progress=False)
    assert result["steps"] == result["recorded_steps"] == 400  # and no step differed
    assert len(result["episodes"]) == 4
    assert sum(e["steps"] for e in result["episodes"].values()) == 400
    mse = floor_over(result)
    # The hand's noise is small but real; an expert without it drifts from the labels a
    # little more; the same expert on the tracker's tracks, more again (but not wildly).
    assert 0 < mse["noise"] < 0.01
    assert mse["oracle"] >= mse["noise"] * 0.5
    assert mse["tracks"] >= mse["oracle"] * 0.5 and mse["tracks"] < 0.5
    assert mse["seen"] >= mse["oracle"] * 0.5 and mse["seen"] < 0.5
    one = floor_over(result, ["group.mcap#1"])
    assert all(math.isfinite(v) for v in one.values())
    assert all(math.isnan(v) for v in floor_over(result, ["other.mcap#1"]).values())


def test_ground_truth_tracks_cost_the_expert_next_to_nothing(tmp_path: Path) -> None:
    path = collect_short_episodes(tmp_path / "follow.mcap", "follow", 200, 5, 10.0)
    mse = floor_over(measure(path, progress=False))
    assert mse["tracks"] == pytest.approx(mse["oracle"], abs=2e-3)
    assert mse["seen"] == pytest.approx(mse["oracle"], abs=2e-3)


def test_a_file_without_collection_metadata_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bare.mcap"
    with McapWriter(path) as w:
        w.write("perception/tracks", Tracks(header=Header(stamp=0.0)))
    with pytest.raises(ValueError, match="metadata"):
        measure(path, progress=False)


def test_tracks_become_people_with_the_matched_persons_roles() -> None:
    robot = RobotState(x=2.0, y=3.0, theta=math.pi / 2)
    member = Person(id=4, x=2.0, y=5.0, role="member", group=1, facing=0.3)
    far = Person(id=5, x=8.0, y=8.0, role="bystander")
    truth = WorldState(
        t=1.0,
        robot=robot,
        people=[member, far],
        groups=[Group(1, 2.0, 6.0, 1.0, "circle", [4, 9])],
        target_id=4,
    )
    # Robot faces +y: a track 2.2 m ahead is at (2.0, 5.2) in the world (the member,
    # 0.2 m off); another 1 m to the robot's left is nobody (a false track).
    tracks = Tracks(
        header=Header(stamp=1.0),
        tracks=[
            make_track(1, 2.2, 0.0, 0.5, 0.0, 1.0, 1.0, True),
            make_track(2, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, False),
        ],
    )
    seen = state_from_tracks(truth, tracks)
    by_id = {p.id: p for p in seen.people}
    assert set(by_id) == {4, 100_002}  # the far person is unseen
    p = by_id[4]
    assert (p.x, p.y) == pytest.approx((2.0, 5.2))
    assert (p.vx, p.vy) == pytest.approx((0.0, 0.5))  # the track's, turned into the world
    assert (p.role, p.group, p.facing) == ("member", 1, 0.3)
    assert by_id[100_002].role == "bystander"
    assert (by_id[100_002].x, by_id[100_002].y) == pytest.approx((1.0, 4.0))
    assert seen.groups[0].members == [4]
    assert seen.target_id == 4 and seen.clutter == truth.clutter
    exact = state_from_tracks(truth, tracks, true_values=True)
    assert exact.people == [member]  # who is seen, where they really are; no false track
