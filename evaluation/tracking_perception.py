"""The people trackers as lockstep perception modules (evaluation/perception.Perception).

They read only what a live perception service gets: the sensor frames, the
odometry and the pilot's selection, never the truth fields of PerceptionInputs.
"""

from __future__ import annotations

from evaluation.perception import PerceptionInputs
from schemas.messages import Odometry, Tracks
from services.perception.common import PeopleTracker, pose_of
from services.perception.config import NaiveConfig, TrackerConfig
from services.perception.naive import NaiveTracker
from services.perception.tracker import Tracker


class TrackerPerception:
    """A PeopleTracker (the Kalman tracker by default) fed one sensor frame per tick."""

    def __init__(self, tracker: PeopleTracker | None = None) -> None:
        self.tracker: PeopleTracker = tracker or Tracker()

    def reset(self) -> None:
        self.tracker.reset()

    def perceive(self, inputs: PerceptionInputs) -> Tracks:
        odom = inputs.odom if isinstance(inputs.odom, Odometry) else None
        return self.tracker.step(
            inputs.stamp, pose_of(odom), (inputs.laser, inputs.rgbd), inputs.selection
        )


def tracker_perception(config: TrackerConfig | None = None) -> TrackerPerception:
    return TrackerPerception(Tracker(config))


def naive_perception(config: NaiveConfig | None = None) -> TrackerPerception:
    return TrackerPerception(NaiveTracker(config))
