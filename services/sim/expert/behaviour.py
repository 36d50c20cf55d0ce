"""What every task behaviour shares: the interface, and how the pilot sees conversations.

A behaviour reads the state (and the pilot's `View` of it) and returns an `Intent`, once
per step; one module per task (group.py, follow.py, approach.py), registered by task
name in pilot.py.
"""

from __future__ import annotations

import math

from services.sim.expert.config import PilotConfig
from services.sim.expert.geometry import Circle, OSpace, estimate_ospace
from services.sim.expert.heading import Keepout
from services.sim.expert.navigator import PASS_SLACK, Intent, Navigator, View
from services.sim.state import Person, WorldState

#: Moves (m, |dx| + |dy|) and turns (rad) smaller than this are sway, not a new o-space.
SWAY = 0.02


class Behaviour:
    """A task's intent, step by step. `reset` at an episode's start."""

    def __init__(self, cfg: PilotConfig) -> None:
        self.cfg = cfg

    def reset(self, state: WorldState) -> None:
        raise NotImplementedError

    def intent(self, state: WorldState, view: View, nav: Navigator) -> Intent:
        raise NotImplementedError

    def ospace(self) -> OSpace | None:
        """The o-space the pilot currently has in mind (for the wizard's cut-through)."""
        return None


def group_members(state: WorldState, person_id: int | None) -> list[Person]:
    """The people in `person_id`'s conversation (the pilot knows who talks to whom)."""
    if person_id is None:
        return []
    group = state.group_of(person_id)
    ids = group.members if group is not None else [person_id]
    return [p for p in state.people if p.id in ids]


def observed_ospace(members: list[Person], cfg: PilotConfig) -> OSpace | None:
    """The o-space estimated from members standing still (a walker's heading is their path,
    not their conversation); from everyone if nobody stands."""
    if not members:
        return None
    still = [p for p in members if math.hypot(p.vx, p.vy) < cfg.walking_speed] or members
    return estimate_ospace([(p.x, p.y) for p in still], [p.theta for p in still], cfg.prior_radius)


class OSpaceTracker:
    """`observed_ospace` for one group, estimated again only when someone in it moved or
    turned (standing people mostly stand still: most steps reuse the last estimate)."""

    def __init__(self, cfg: PilotConfig) -> None:
        self.cfg = cfg
        self._seen: list[tuple[int, float, float, float, bool]] = []
        self._space: OSpace | None = None

    def __call__(self, members: list[Person]) -> OSpace | None:
        walking = self.cfg.walking_speed
        seen = [(p.id, p.x, p.y, p.theta, math.hypot(p.vx, p.vy) < walking) for p in members]
        if len(seen) == len(self._seen) and all(
            a[0] == b[0]
            and a[4] == b[4]
            and abs(a[1] - b[1]) + abs(a[2] - b[2]) < SWAY
            and abs(a[3] - b[3]) < SWAY
            for a, b in zip(seen, self._seen, strict=True)
        ):
            return self._space
        self._seen = seen
        self._space = observed_ospace(members, self.cfg)
        return self._space


def ospace_disc(space: OSpace, members: list[Person], clearance: float) -> Circle:
    """The disc a path keeps out of: the o-space and its members, with room to pass them."""
    reach = max((math.hypot(p.x - space.cx, p.y - space.cy) for p in members), default=0.0)
    return (space.cx, space.cy, max(reach, space.radius) + clearance)


def other_keepouts(
    state: WorldState, view: View, skip: set[int], cfg: PilotConfig
) -> list[Keepout]:
    """What a path keeps out of, besides the people of `skip`: furniture legs, other
    conversations (never crossed) and people standing alone. The soft radius is the
    clearance the planner keeps; the hard one the least a robot already closer accepts:
    body to body plus the brake's margin and PASS_SLACK (a conversation's o-space is
    never entered)."""
    out = list(view.furniture)
    grouped: set[int] = set(skip)
    for group in state.groups:
        if grouped.intersection(group.members):
            continue
        members = [p for p in state.people if p.id in group.members]
        space = observed_ospace(members, cfg)
        if space is not None and len(members) > 1:
            x, y, r = ospace_disc(space, members, cfg.ospace_clearance)
            out.append(Keepout(x, y, r, r))
            grouped.update(group.members)
    standing = set(view.standing_ids)
    for p in state.people:
        if p.id not in grouped and p.id in standing:
            hard = state.robot.radius + p.radius + cfg.collision_margin + PASS_SLACK
            out.append(Keepout(p.x, p.y, max(cfg.path_clearance, hard), hard))
    return out


def other_circles(state: WorldState, view: View, skip: set[int], cfg: PilotConfig) -> list[Circle]:
    """Discs a path must go round: `other_keepouts` at their soft radius."""
    return [(k.x, k.y, k.soft) for k in other_keepouts(state, view, skip, cfg)]
