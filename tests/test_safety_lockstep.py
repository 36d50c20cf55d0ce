"""The limiter in the lockstep world: a policy driving straight at a person is stopped.

A policy that steers at the nearest track at full speed runs through the
stack; the safety limiter is the runner's default. The moment a person is in
the stop zone (the tracks the limiter saw that tick), base/cmd_vel must be 0
within 0.3 s of sim time, and the robot must never touch anyone.
"""

from __future__ import annotations

import math

import pytest

from evaluation.lockstep import LockstepRunner
from schemas.messages import Detections, Tracks, Twist
from services.safety import SafetyConfig, SafetyLimiter


class ChargePolicy:
    """Full speed at the nearest person: the worst a policy can do."""

    name = "charge"

    def reset(self) -> None:
        pass

    def act(self, tracks: Tracks) -> tuple[float, float]:
        if not tracks.tracks:
            return 0.6, 0.0
        nearest = min(tracks.tracks, key=lambda t: t.rho)
        return 0.6, max(-1.2, min(1.2, 2.0 * nearest.phi))


class Watching:
    """The limiter, recording what it saw and said at each tick."""

    def __init__(self, limiter: SafetyLimiter) -> None:
        self.limiter = limiter
        self.log: list[tuple[float, bool, float]] = []  # (stamp, person in stop zone, base v)
        #: The robot's own speed at each tick, set once the runner exists.
        self.robot_v: list[float] = []
        self.world = None

    def reset(self) -> None:
        self.limiter.reset()

    def limit(self, command: Twist, tracks: Tracks, laser: Detections, now: float) -> Twist:
        out = self.limiter.limit(command, tracks, laser, now)
        cfg = self.limiter.config
        in_zone = any(
            t.x > 0 and math.hypot(t.x, t.y) < cfg.stop_distance and abs(t.y) < cfg.stop_half_width
            for t in tracks.tracks
        )
        self.log.append((now, in_zone, out.v))
        if self.world is not None:
            self.robot_v.append(self.world.state.robot.v)
        return out


@pytest.mark.parametrize("task", ["approach"])
def test_a_person_in_the_stop_zone_stops_the_base_within_0_3_s(task: str) -> None:
    safety = Watching(SafetyLimiter(SafetyConfig()))
    runner = LockstepRunner(task, seed=3, policy=ChargePolicy(), safety=safety)
    safety.world = runner.sim.world
    runner.run(300)
    entries = [k for k, (_, zone, _) in enumerate(safety.log) if zone and not safety.log[k - 1][1]]
    assert entries, "the policy never brought anyone into the stop zone"
    delays, halts = [], []
    for k in entries:
        stamp = safety.log[k][0]
        stop = next(s for s, _, v in safety.log[k:] if v <= 0.0)
        delays.append(stop - stamp)
        # The base itself, not only the command: its speed (sampled before each
        # step, so +1 tick) back at zero.
        halt = next(j for j in range(k, len(safety.robot_v)) if safety.robot_v[j] <= 1e-9)
        halts.append(safety.log[halt][0] - stamp)
    print(
        f"\n{task}: {len(entries)} stop-zone entries, command zero after max {max(delays):.2f} s,"
        f" base at rest after max {max(halts):.2f} s"
    )
    assert max(delays) <= 0.3
    assert max(halts) <= 0.3
    assert runner.summary.collisions == 0


def test_the_runner_defaults_to_the_safety_limiter() -> None:
    runner = LockstepRunner("group", seed=0)
    assert isinstance(runner.safety, SafetyLimiter)
