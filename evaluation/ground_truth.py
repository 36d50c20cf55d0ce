"""Ground-truth perception: tracks read straight off the simulated world.

Used where perception is not under test (data collection, the expert's view,
evaluation baselines). It reads the truth, so it lives on the simulator's side,
never in the perception service; the Kalman tracker must produce the same kind
of track (the Track contract, services/perception/tracks.py).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from evaluation.perception import PerceptionInputs
from schemas.messages import Header, Track, Tracks
from services.perception.tracks import make_track
from services.sim.sensors import scene_of
from services.sim.state import WorldState, rotate_to_robot, to_robot_frame
from telesocial.config import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GroundTruthConfig:
    #: Only people within this range (m) are tracked: the laser's range.
    range_max: float = 8.0
    #: Drop people hidden behind nearer ones (covered fraction >= occlusion_fraction).
    hide_occluded: bool = False
    #: 1.0: only people fully hidden from the robot centre are dropped.
    occlusion_fraction: float = 1.0
    confidence: float = 1.0

    def __post_init__(self) -> None:
        if not self.range_max > 0:
            raise ConfigError("range_max", f"must be > 0, got {self.range_max!r}")
        if not 0.0 <= self.occlusion_fraction <= 1.0:
            raise ConfigError(
                "occlusion_fraction", f"must be in [0, 1], got {self.occlusion_fraction!r}"
            )
        if not 0.0 <= self.confidence <= 1.0:
            raise ConfigError("confidence", f"must be in [0, 1], got {self.confidence!r}")


class GroundTruthPerception:
    """Every person in range (optionally: not occluded), with truth ids, as Tracks."""

    def __init__(self, config: GroundTruthConfig | None = None) -> None:
        self.config = config or GroundTruthConfig()
        self._first_seen: dict[int, float] = {}
        self._last_stamp: float | None = None
        self._seq = 0

    def reset(self) -> None:
        """Forget every track (a new episode): ages start again from 0."""
        self._first_seen.clear()
        self._last_stamp = None

    def update(self, state: WorldState, target_id: int | None, stamp: float) -> Tracks:
        """The tracks of one instant, sorted by id."""
        cfg = self.config
        if self._last_stamp is not None and stamp < self._last_stamp:
            log.debug("stamp went back from %.3f to %.3f: resetting ages", self._last_stamp, stamp)
            self.reset()
        self._last_stamp = stamp
        robot = state.robot
        covered = scene_of(state).people_covered if cfg.hide_occluded else None
        tracks: list[Track] = []
        seen: dict[int, float] = {}
        for k, person in enumerate(state.people):
            x, y = to_robot_frame(robot, person.x, person.y)
            if math.hypot(x, y) > cfg.range_max:
                continue
            if covered is not None and covered[k] >= cfg.occlusion_fraction:
                continue
            first = seen[person.id] = self._first_seen.get(person.id, stamp)
            vx, vy = rotate_to_robot(robot, person.vx, person.vy)
            tracks.append(
                make_track(
                    person.id,
                    x,
                    y,
                    vx,
                    vy,
                    cfg.confidence,
                    stamp - first,
                    person.id == target_id,
                )
            )
        # Only what is seen now stays remembered: a person who comes back is a new track.
        self._first_seen = seen
        tracks.sort(key=lambda t: t.id)
        header = Header(stamp=stamp, seq=self._seq, frame="base_link")
        self._seq += 1
        return Tracks(header=header, tracks=tracks, target_id=target_id)


class GroundTruthTracks:
    """Lockstep perception that reads the truth: every person in laser range, truth ids."""

    def __init__(self, config: GroundTruthConfig | None = None) -> None:
        self._gt = GroundTruthPerception(config)

    def reset(self) -> None:
        self._gt.reset()

    def perceive(self, inputs: PerceptionInputs) -> Tracks:
        return self._gt.update(inputs.state, inputs.target_id, inputs.stamp)
