"""The expert pilot: a scripted demonstrator that drives as the human pilot did.

It sees ground truth (a `WorldState`), picks the primary interaction target, decides
where to be (group.py, follow.py, approach.py), drives there (navigator.py,
control.py) through a human hand (human.py), and in Wizard-of-Oz mode misbehaves on
purpose now and then (wizard.py). Deterministic for a seed; about 0.1-0.2 ms a step.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.sim.expert.approach import ApproachBehaviour, Leg
from services.sim.expert.behaviour import Behaviour
from services.sim.expert.config import PilotConfig
from services.sim.expert.control import brake_for_obstacles
from services.sim.expert.follow import FollowBehaviour
from services.sim.expert.group import GroupBehaviour
from services.sim.expert.human import JoystickHand
from services.sim.expert.navigator import Intent, Navigator, View
from services.sim.expert.wizard import FIXED_AT_START, WIZARD_INTENTS, WizardSchedule
from services.sim.state import WorldState

log = logging.getLogger(__name__)

#: One behaviour per task.
BEHAVIOURS: dict[str, Callable[[PilotConfig], Behaviour]] = {
    "group": GroupBehaviour,
    "follow": FollowBehaviour,
    "approach": ApproachBehaviour,
}


@dataclass(frozen=True)
class PilotAction:
    """One step of the pilot's output."""

    v: float
    omega: float
    #: The primary interaction target it selects (published as pilot/target).
    target_id: int | None
    #: The pose it is steering to, world frame (x, y, theta): for truth and metrics.
    goal: tuple[float, float, float] | None
    #: "" normally; otherwise the socially unacceptable action it is performing now.
    wizard_action: str = ""


class ExpertPilot:
    """`reset` at each episode's start, then `act` once per control step (0.1 s)."""

    def __init__(
        self,
        task: Literal["group", "follow", "approach"],
        config: PilotConfig | None = None,
        seed: int = 0,
    ) -> None:
        if task not in BEHAVIOURS:
            raise ValueError(f"unknown task {task!r} (known: {', '.join(sorted(BEHAVIOURS))})")
        self.task = task
        self.config = config if config is not None else PilotConfig()
        self.seed = seed
        self.behaviour: Behaviour = BEHAVIOURS[task](self.config)
        self.navigator = Navigator(self.config)
        self.wizard = WizardSchedule(self.config)
        self.hand = JoystickHand(self.config)
        self._resets = 0
        self._wizard_intent: Intent | None = None

    @property
    def leg(self) -> Leg | Literal[""]:
        """The approach task's leg: "go", "wait", "return", "done"; "" in other tasks."""
        return self.behaviour.leg if isinstance(self.behaviour, ApproachBehaviour) else ""

    @property
    def reaction_delay(self) -> float:
        """This episode's reaction delay, seconds."""
        return self.hand.delay

    def reset(self, state: WorldState, seed: int | None = None) -> None:
        """A new episode. Without a seed, the next of the constructor seed's episodes."""
        if seed is None:
            sequence = np.random.SeedSequence([self.seed, self._resets])
        else:
            sequence = np.random.SeedSequence(seed)
        self._resets += 1
        # One stream per component, so that, e.g., WoZ on or off leaves the noise alike.
        nav_seq, hand_seq, wizard_seq = sequence.spawn(3)
        self.behaviour.reset(state)
        self.navigator.reset(np.random.default_rng(nav_seq))
        self.hand.reset(np.random.default_rng(hand_seq))
        self.wizard.reset(np.random.default_rng(wizard_seq))
        self._wizard_intent = None

    def act(self, state: WorldState) -> PilotAction:
        cfg = self.config
        view = View.of(state, cfg, cfg.anticipation * self.hand.delay)
        intent, wizard = self._intent(state, view)
        if intent.command is not None:
            v, omega = intent.command
        else:
            v, omega = self.navigator.steer(intent, view, state.t)
        robot = state.robot
        v = brake_for_obstacles(
            v,
            (robot.x, robot.y, robot.theta),
            robot.radius,
            view.obstacles,
            view.room,
            cfg,
            self.hand.delay + cfg.dt,
            omega,
        )
        v, omega = self.hand.apply(v, omega)
        # A last-instant reflex on what the base actually gets: the considered brake above
        # acts a reaction delay late, and a hand wobbles; this one never lets it touch.
        pose = (robot.x, robot.y, robot.theta)
        v = brake_for_obstacles(
            v, pose, robot.radius, view.obstacles, view.room, cfg, cfg.dt, omega
        )
        return PilotAction(
            v=v, omega=omega, target_id=state.target_id, goal=intent.goal, wizard_action=wizard
        )

    def _intent(self, state: WorldState, view: View) -> tuple[Intent, str]:
        """The behaviour's intent, or the wizard's while a bad action is under way."""
        target = state.person(state.target_id) if state.target_id is not None else None
        space = self.behaviour.ospace()
        possible = [] if target is None else ["too_close", "too_fast", "turn_away"]
        if target is not None and space is not None:
            possible.append("cut_through")
        was = self.wizard.action
        action, started = self.wizard.update(state.t, possible)
        # The behaviour runs every step, so that it keeps track (of the pair, of the group)
        # while the wizard drives, and picks up from the present when it hands back.
        normal = self.behaviour.intent(state, view, self.navigator)
        if action != was:
            self.navigator.forget_goal()
            if action:
                log.debug("wizard: %s at t=%.1f", action, state.t)
        if not action or target is None:
            self._wizard_intent = None
            return normal, ""
        if started or action not in FIXED_AT_START or self._wizard_intent is None:
            self._wizard_intent = WIZARD_INTENTS[action](view, target, space, self.config)
        return self._wizard_intent, action
