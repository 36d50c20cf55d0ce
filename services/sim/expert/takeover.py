"""When the pilot takes the joystick from a policy, and when it hands it back.

The DBSoC paper's pilot corrected the robot while it drove itself; the
corrections, added to the demonstrations, undid the covariate shift. This is
that pilot's rule, on the simulator's truth, tick by tick (`TakeoverJudge`):

- take over when, for `trigger_s` on end, the robot is more than `too_far_m`
  from where the expert would have it (its goal pose; in follow, beyond the
  1.3 m it keeps behind the pair), or the target is outside the camera cone
  (lost), or the robot faces more than `facing_deg` away from the target; at
  once when a body gap to anyone falls under `too_close_m`;
- hand back after at least `min_takeover_s`, once the robot is within
  `recovered_m` of the goal, the target in view and faced within
  `recovered_facing_deg`.

The closed-loop trials (evaluation/closed_loop.py) and the live sim (its
`takeover` mode: the expert's commands go out only while it has taken over)
use the same rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.messages import SimTruth
from services.sim.truth_view import gap, group_of_target, in_camera, target_of

#: The distance the follow expert keeps behind the pair's centre.
FOLLOW_DISTANCE = 1.3


@dataclass(frozen=True)
class Takeover:
    too_far_m: float = 1.5
    facing_deg: float = 60.0
    too_close_m: float = 0.15
    trigger_s: float = 1.0
    recovered_m: float = 0.5
    recovered_facing_deg: float = 25.0
    min_takeover_s: float = 2.0


def reference_distance(task: str, truth: SimTruth) -> float:
    """How far the robot is from where the expert would have it (m; nan if unknown)."""
    if task == "follow":
        pair = group_of_target(truth)
        if not pair:
            return math.nan
        cx = sum(p.x for p in pair) / len(pair)
        cy = sum(p.y for p in pair) / len(pair)
        return max(0.0, math.hypot(cx - truth.robot.x, cy - truth.robot.y) - FOLLOW_DISTANCE)
    if truth.goal is None:
        return math.nan
    return math.hypot(truth.goal.x - truth.robot.x, truth.goal.y - truth.robot.y)


def facing_error_deg(truth: SimTruth) -> float:
    """|heading − bearing to the target| in degrees (0 without a target)."""
    target = target_of(truth)
    if target is None:
        return 0.0
    bearing = math.atan2(target.y - truth.robot.y, target.x - truth.robot.x)
    return abs(math.degrees(math.remainder(bearing - truth.robot.theta, 2 * math.pi)))


class TakeoverJudge:
    """`Takeover`'s rule over a sequence of truths (one per tick of `dt` s)."""

    def __init__(self, task: str, rule: Takeover, dt: float) -> None:
        self.task, self.rule, self.dt = task, rule, dt
        self.expert = False
        self.takeovers = 0
        self._bad = 0.0
        self._since = 0.0

    def reset(self) -> None:
        """A new episode: the policy drives again."""
        self.expert = False
        self._bad = self._since = 0.0

    def update(self, truth: SimTruth) -> bool:
        """Whether the expert drives this tick."""
        r = self.rule
        distance = reference_distance(self.task, truth)
        target = target_of(truth)
        seen = target is not None and in_camera(truth, target.x, target.y)
        facing = facing_error_deg(truth)
        close = min((gap(truth, p) for p in truth.people), default=math.inf) < r.too_close_m
        if not self.expert:
            bad = distance > r.too_far_m or (target is not None and not seen)
            bad = bad or facing > r.facing_deg
            self._bad = self._bad + self.dt if bad else 0.0
            if close or self._bad >= r.trigger_s - 1e-9:
                self.expert, self._since, self._bad = True, 0.0, 0.0
                self.takeovers += 1
        else:
            self._since += self.dt
            recovered = (
                not close
                and (math.isnan(distance) or distance <= r.recovered_m)
                and (target is None or seen)
                and facing <= r.recovered_facing_deg
            )
            if self._since >= r.min_takeover_s - 1e-9 and recovered:
                self.expert = False
        return self.expert
