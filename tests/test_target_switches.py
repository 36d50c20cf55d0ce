"""Target switches: counted in tracks streams, published as trial/events, counted by the metrics."""

from __future__ import annotations

import math

from evaluation.lockstep import LockstepRunner
from evaluation.robustness_cells import BYSTANDERS, Cell, cells, config_for
from evaluation.social_metrics import Tick, episode_metrics
from evaluation.target_switches import count_switches
from evaluation.tracking_perception import TrackerPerception
from schemas.messages import Header, Pose, SimTruth, Tracks
from services.perception.switches import KIND, TargetSwitchWatch


def tracks(stamp: float, target: int | None) -> Tracks:
    # Only the target id matters to a switch.
    return Tracks(header=Header(stamp=stamp), tracks=[], target_id=target)


def test_a_switch_is_the_target_moving_to_another_track() -> None:
    # Lost (None) and taken again under its own id is no switch; under another id is.
    seq = [tracks(0.0, None), tracks(0.1, 3), tracks(0.2, None), tracks(0.3, 3), None]
    seq += [tracks(0.5, 7), tracks(0.6, 7), tracks(0.7, 3)]
    assert [(s.old, s.new) for s in count_switches(seq)] == [(3, 7), (7, 3)]


def test_the_watch_makes_one_event_per_switch_with_both_ids_and_the_reason() -> None:
    watch = TargetSwitchWatch()
    assert watch.check(tracks(0.0, 2), "selection") is None
    assert watch.check(tracks(0.1, 2), "selection") is None
    event = watch.check(tracks(0.2, 5), "reacquired")
    assert event is not None and event.kind == KIND
    assert event.data == {"from_track": 2, "to_track": 5, "reason": "reacquired"}
    assert event.header.stamp == 0.2
    watch.reset()  # a new episode: ids start again
    assert watch.check(tracks(0.3, 9)) is None
    assert watch.count == 1


def _truth() -> SimTruth:
    return SimTruth(header=Header(stamp=0.0), task="group", robot=Pose(x=0.0, y=0.0))


def test_the_closed_loop_metrics_count_target_switches() -> None:
    steps = [Tick(_truth(), 0.0, 0.0, target_switches=int(k in (10, 300))) for k in range(600)]
    metrics = episode_metrics("group", steps, 0.1)
    assert metrics["target_switches"] == 2.0
    assert math.isclose(metrics["target_switches_per_min"], 2.0)  # 60 s


def test_lockstep_records_the_trackers_switch_events() -> None:
    perception = TrackerPerception()
    runner = LockstepRunner("group", seed=9000, perception=perception)
    seen = []
    runner.start_episode()
    for _ in range(30):
        sensed = runner.sense()
        perception.switches.last = -1 if sensed.tracks.target_id is not None else None
        seen.append(sensed)
        runner.actuate(sensed, sensed.pilot)
    # Forcing the watch's memory to a foreign id makes every targeted tick a switch.
    events = [e for s in seen for e in s.events]
    assert events and all(e.kind == KIND and e.data["from_track"] == -1 for e in events)
    assert runner.summary.messages["trial/event"] >= len(events)


def test_the_grid_has_the_issues_108_cells_and_scales_the_knobs() -> None:
    grid = cells()
    assert len(grid) == 108 and len({c.key for c in grid}) == 108
    assert {c.bystanders for c in grid} == set(BYSTANDERS)
    config = config_for(Cell("follow", (4, 5), fp=2, miss=3, noise=2), seconds=30.0)
    laser, rgbd = config.sensors.laser, config.sensors.rgbd
    assert math.isclose(laser.fp_rate, 0.4) and math.isclose(laser.clutter_prob, 0.6)
    assert math.isclose(laser.miss_prob, 0.15) and math.isclose(rgbd.miss_prob, 0.3)
    assert math.isclose(laser.sigma, 0.1)
    assert config.world.follow.bystanders.count == (4, 5)
    assert config.world.duration.follow == 30.0
