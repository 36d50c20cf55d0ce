"""The group task (DBSoC §II-A): join the target's conversation and keep a good place in it."""

from __future__ import annotations

import logging
import math

import numpy as np

from services.sim.expert.behaviour import (
    Behaviour,
    OSpaceTracker,
    group_members,
    ospace_disc,
    other_circles,
)
from services.sim.expert.geometry import (
    OSpace,
    RingRules,
    RingSpot,
    assess_spot,
    best_ring_spot,
    clamp_to_bounds,
)
from services.sim.expert.navigator import Intent, Navigator, View
from services.sim.state import Person, WorldState

log = logging.getLogger(__name__)

#: People who moved less than this (|dx| + |dy|) since the last look round have not moved.
SCENE_MOVED = 0.1


class GroupBehaviour(Behaviour):
    """Join the target's conversation: a spot on its circle, in the largest gap, facing in.

    While people in the group walk (joining, leaving, re-forming) the pilot holds its
    spot and its idea of the o-space, as a person waits for a group to re-form, unless a
    member walks at it (then it makes way). Once the group has stood still for a moment
    it looks again: it moves only if its spot went bad or a much better one appeared.
    """

    def reset(self, state: WorldState) -> None:
        self._estimate = OSpaceTracker(self.cfg)
        self.space: OSpace | None = None
        self.spot: RingSpot | None = None
        self._members: frozenset[int] = frozenset()
        self._still_since: float | None = None
        self._yielded_at = -math.inf
        self._moving_since = 0.0
        self._was_settled = False
        self._scanned_at = -math.inf
        self._scene: list[tuple[float, float]] = []
        self.replans = 0
        #: Why the spot last changed, for logs and debugging.
        self.last_reason = ""

    def ospace(self) -> OSpace | None:
        return self.space

    def intent(self, state: WorldState, view: View, nav: Navigator) -> Intent:
        cfg = self.cfg
        members = group_members(state, state.target_id)
        raw = self._estimate(members)
        if raw is None:
            return Intent(goal=None)
        walking = [p for p in members if math.hypot(p.vx, p.vy) >= cfg.walking_speed]
        settled = self._settled(state.t, bool(walking))
        self._update_space(raw, members, settled)
        space = self.space
        assert space is not None
        standing = [p for p in members if p not in walking] or members
        angles = [math.atan2(p.y - space.cy, p.x - space.cx) for p in standing]
        rules = self._rules(view)
        if self.spot is None:
            self._take(self._best(space, angles, view.standing, view, rules), state.t)
        elif settled:
            self._reconsider(space, angles, view, rules, state.t)
        elif walking:
            self._make_way(space, angles, walking, view, rules, state.t)
        if self.spot is None:
            return Intent(goal=None)
        # The spot stays put (hysteresis); the heading follows the o-space.
        goal = (
            self.spot.x,
            self.spot.y,
            math.atan2(space.cy - self.spot.y, space.cx - self.spot.x),
        )
        # Round the conversation's space, and round each member too: the spot is on their
        # circle, so the last leg comes in from outside it, between two of them.
        circles = [ospace_disc(space, standing, cfg.ospace_clearance)]
        circles += [(p.x, p.y, cfg.path_clearance) for p in members]
        circles += other_circles(state, view, {p.id for p in members}, cfg)
        return Intent(goal=goal, circles=circles)

    def _settled(self, t: float, walking: bool) -> bool:
        """Whether nobody in the group has walked for `group_settle_time`."""
        if walking:
            if self._still_since is not None:
                self._moving_since = t
            self._still_since = None
        elif self._still_since is None:
            self._still_since = t
        return self._still_since is not None and t - self._still_since >= self.cfg.group_settle_time

    def _update_space(self, raw: OSpace, members: list[Person], settled: bool) -> None:
        """Low-pass the estimate while the group stands; hold it while it moves; start
        afresh when the group has re-formed or its membership changed."""
        ids = frozenset(p.id for p in members)
        fresh = self.space is None or ids != self._members or (settled and not self._was_settled)
        self._was_settled = settled
        self._members = ids
        if fresh:
            self.space = raw
        elif settled:
            a = min(1.0, self.cfg.dt / self.cfg.centre_smoothing)
            s = self.space
            assert s is not None
            self.space = OSpace(
                s.cx + a * (raw.cx - s.cx),
                s.cy + a * (raw.cy - s.cy),
                s.radius + a * (raw.radius - s.radius),
            )

    def _rules(self, view: View) -> RingRules:
        cfg = self.cfg
        return RingRules(
            social_distance=cfg.social_distance,
            max_ring_offset=cfg.max_ring_offset,
            ring_offset_cost=cfg.ring_offset_cost,
            travel_cost=cfg.travel_cost,
            bounds=view.bounds,
            clutter_distance=cfg.wall_margin,
        )

    def _best(
        self, space: OSpace, angles: list[float], people: np.ndarray, view: View, rules: RingRules
    ) -> RingSpot | None:
        best = best_ring_spot(
            space,
            np.array(angles),
            people,
            view.clutter,
            view.pose[:2],
            rules,
            self.cfg.candidate_step,
        )
        return best if best is not None else self._fallback(space, angles, view, rules)

    def _take(self, spot: RingSpot | None, t: float, why: str = "first look") -> None:
        if spot is None:
            return
        self.last_reason = why
        log.debug(
            "group spot (%.2f, %.2f), gap %.0f°: %s", spot.x, spot.y, math.degrees(spot.gap), why
        )
        self.spot = spot
        self._scanned_at = t
        self.replans += 1

    def _reconsider(
        self, space: OSpace, angles: list[float], view: View, rules: RingRules, t: float
    ) -> None:
        """Keep the spot unless it went bad or a much better one turned up (hysteresis)."""
        cfg = self.cfg
        assert self.spot is not None
        current, wanted = assess_spot(
            self.spot.x, self.spot.y, space, angles, view.standing_xy, view.pose[:2], rules
        )
        fault = self._fault(current, wanted)
        # Looking round costs: at most once a scan period, and, unless the spot went bad,
        # only when someone has moved since the last look.
        if t - self._scanned_at < cfg.scan_period or not (fault or self._scene_moved(view)):
            return
        self._scanned_at = t
        self._scene = list(view.standing_xy)
        best = self._best(space, angles, view.standing, view, rules)
        if best is not None and (fault or best.score >= current.score + cfg.replan_margin):
            self._take(best, t, fault or "a much better spot")

    def _fault(self, spot: RingSpot, wanted_radius: float) -> str:
        """What makes the current spot bad now, or "" if nothing does."""
        cfg = self.cfg
        if spot.clearance < cfg.social_distance - cfg.clearance_tolerance:
            return f"someone {spot.clearance:.2f} m away"
        if spot.gap < cfg.min_gap_angle:
            return f"a member {math.degrees(spot.gap):.0f}° round the circle"
        if abs(spot.radius - wanted_radius) > cfg.radius_tolerance:
            return f"{spot.radius:.2f} m out where the circle needs {wanted_radius:.2f} m"
        return ""

    def _scene_moved(self, view: View) -> bool:
        """Whether the people standing are not the ones (or not where) they were at the
        last look round."""
        if len(view.standing_xy) != len(self._scene):
            return True
        return any(
            abs(x - a) + abs(y - b) > SCENE_MOVED
            for (x, y), (a, b) in zip(view.standing_xy, self._scene, strict=True)
        )

    def _make_way(
        self,
        space: OSpace,
        angles: list[float],
        walking: list[Person],
        view: View,
        rules: RingRules,
        t: float,
    ) -> None:
        """A member walking at the spot while the group re-forms: step back out of the
        circle to let them by, once; where to stand is for when the group has settled."""
        cfg = self.cfg
        assert self.spot is not None
        sx, sy = self.spot.x, self.spot.y
        heading_here = any(
            math.hypot(sx - p.x, sy - p.y) < cfg.social_distance
            and (sx - p.x) * p.vx + (sy - p.y) * p.vy > 0.0
            for p in walking
        )
        if not heading_here or self._yielded_at >= self._moving_since:
            return
        self._yielded_at = t
        dx, dy = sx - space.cx, sy - space.cy
        d = math.hypot(dx, dy) or 1.0
        out = max(d, space.radius) + cfg.make_way_distance
        x, y = clamp_to_bounds(space.cx + out * dx / d, space.cy + out * dy / d, rules.bounds)
        spot, _ = assess_spot(x, y, space, angles, view.standing_xy, view.pose[:2], rules)
        self._take(spot, t, "make way")

    def _fallback(
        self, space: OSpace, angles: list[float], view: View, rules: RingRules
    ) -> RingSpot | None:
        """No admissible spot (a crowded corner): the middle of the largest gap, as far out
        as the pilot will stand, clamped into the room."""
        if len(angles) == 0:
            return None
        order = np.sort(np.array(angles))
        gaps = np.diff(np.concatenate([order, order[:1] + 2 * math.pi]))
        k = int(np.argmax(gaps))
        a = float(order[k] + gaps[k] / 2)
        r = space.radius + rules.max_ring_offset
        x, y = clamp_to_bounds(space.cx + r * math.cos(a), space.cy + r * math.sin(a), rules.bounds)
        spot, _ = assess_spot(x, y, space, angles, view.standing_xy, view.pose[:2], rules)
        return spot
