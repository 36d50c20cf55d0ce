"""Target switches as `trial/event`s: each time `is_target` moves to another track.

The policy acts on `is_target`, so a switch is the robot turning to someone
else: right when the pilot chose someone else, a stranger otherwise. The
perception service publishes one event per switch, and the lockstep runner
records it the same way, so a recording, a trial's metrics
(evaluation/social_metrics.py: `target_switches`) and a person watching
`telesocial top` all see them:

    kind  "target_switch"
    data  from_track, to_track (the track ids), reason (the tracker's
          `target_reason`: "selection", "reacquired", "merged", "revived";
          "unknown" for a tracker that does not say)

A switch is counted as evaluation/target_switches.py counts it: the target id
of a tracks message is set and differs from the last one set (a target lost
and taken again under its own id is no switch).
"""

from __future__ import annotations

from schemas.messages import Header, Tracks, TrialEvent

KIND = "target_switch"


class TargetSwitchWatch:
    """Turns a stream of tracks messages into target switch events."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.count = 0

    def reset(self) -> None:
        """A new episode or clock: track ids start again."""
        self.last = None

    def check(self, tracks: Tracks, reason: str = "unknown") -> TrialEvent | None:
        """The switch event of this message, if its target moved to another track."""
        target = tracks.target_id
        if target is None:
            return None
        old, self.last = self.last, target
        if old is None or old == target:
            return None
        self.count += 1
        return TrialEvent(
            header=Header(stamp=tracks.header.stamp, frame=tracks.header.frame),
            kind=KIND,
            data={"from_track": old, "to_track": target, "reason": reason},
        )
