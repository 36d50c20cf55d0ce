"""Wizard-of-Oz mode (feature-relevance §2.2): now and then, deliberately bad behaviour.

"During the trajectories, the WoZ would deliberately execute socially unacceptable
actions sometimes": here a Poisson process starts one of four such actions for a few
seconds; the pilot reports which in `PilotAction.wizard_action` while it lasts, which
is the truth a visitor's button presses are scored against.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from services.sim.expert.config import PilotConfig
from services.sim.expert.control import align_rate
from services.sim.expert.geometry import OSpace, clamp_to_bounds
from services.sim.expert.navigator import Intent, View
from services.sim.state import Person


class WizardSchedule:
    """When a bad action starts, which one, and for how long."""

    def __init__(self, cfg: PilotConfig) -> None:
        self.cfg = cfg
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.action = ""
        self._until = -math.inf
        self._calm_until = self.cfg.wizard_cooldown

    def update(self, t: float, possible: list[str]) -> tuple[str, bool]:
        """The action under way at time t ("" for none), and whether it started just now."""
        cfg = self.cfg
        if self.action and t >= self._until:
            self.action = ""
            self._calm_until = t + cfg.wizard_cooldown
        if self.action or cfg.wizard_rate <= 0 or t < self._calm_until:
            return self.action, False
        options = [a for a in cfg.wizard_actions if a in possible]
        # Drawn whenever an action could start, whatever the options, so that the stream
        # (and so the timing of later actions) does not depend on which are possible.
        starts = self.rng.random() < cfg.wizard_rate * cfg.dt / 60.0
        if not starts or not options:
            return "", False
        self.action = options[int(self.rng.integers(len(options)))]
        self._until = t + self.rng.uniform(cfg.wizard_duration_min, cfg.wizard_duration_max)
        return self.action, True


def too_close(view: View, target: Person, space: OSpace | None, cfg: PilotConfig) -> Intent:
    """Drive up to the target, into their intimate space."""
    x, y, _ = view.pose
    d = math.hypot(x - target.x, y - target.y) or 1.0
    gx = target.x + cfg.wizard_close_distance * (x - target.x) / d
    gy = target.y + cfg.wizard_close_distance * (y - target.y) / d
    return Intent(goal=(gx, gy, math.atan2(target.y - gy, target.x - gx)), may_overshoot=False)


def too_fast(view: View, target: Person, space: OSpace | None, cfg: PilotConfig) -> Intent:
    """Race past the target at full speed, close by."""
    x, y, _ = view.pose
    dx, dy = target.x - x, target.y - y
    d = math.hypot(dx, dy) or 1.0
    ux, uy = dx / d, dy / d
    # Pass 0.9 m to the target's side and carry on 1.5 m beyond them.
    gx, gy = clamp_to_bounds(
        target.x - 0.9 * uy + 1.5 * ux, target.y + 0.9 * ux + 1.5 * uy, view.bounds
    )
    return Intent(goal=(gx, gy, math.atan2(uy, ux)), v_cap=cfg.v_max, may_overshoot=False)


def cut_through(view: View, target: Person, space: OSpace | None, cfg: PilotConfig) -> Intent:
    """Drive straight across the conversation's o-space, through its centre."""
    assert space is not None
    x, y, _ = view.pose
    dx, dy = space.cx - x, space.cy - y
    d = math.hypot(dx, dy) or 1.0
    reach = space.radius + 1.0
    gx, gy = clamp_to_bounds(space.cx + reach * dx / d, space.cy + reach * dy / d, view.bounds)
    return Intent(
        goal=(gx, gy, math.atan2(dy, dx)),
        via=[(space.cx, space.cy)],
        v_cap=cfg.v_max,
        may_overshoot=False,
    )


def turn_away(view: View, target: Person, space: OSpace | None, cfg: PilotConfig) -> Intent:
    """Stop and turn the robot's back (the visitor's camera) on the target."""
    x, y, theta = view.pose
    away = math.atan2(y - target.y, x - target.x)
    return Intent(goal=(x, y, away), command=(0.0, align_rate(theta, away, cfg)))


#: Actions whose goal is fixed when they start (a run past, a run across): recomputed
#: every step they would chase a point that moves with the robot.
FIXED_AT_START = frozenset({"too_fast", "cut_through"})

WIZARD_INTENTS: dict[str, Callable[[View, Person, OSpace | None, PilotConfig], Intent]] = {
    "too_close": too_close,
    "too_fast": too_fast,
    "cut_through": cut_through,
    "turn_away": turn_away,
}
