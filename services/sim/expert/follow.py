"""The follow task (DBSoC §II-B): follow the pair, keeping them in the camera."""

from __future__ import annotations

import math

from services.sim.expert.behaviour import Behaviour, group_members, other_circles
from services.sim.expert.control import Pose, clip, cone_gate, social_speed_cap
from services.sim.expert.geometry import (
    Circle,
    OSpace,
    arc_detour,
    cuts,
    path_length,
    ring_radius_at,
)
from services.sim.expert.navigator import Intent, Navigator, View
from services.sim.state import Person, WorldState, wrap_angle

#: Off the radial by this much, a robot touching a disc slides round it and away.
SLIDE_ANGLE = math.radians(70.0)
#: Once the pair is this share of the half-FOV off the heading, looking at them comes first.
FOV_GUARD = 0.7
#: The line of sight's turn rate is figured as if the pair were at least this far away.
LOOK_MIN_RANGE = 0.8
#: A slide off a disc this far off the pair goes ahead even when they are leaving the view.
SLIDE_LOOK_LIMIT = math.radians(60.0)
#: A slide ends this far outside the disc, not on its edge: a detour planned from the
#: very edge heads back in at the first turn, and slide and detour take turns for seconds.
SLIDE_EXIT_MARGIN = 0.1
#: The heading error up to which a committed detour drives (it turns first beyond it).
COMMITTED_CONE = math.radians(25.0)


