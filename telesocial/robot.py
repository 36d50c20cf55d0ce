"""The robot base's physical envelope, shared by everything that must respect it.

The simulated world moves the base within these limits, the expert pilot plans
within them and the safety limiter enforces them. It lives here, not in the
simulator, because a real robot's driver and safety layer need the same numbers
and nothing of the simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def ramp(current: float, target: float, accel: float, decel: float, dt: float) -> float:
    """`current` moved towards `target` over `dt`: |value| grows at most `accel`·dt and
    shrinks at most `decel`·dt.

    Through zero (forward to reverse) it brakes to a stop at `decel` and spends the
    rest of the step speeding up at `accel`, as a base does. The one rule for the
    base itself (the simulated world), the safety limiter and the expert's hand.
    """
    if current * target < 0:
        t_stop = abs(current) / decel
        if t_stop >= dt:
            return current - math.copysign(decel * dt, current)
        rest = min(abs(target), accel * (dt - t_stop))
        return math.copysign(rest, target)
    if abs(target) > abs(current):
        return current + max(-accel * dt, min(accel * dt, target - current))
    return current + max(-decel * dt, min(decel * dt, target - current))


def slew(current: float, target: float, rate: float, dt: float) -> float:
    """`current` moved towards `target` by at most `rate`·dt (the turn rate's ramp)."""
    return current + max(-rate * dt, min(rate * dt, target - current))


@dataclass(frozen=True)
class RobotLimits:
    """The base's velocity and acceleration envelope (a TERESA-like telepresence base)."""

    # Reversing is slow and short: the base has no rear camera for the pilot.
    v_min: float = -0.2
    # A brisk walk. The base must keep up with people walking at up to 1.2 m/s (the follow
    # task, DBSoC §II-B) and close a gap behind them, so its top speed is about theirs, as
    # on robots built to follow or guide people (0.6 m/s would fall behind any walker
    # faster than a stroll). Near people the pilot drives far slower than this itself:
    # PilotConfig.cruise_speed, slow_speed. Reverse, turn rate and accelerations are
    # unchanged: they are about stability and the pilot's video, not about keeping up.
    v_max: float = 1.2
    # Turning faster blurs the pilot's video and unsettles people nearby.
    omega_max: float = 1.2
    # A tall, top-heavy base speeds up gently so it does not rock.
    accel: float = 0.6
    # It brakes twice as hard as it speeds up: stopping for people is the safety case.
    decel: float = 1.2
    # Angular acceleration: reaches full turn rate in about half a second.
    alpha: float = 2.5
    # Footprint radius of a TERESA-sized round base.
    radius: float = 0.3

    def __post_init__(self) -> None:
        if not self.v_min <= 0.0 <= self.v_max:
            raise ValueError(f"need v_min <= 0 <= v_max, got [{self.v_min}, {self.v_max}]")
        for name in ("omega_max", "accel", "decel", "alpha", "radius"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    def clamp(self, v: float, omega: float) -> tuple[float, float]:
        """(v, ω) inside the velocity envelope."""
        return min(self.v_max, max(self.v_min, v)), min(self.omega_max, max(-self.omega_max, omega))

    def ramp(
        self, v: float, omega: float, v_target: float, omega_target: float, dt: float
    ) -> tuple[float, float]:
        """The velocities one step of `dt` can reach from (v, ω) towards the targets."""
        return (
            ramp(v, v_target, self.accel, self.decel, dt),
            slew(omega, omega_target, self.alpha, dt),
        )
