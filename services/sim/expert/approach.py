"""The approach task (feature-relevance §2.1): to the target and back, round the confederates."""

from __future__ import annotations

import math
from typing import Literal

from services.sim.expert.behaviour import Behaviour, observed_ospace, ospace_disc
from services.sim.expert.control import Pose
from services.sim.expert.geometry import Circle, OSpace, clamp_to_bounds, in_bounds
from services.sim.expert.navigator import Intent, Navigator, View
from services.sim.state import Person, WorldState

Leg = Literal["go", "wait", "return", "done"]


class ApproachBehaviour(Behaviour):
    """Go to the target (round the confederates), pause in front of them, go back."""

    def reset(self, state: WorldState) -> None:
        robot = state.robot
        self.start: Pose = (
            state.start if state.start is not None else (robot.x, robot.y, robot.theta)
        )
        self.leg: Leg = "go"
        self._wait_until = math.inf
        self._front: tuple[float, float] | None = None
        self.space: OSpace | None = None

    def ospace(self) -> OSpace | None:
        return self.space

    def intent(self, state: WorldState, view: View, nav: Navigator) -> Intent:
        cfg = self.cfg
        target = state.person(state.target_id) if state.target_id is not None else None
        self._advance_leg(state.t, nav)
        circles: list[Circle] = list(view.clutter_circles)
        self.space = None
        for group in state.groups:
            members = [p for p in state.people if p.id in group.members and p is not target]
            space = observed_ospace(members, cfg)
            if space is not None and len(members) > 1:
                # Round the conversation, and never between or close behind its members.
                self.space = self.space or space
                circles.append(ospace_disc(space, members, cfg.ospace_clearance))
        circles += [(p.x, p.y, cfg.path_clearance) for p in state.people]
        if self.leg in ("return", "done") or target is None:
            return Intent(goal=self.start, circles=circles, may_overshoot=self.leg != "done")
        spot = self._spot(target, circles, view)
        goal = (*spot, math.atan2(target.y - spot[1], target.x - spot[0]))
        return Intent(goal=goal, circles=circles)

    def _spot(self, target: Person, circles: list[Circle], view: View) -> tuple[float, float]:
        """Where to stop: `approach_distance` in front of the target, or as near the front
        as is clear of the confederates' o-space, other people and furniture (the target's
        front may face straight into the others' conversation)."""
        cfg = self.cfg
        if self._front is not None and self._clear(self._front, target, circles, view):
            return self._front
        best: tuple[float, float] | None = None
        for k in range(0, 19):
            offset = math.radians(10.0 * ((k + 1) // 2)) * (1 if k % 2 else -1)
            heading = target.theta + offset
            point = (
                target.x + cfg.approach_distance * math.cos(heading),
                target.y + cfg.approach_distance * math.sin(heading),
            )
            if self._clear(point, target, circles, view):
                best = point
                break
        if best is None:
            front = target.theta
            best = clamp_to_bounds(
                target.x + cfg.approach_distance * math.cos(front),
                target.y + cfg.approach_distance * math.sin(front),
                view.bounds,
            )
        self._front = best
        return best

    @staticmethod
    def _clear(
        point: tuple[float, float], target: Person, circles: list[Circle], view: View
    ) -> bool:
        x, y = point
        return in_bounds(x, y, view.bounds) and all(
            math.hypot(x - cx, y - cy) >= r
            for cx, cy, r in circles
            if (cx, cy) != (target.x, target.y)
        )

    def _advance_leg(self, t: float, nav: Navigator) -> None:
        if self.leg == "go" and nav.arrived:
            self.leg, self._wait_until = "wait", t + self.cfg.wait_time
        elif self.leg == "wait" and t >= self._wait_until:
            self.leg = "return"
            nav.forget_goal()
        elif self.leg == "return" and nav.arrived:
            self.leg = "done"
