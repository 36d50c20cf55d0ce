"""The paper's hard-coded controller (§IV-C): the closest person is the sole target;
keep ρ = 1.3 m from them (standard proxemics) at φ = 0 (facing them).

A proportional controller on the closest track: ω = k_φ·φ, and v = k_ρ·(ρ − 1.3)
scaled by cos φ (it drives only once roughly facing the person, and never
drives off sideways), both clipped to the base's envelope. It ignores the
pilot's target and everyone else: that is the point of the baseline. With
nobody in view it stands still. Stateless, so `reset` has nothing to forget.

    field                    default     why
    distance                 1.3 m       the paper's social distance
    bearing                  0 rad       face the person
    k_rho                    1.0 /s      0.3 m of error asks 0.3 m/s: brisk, yet smooth
                                         without leaning on the acceleration limits
    k_phi                    1.5 /s      under the ~1.6 at which a ~0.1 s loop delay makes
                                         the heading ring (the expert's k_alpha)
    v_min, v_max, omega_max  RobotLimits −0.2…1.2 m/s, 1.2 rad/s: it keeps up with walkers
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.messages import Tracks
from services.policy.base import LIMITS, Policy, clip_command
from services.policy.registry import register
from telesocial.config import ConfigError


@dataclass(frozen=True)
class HardcodedConfig:
    distance: float = 1.3
    bearing: float = 0.0
    k_rho: float = 1.0
    k_phi: float = 1.5
    v_min: float = LIMITS.v_min
    v_max: float = LIMITS.v_max
    omega_max: float = LIMITS.omega_max

    def __post_init__(self) -> None:
        if not self.distance > 0:
            raise ConfigError("distance", f"must be > 0, got {self.distance!r}")
        if not abs(self.bearing) <= math.pi:
            raise ConfigError("bearing", f"must be in [-pi, pi], got {self.bearing!r}")
        for name in ("k_rho", "k_phi"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be > 0, got {getattr(self, name)!r}")
        if not LIMITS.v_min <= self.v_min <= 0.0 <= self.v_max <= LIMITS.v_max:
            raise ConfigError(
                "v_max",
                f"need {LIMITS.v_min} <= v_min <= 0 <= v_max <= {LIMITS.v_max}, "
                f"got [{self.v_min}, {self.v_max}]",
            )
        if not 0 < self.omega_max <= LIMITS.omega_max:
            raise ConfigError(
                "omega_max", f"must be in (0, {LIMITS.omega_max}], got {self.omega_max!r}"
            )


@register("hardcoded")
class HardcodedPolicy(Policy):
    Config = HardcodedConfig
    config: HardcodedConfig

    def reset(self) -> None:
        pass

    def act(self, tracks: Tracks) -> tuple[float, float]:
        if not tracks.tracks:
            return 0.0, 0.0
        c = self.config
        closest = min(tracks.tracks, key=lambda t: (t.rho, t.id))
        error = math.remainder(closest.phi - c.bearing, math.tau)
        omega = min(max(c.k_phi * error, -c.omega_max), c.omega_max)
        v = c.k_rho * (closest.rho - c.distance) * max(0.0, math.cos(error))
        v = min(max(v, c.v_min), c.v_max)
        return clip_command(v, omega)

    def predict(self, messages: Sequence[Tracks]) -> np.ndarray:
        return np.array([self.act(m) for m in messages], dtype=np.float64).reshape(-1, 2)
