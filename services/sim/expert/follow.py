"""The follow task (DBSoC §II-B): follow the pair, keeping them in the camera."""

from __future__ import annotations

import math

from services.sim.expert.behaviour import Behaviour, group_members, other_keepouts
from services.sim.expert.control import Pose, clip, cone_gate, social_speed_cap
from services.sim.expert.geometry import OSpace, ring_radius_at
from services.sim.expert.heading import SIDE_SWITCH_COST, Keepout, clear_heading
from services.sim.expert.navigator import Intent, Navigator, View
from services.sim.state import Person, WorldState, wrap_angle

#: The line of sight's turn rate is figured as if the pair were at least this far away.
LOOK_MIN_RANGE = 0.8
#: The clear heading is judged over a path this long at least (the pair may be close).
MIN_HORIZON = 0.8


class FollowBehaviour(Behaviour):
    """Follow the pair: head for their centre, keep the social distance, match their pace."""

    def reset(self, state: WorldState) -> None:
        self.velocity = (0.0, 0.0)
        self.centre: tuple[float, float] | None = None
        self.desired = self.cfg.follow_distance
        #: The side (+1 left, -1 right, 0 none) it last went round something on.
        self._side = 0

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
        keepouts = other_keepouts(state, view, {p.id for p in pair}, cfg)
        # How far the line of sight will turn, and so which side is the inside of their turn.
        turn = look_rate * cfg.detour_side_lookahead
        inside = 0 if abs(turn) < cfg.detour_side_turn else (1 if turn > 0.0 else -1)
        # What matters is the line of sight to the pair, not to the spot short of them.
        steer = self._clear_steer(view, keepouts, look, inside, rho)
        command = self._pursue(view, pair, rho, ux, uy, theta, steer, look_rate)
        off = wrap_angle(steer - look)
        # A turn off them to the inside of their turn turns where the camera must go next.
        leads = inside != 0 and off * inside > 0.0 and abs(off) <= abs(turn) + cfg.detour_look_limit
        if abs(off) > cfg.detour_look_limit and not leads and rho < cfg.detour_patience:
            # Going round from this close would lose sight of them: back away, facing them,
            # until going round takes a smaller turn off them (or they are far enough
            # that it must go round anyway).
            _, omega = self._pursue(view, pair, rho, ux, uy, theta, look, look_rate)
            command = (cfg.v_min * cone_gate(wrap_angle(look - theta), cfg.drive_cone), omega)
        return Intent(goal=goal, command=command)

    def _clear_steer(
        self, view: View, keepouts: list[Keepout], look: float, inside: int, rho: float
    ) -> float:
        """`look`, or the heading nearest it that keeps clear of furniture and of people
        standing (heading.py); straight away from the nearest keep-out when boxed in.
        Where keeping the soft clearance would turn the pair out of sight, it passes
        closer (at the hard clearance) if that keeps them in sight. `inside` (+1 left,
        -1 right, 0 neither) is the side the line of sight to them is turning to."""
        cfg = self.cfg
        here = view.pose[:2]
        horizon = min(cfg.detour_horizon, max(rho, MIN_HORIZON))
        # Go round on the inside of the pair's turn: on the outside, the leg comes between
        # the robot and them a second later.
        side = inside or self._side
        switch = cfg.detour_inside_cost if inside else SIDE_SWITCH_COST
        found = clear_heading(here, look, keepouts, horizon, side, switch_cost=switch)
        if found is not None and abs(wrap_angle(found[0] - look)) > cfg.detour_look_limit:
            tight = clear_heading(
                here, look, keepouts, horizon, side, soft_cost=0.0, switch_cost=switch
            )
            if tight is not None and abs(wrap_angle(tight[0] - look)) <= cfg.detour_look_limit:
                found = tight
        if found is None:
            nearest = min(keepouts, key=lambda k: math.dist((k.x, k.y), here))
            return math.atan2(here[1] - nearest.y, here[0] - nearest.x)
        steer, side = found
        if side != 0:
            self._side = side
        elif not any(math.dist((k.x, k.y), here) < horizon + k.soft for k in keepouts):
            self._side = 0  # nothing near: the next thing in the way may be gone round either way
        return steer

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
            return min(speed, cap) * cone_gate(alpha, cfg.follow_cone), omega
        # Too close: back off, only while facing them.
        return max(speed, cfg.v_min) * cone_gate(alpha, cfg.drive_cone), omega
