"""The people trackers as lockstep perception modules (evaluation/perception.Perception).

They read only what a live perception service gets: the sensor frames, the
odometry and the pilot's selection, never the truth fields of PerceptionInputs.
"""

from __future__ import annotations

from evaluation.perception import PerceptionInputs
from schemas.messages import Odometry, Tracks, TrialEvent
from services.perception.common import PeopleTracker, pose_of
from services.perception.config import NaiveConfig, TrackerConfig
from services.perception.naive import NaiveTracker
from services.perception.switches import TargetSwitchWatch
from services.perception.tracker import Tracker


class TrackerPerception:
    """A PeopleTracker (the Kalman tracker by default) fed one sensor frame per tick."""

    def __init__(self, tracker: PeopleTracker | None = None) -> None:
        self.tracker: PeopleTracker = tracker or Tracker()
        # Target switch events, as the live service publishes them: the runner drains them.
        self.switches = TargetSwitchWatch()
        self._events: list[TrialEvent] = []

    def reset(self) -> None:
        self.tracker.reset()
        self.switches.reset()

    def perceive(self, inputs: PerceptionInputs) -> Tracks:
        odom = inputs.odom if isinstance(inputs.odom, Odometry) else None
        tracks = self.tracker.step(
            inputs.stamp, pose_of(odom), (inputs.laser, inputs.rgbd), inputs.selection
        )
        event = self.switches.check(tracks, getattr(self.tracker, "target_reason", "unknown"))
        if event is not None:
            self._events.append(event)
        return tracks

    def drain_events(self) -> list[TrialEvent]:
        """The trial/event messages made since the last call (target switches)."""
        events, self._events = self._events, []
        return events


def tracker_perception(config: TrackerConfig | None = None) -> TrackerPerception:
    return TrackerPerception(Tracker(config))


def naive_perception(config: NaiveConfig | None = None) -> TrackerPerception:
    return TrackerPerception(NaiveTracker(config))
