"""The robot base's physical envelope, shared by everything that must respect it.

The simulated world moves the base within these limits, the expert pilot plans
within them and the safety limiter enforces them. It lives here, not in the
simulator, because a real robot's driver and safety layer need the same numbers
and nothing of the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass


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
