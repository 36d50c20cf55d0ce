"""Known-bad drivers: the expert made worse on purpose, and a random walk.

They exist to check the judges. A metric or a score that cannot put the expert
above the expert with noisy commands, above the expert half a second late, above
a random walk, cannot be trusted to rank policies either
(tests/test_social_score_ranking.py).

Driver specs, usable wherever `trial` takes a driver:

    expert:noise=0.1          the expert's (v, ω) plus Gaussian noise, σ = 0.1 m/s
                              and 0.1 rad/s, drawn each tick
    expert:delay=0.5          the expert's command of 0.5 s ago (a slow link:
                              the remote pilot's own lag)
    expert:noise=0.1,delay=0.5  both
    random                    a random walk in (v, ω): each tick adds N(0, 0.05 m/s)
                              and N(0, 0.15 rad/s), kept inside the base's envelope;
                              it ignores everyone

The degraded command goes to the safety limiter like any driver's; the expert's
own command stays the label of the state (what a correction loop would record).
Noise comes from its own stream of (seed, episode), so every degraded driver sees
the same draws on the same episode.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from services.policy.base import LIMITS

EXPERT = "expert"
RANDOM = "random"
RANDOM_STEP = (0.05, 0.15)  # σ per tick of the random walk's v (m/s) and ω (rad/s)


@dataclass(frozen=True)
class Degradation:
    noise: float = 0.0  # σ of the per-tick noise on v (m/s) and ω (rad/s)
    delay_s: float = 0.0  # the command executed is the expert's of this long ago
    random_walk: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise) and 0.0 <= self.noise <= 2.0):
            raise ValueError(f"noise must be in [0, 2], got {self.noise!r}")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 10.0):
            raise ValueError(f"delay must be in [0, 10] s, got {self.delay_s!r}")


def parse_degraded(spec: str) -> Degradation | None:
    """The degradation `spec` names (module docstring); None for a spec that is not one
    (the plain expert, or a policy); ValueError for a malformed one."""
    if spec == RANDOM:
        return Degradation(random_walk=True)
    name, sep, options = spec.partition(":")
    if name != EXPERT or not sep:
        return None
    fields: dict[str, float] = {}
    for item in options.split(","):
        key, eq, value = item.partition("=")
        if key not in ("noise", "delay") or not eq:
            raise ValueError(
                f"driver {spec!r}: options are noise=SIGMA and delay=SECONDS, got {item!r}"
            )
        try:
            fields[key] = float(value)
        except ValueError:
            raise ValueError(f"driver {spec!r}: {key} is not a number: {value!r}") from None
    return Degradation(noise=fields.get("noise", 0.0), delay_s=fields.get("delay", 0.0))


def is_expert_driven(spec: str) -> bool:
    """Whether `spec` is driven by the expert pilot's commands (plain or degraded), so
    that no policy is loaded for it."""
    return spec == EXPERT or parse_degraded(spec) is not None


class DegradedPilot:
    """One episode's degraded commands: `command(v, ω)` → what is executed instead."""

    def __init__(self, rule: Degradation, dt: float, seed: int, episode: int) -> None:
        self.rule = rule
        self.rng = np.random.default_rng([seed, episode, 11])
        steps = round(rule.delay_s / dt)
        self.history: deque[tuple[float, float]] = deque(maxlen=steps + 1)
        self.walk = (0.0, 0.0)

    def command(self, v: float, omega: float) -> tuple[float, float]:
        if self.rule.random_walk:
            dv, dw = self.rng.normal(0.0, RANDOM_STEP)
            v = min(max(self.walk[0] + dv, LIMITS.v_min), LIMITS.v_max)
            omega = min(max(self.walk[1] + dw, -LIMITS.omega_max), LIMITS.omega_max)
            self.walk = (float(v), float(omega))
            return self.walk
        self.history.append((v, omega))
        # Until the link has carried `delay` worth of commands, the base holds still.
        late = self.history[0] if len(self.history) == self.history.maxlen else (0.0, 0.0)
        v, omega = late
        if self.rule.noise > 0:
            nv, nw = self.rng.normal(0.0, self.rule.noise, size=2)
            v, omega = v + nv, omega + nw
        v = min(max(v, LIMITS.v_min), LIMITS.v_max)
        omega = min(max(omega, -LIMITS.omega_max), LIMITS.omega_max)
        return float(v), float(omega)
