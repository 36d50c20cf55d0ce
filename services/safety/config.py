"""SafetyConfig: the limiter's typed configuration, defaults and why.

Velocity and acceleration defaults are read from the simulated base's own
envelope (telesocial/robot.py RobotLimits, the one source of truth, as the
expert pilot's are): the limiter must never ask for more than the base can do,
and asking for less would make live runs differ from the world the expert
demonstrates in. A real base sets its own in a --safety-config file.

    parameter              default   why
    v_min, v_max           RobotLimits (-0.2, and 0.6 or 1.2 m/s as the world has it):
                                     slow short reversing (no rear camera); top speed
    omega_max              1.2 rad/s RobotLimits: faster blurs the pilot's video
    accel                  0.6 m/s²  RobotLimits: a tall top-heavy base speeds up gently
    decel                  1.2 m/s²  RobotLimits: it brakes twice as hard as it speeds up;
                                     the watchdog ramp uses it (0.6 m/s → 0 in 0.5 s)
                                     (ramp_time: the longest such ramp, from v_max)
    alpha                  2.5 rad/s² RobotLimits angular acceleration, both ways
    period                 0.05 s    the 20 Hz output timer (DESIGN: base/cmd_vel 20 Hz)
    tick_on_command        true      a fresh command ticks at once and the timer starts again
                                     there (a command waits for no timer; the rate stays 20 Hz
                                     while commands keep pace); false: the timer alone
    max_dt                 0.2 s     a late tick may move at most this much time's worth of
                                     acceleration: a stalled timer must not allow a jump
    fresh_time             0.25 s    a command source counts for this long after its last
                                     message: 2.5 periods of the 10 Hz pilot/policy, so one
                                     lost message does not stop the robot, two do
    perception_timeout     0.5 s     perception (tracks or raw laser) older than this means
                                     the limiter is blind: stop (or creep)
    stale_perception       "stop"    blind means stop; "creep" allows creep_v / creep_omega
    creep_v, creep_omega   0.05, 0.3 slow enough that a person can always step aside
    stop_distance          0.6 m     person centre this close in the direction of motion:
                                     no motion that way. Contact is at 0.55 m (robot radius
                                     0.3 + person radius 0.25); the slow zone keeps the speed
                                     near it so low that braking takes < 1 cm
    stop_half_width        0.55 m    only people whose lateral offset is under the contact
                                     distance are in the path
    slow_distance          1.5 m     the speed cap grows linearly from slow_min_v at
                                     stop_distance to v_max here (the pilot's social
                                     distance is 1.3 m, so joining a group is slowed only a
                                     little)
    slow_min_v             0.1 m/s   the cap at the edge of the stop zone (stops in 4 mm)
    stop_rotation          false     rotation in place sweeps no new floor: allowed in the
                                     stop zone unless this is set
    hard_stop              true      a person in the stop zone ahead brakes at once (command
                                     0, the base brakes as hard as it can) instead of ramping
                                     at decel: the stop zone is the case braking is for
    max_plausible_v        2.0 m/s   a command beyond these is not a fast command but a
    max_plausible_omega    6.0 rad/s broken one: rejected, counted, never clamped into range
    reset_via_topic        false     an EStop(engage=false) on safety/estop is ignored and
                                     counted; the one reset path is the safety/control
                                     {"op": "reset"} query, which answers the operator
    clock_timeout          0.5 s     (wall, monotonic) with a simulator's clock, sim time that
                                     has not moved for this long (or 3 ticks at a slow
                                     --speed, whichever is longer) means the simulator is
                                     paused or dead: stop at once. Everything else above is
                                     in the stack's time, which a dead simulator freezes
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from telesocial.robot import RobotLimits

_BASE = RobotLimits()

StalePerception = Literal["stop", "creep"]


@dataclass(frozen=True)
class SafetyConfig:
    v_min: float = _BASE.v_min
    v_max: float = _BASE.v_max
    omega_max: float = _BASE.omega_max
    accel: float = _BASE.accel
    decel: float = _BASE.decel
    alpha: float = _BASE.alpha
    period: float = 0.05
    tick_on_command: bool = True
    max_dt: float = 0.2
    fresh_time: float = 0.25
    perception_timeout: float = 0.5
    stale_perception: StalePerception = "stop"
    creep_v: float = 0.05
    creep_omega: float = 0.3
    stop_distance: float = 0.6
    stop_half_width: float = 0.55
    slow_distance: float = 1.5
    slow_min_v: float = 0.1
    stop_rotation: bool = False
    hard_stop: bool = True
    max_plausible_v: float = 2.0
    max_plausible_omega: float = 6.0
    reset_via_topic: bool = False
    clock_timeout: float = 0.5

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        if not self.v_min <= 0.0 <= self.v_max:
            raise ValueError(f"need v_min <= 0 <= v_max, got [{self.v_min}, {self.v_max}]")
        positive = (
            "omega_max accel decel alpha period max_dt fresh_time perception_timeout "
            "clock_timeout stop_distance stop_half_width max_plausible_v max_plausible_omega"
        )
        for name in positive.split():
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.slow_distance < self.stop_distance:
            raise ValueError("slow_distance must be at least stop_distance")
        for name in ("creep_v", "creep_omega", "slow_min_v"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_dt < self.period:
            raise ValueError("max_dt must be at least one period")

    @property
    def ramp_time(self) -> float:
        """Longest watchdog ramp: the fastest speed either way down to zero at decel."""
        return max(self.v_max, -self.v_min) / self.decel
