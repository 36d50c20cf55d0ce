"""What a lockstep perception module gets each tick, and what it must do with it.

The contract of evaluation/lockstep.py's perception slot, in a module of its own
so that the modules filling the slot (ground_truth, tracking_perception) and the
runner that calls them depend on it and not on each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from schemas.messages import Detections, TargetSelection, Tracks
from services.sim.state import WorldState

#: Perception modules by name (lockstep.make_perception): what `collect --perception` offers.
PERCEPTIONS: tuple[str, ...] = ("ground_truth", "tracker", "naive")


@dataclass(frozen=True)
class PerceptionInputs:
    """What a perception module may use at one tick.

    `state` and `target_id` are ground truth: only GroundTruthTracks reads
    them; a real tracker uses the sensor messages and the pilot's selection.
    """

    laser: Detections
    rgbd: Detections
    odom: object
    selection: TargetSelection | None
    state: WorldState
    target_id: int | None
    stamp: float


class Perception(Protocol):
    def reset(self) -> None: ...
    def perceive(self, inputs: PerceptionInputs) -> Tracks: ...