class FollowBehaviour(Behaviour):
    """Follow the pair: head for their centre, keep the social distance, match their pace."""

    def reset(self, state: WorldState) -> None:
        self.velocity = (0.0, 0.0)
        self.centre: tuple[float, float] | None = None
        self.desired = self.cfg.follow_distance
        self._detour: list[tuple[float, float]] = []
        self._detour_disc: Circle = (0.0, 0.0, 0.0)
        #: Sliding off a disc it is too close to (which must not wait for the pair).
        self._sliding = False
        self._slide_from = (0.0, 0.0)
        #: The detour planned as a slide ended: taken as planned, even off the pair.
        self._committed = False

    def ospace(self) -> OSpace | None:
        if self.centre is None:
            return None
        return OSpace(self.centre[0], self.centre[1], 0.5)

    def intent(self, state: WorldState, view: View, nav: Navigator) -> Intent:
        cfg = self.cfg
        pair = group_members(state, state.target_id)
        if not pair:
            return Intent(goal=None)
        cx = sum(p.x for p in pair) / len(pair)
        cy = sum(p.y for p in pair) / len(pair)
        vx = sum(p.vx for p in pair) / len(pair)
        vy = sum(p.vy for p in pair) / len(pair)
        a = min(1.0, cfg.dt / cfg.pair_velocity_smoothing)
        self.velocity = (
            self.velocity[0] + a * (vx - self.velocity[0]),
            self.velocity[1] + a * (vy - self.velocity[1]),
        )
        # Lead the pair as the robot's own pose is led: steer for where they are going.
        cx += self.velocity[0] * cfg.follow_lead
        cy += self.velocity[1] * cfg.follow_lead
        self.centre = (cx, cy)
        x, y, theta = view.pose
        rho = math.hypot(cx - x, cy - y)
        if rho < 1e-6:
            return Intent(goal=None, command=(0.0, 0.0))
        ux, uy = (cx - x) / rho, (cy - y) / rho
        # Stand off farther when one of the pair is in line between (one behind the other).
        self.desired = ring_radius_at(
            math.atan2(-uy, -ux),
            OSpace(cx, cy, cfg.follow_distance),
            [(p.x, p.y) for p in pair],
            cfg.follow_clearance,
        )
        goal: Pose = (cx - self.desired * ux, cy - self.desired * uy, math.atan2(uy, ux))
        look, look_rate = self._look_at(state, view, pair, ux, uy)
        circles = other_circles(state, view, {p.id for p in pair}, cfg)
        # What matters is the line of sight to the pair, not to the spot short of them.
        steer = self._detour_heading(view, circles, (cx, cy), look)
        if self._committed:
            # Just slid off a disc: go round it as planned. Turning back to the pair first
            # heads into the disc again, and slide, back-off and turn take turns for seconds.
            pass  # steer stays the detour's
        elif abs(wrap_angle(steer - look)) > cfg.detour_look_limit and rho < cfg.detour_patience:
            # Going round would lose sight of them: hold and watch (the brake keeps the robot
            # off the obstacle) until they are far enough that it must go round.
            steer = look
        elif self._sliding and abs(wrap_angle(steer - look)) >= SLIDE_LOOK_LIMIT:
            # Pinned against it on the pair's side: back off it while turning to them.
            v, omega = self._pursue(view, pair, rho, ux, uy, theta, look, look_rate)
            bx, by = self._slide_from
            ahead = math.cos(theta) * (bx - view.pose[0]) + math.sin(theta) * (by - view.pose[1])
            return Intent(goal=goal, command=(cfg.v_min if ahead > 0.0 else min(v, 0.0), omega))
        elif abs(wrap_angle(look - theta)) > FOV_GUARD * cfg.camera_fov / 2 and not self._sliding:
            # They are about to leave the picture: keeping them in it comes first, so the
            # detour may only lead the heading a little off them (the brake and the slide
            # keep the robot off what it goes round).
            limit = FOV_GUARD * cfg.camera_fov / 2
            steer = look + clip(wrap_angle(steer - look), -limit, limit)
        # A committed detour starts at the disc's edge: turn onto it before driving, or the
        # turn's arc cuts back into the disc.
        cone = COMMITTED_CONE if self._committed else cfg.follow_cone
        command = self._pursue(view, pair, rho, ux, uy, theta, steer, look_rate, cone)
        return Intent(goal=goal, command=command)

    def _detour_heading(
        self, view: View, circles: list[Circle], spot: tuple[float, float], look: float
    ) -> float:
        """`look`, unless furniture or someone standing is in the way to `spot`: then round
        it, on a side chosen once and kept until the way is clear."""
        cfg = self.cfg
        here = view.pose[:2]
        was_sliding, self._sliding = self._sliding, False
        if self._detour and math.dist(self._detour_disc[:2], here) < self._detour_disc[2]:
            # Pushed inside the disc (a brake, a hand): the planned arc would scrape along
            # it, and the brake would hold the robot there; slide off instead (below).
            self._detour = []
        if self._detour:
            while self._detour and math.dist(self._detour[0], here) < cfg.waypoint_radius:
                self._detour.pop(0)
            if not self._detour or not cuts(here, spot, self._detour_disc):
                self._detour = []
        if not self._detour:
            self._committed = False
        if self._detour:
            wx, wy = self._detour[0]
            return math.atan2(wy - here[1], wx - here[0])
        near = [c for c in circles if math.dist(c[:2], here) < cfg.detour_horizon + c[2]]
        blocking = [c for c in near if cuts(here, spot, c)]
        if not blocking:
            return look
        disc = min(blocking, key=lambda c: math.dist(c[:2], here))
        away = math.atan2(here[1] - disc[1], here[0] - disc[0])
        # Hysteresis: a slide starts at the disc's edge and ends a little outside it.
        sliding_off = was_sliding and disc[:2] == self._slide_from
        if math.dist(disc[:2], here) < disc[2] + (SLIDE_EXIT_MARGIN if sliding_off else 0.0):
            # Already too close to go round it by a plan: slide off along its edge (a little
            # outwards), on the side nearer where the pilot wants to look.
            sides = (away + SLIDE_ANGLE, away - SLIDE_ANGLE)
            self._sliding, self._slide_from = True, (disc[0], disc[1])
            return min(sides, key=lambda h: abs(wrap_angle(h - look)))
        options = [arc_detour(here, spot, disc, side) for side in (1, -1)]
        self._detour = min(options, key=lambda d: path_length(here, [*d, spot]))
        self._detour_disc = disc
        self._committed = was_sliding
        wx, wy = self._detour[0]
        return math.atan2(wy - here[1], wx - here[0])

    def _look_at(
        self, state: WorldState, view: View, pair: list[Person], ux: float, uy: float
    ) -> tuple[float, float]:
        """The heading that keeps the pair in the camera: their centre, or, when the two
        are too far apart to fit in the picture, the target; and how fast that heading
        turns as they walk (rad/s), which the turn feeds forward."""
        x, y, _ = view.pose
        bearings = [math.atan2(p.y - y, p.x - x) for p in pair]
        centre = math.atan2(uy, ux)
        spread = max((abs(wrap_angle(b - centre)) for b in bearings), default=0.0)
        target = state.person(state.target_id) if state.target_id is not None else None
        if spread <= 0.4 * self.cfg.camera_fov or target is None:
            # The (led) centre may be close even when the two are not: floor the distance
            # the line of sight's turn is figured at.
            vx, vy = self.velocity
            rho = max(math.hypot(self.centre[0] - x, self.centre[1] - y), LOOK_MIN_RANGE)
            return centre, (ux * vy - uy * vx) / rho
        dx, dy = target.x - x, target.y - y
        d2 = max(dx * dx + dy * dy, LOOK_MIN_RANGE**2)
        return math.atan2(dy, dx), (dx * target.vy - dy * target.vx) / d2

    def _pursue(
        self,
        view: View,
        pair: list[Person],
        rho: float,
        ux: float,
        uy: float,
        theta: float,
        steer: float,
        look_rate: float,
        cone: float | None = None,
    ) -> tuple[float, float]:
        """Turn to `steer`, close the distance error, and feed the pair's pace forward."""
        cfg = self.cfg
        vx, vy = self.velocity
        away = vx * ux + vy * uy  # how fast they draw away along the line of sight
        alpha = wrap_angle(steer - theta)
        omega = clip(cfg.k_alpha * alpha + look_rate, -cfg.omega_max, cfg.omega_max)
        speed = away + cfg.k_follow * (rho - self.desired)
        x, y, _ = view.pose
        nearest_pair = min(math.hypot(p.x - x, p.y - y) for p in pair)
        # Slow near others (a walker's pace is fine in free space: the pair walks it too);
        # near the pair itself only the closing speed is social.
        cap = min(
            social_speed_cap(view.nearest(frozenset(p.id for p in pair)), cfg, cfg.v_max),
            max(away, 0.0) + social_speed_cap(nearest_pair, cfg),
            cfg.v_max,
        )
        if speed >= 0.0:
            return min(speed, cap) * cone_gate(alpha, cone or cfg.follow_cone), omega
        # Too close: back off, only while facing them.
        return max(speed, cfg.v_min) * cone_gate(alpha, cfg.drive_cone), omega
