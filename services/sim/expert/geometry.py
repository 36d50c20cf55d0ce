"""Social geometry the pilot reasons with: o-spaces, spots on a group's circle, detours.

Plain functions on floats and small numpy arrays, world frame throughout. The pilot
sees ground truth, as the human pilot saw the room, but it *estimates* an o-space
from the people's positions and facings, as a person would, rather than reading the
scenario's own circle.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.sim.state import wrap_angle

#: A disc to keep out of: (cx, cy, radius).
Circle = tuple[float, float, float]
#: A room rectangle the robot's centre must stay in: (xmin, ymin, xmax, ymax).
Bounds = tuple[float, float, float, float]


@dataclass(frozen=True)
class OSpace:
    """An F-formation's shared space: its centre and the members' mean distance to it."""

    cx: float
    cy: float
    radius: float


def estimate_ospace(
    points: Sequence[tuple[float, float]],
    headings: Sequence[float],
    prior_radius: float,
    prior_weight: float = 0.15,
) -> OSpace:
    """The point the members' facing rays meet at, with a weak pull to their 'votes'.

    Least squares over the perpendicular distances to every facing ray (people face
    the o-space centre); each member also votes for the point a radius ahead of them,
    weakly, which fixes the centre where rays cannot: one person, a vis-à-vis pair
    (collinear rays), people side by side (parallel rays). The votes first use
    `prior_radius`, then the radius that first estimate gives, so that they do not bias
    a well-posed estimate towards the prior.
    """
    if not points:
        raise ValueError("an o-space needs at least one member")
    cx, cy = _ray_meeting(points, headings, prior_radius, prior_weight)
    if len(points) == 1:
        return OSpace(cx, cy, prior_radius)
    radius = _mean_distance(points, cx, cy)
    cx, cy = _ray_meeting(points, headings, radius, prior_weight)
    return OSpace(cx, cy, _mean_distance(points, cx, cy))


def _ray_meeting(
    points: Sequence[tuple[float, float]],
    headings: Sequence[float],
    vote_radius: float,
    vote_weight: float,
) -> tuple[float, float]:
    a11 = a12 = a22 = b1 = b2 = 0.0
    for (px, py), heading in zip(points, headings, strict=True):
        fx, fy = math.cos(heading), math.sin(heading)
        # I - f f^T projects onto the ray's normal: distance of c from the ray's line.
        n11, n12, n22 = 1.0 - fx * fx, -fx * fy, 1.0 - fy * fy
        vx, vy = px + vote_radius * fx, py + vote_radius * fy
        a11 += n11 + vote_weight
        a12 += n12
        a22 += n22 + vote_weight
        b1 += n11 * px + n12 * py + vote_weight * vx
        b2 += n12 * px + n22 * py + vote_weight * vy
    det = a11 * a22 - a12 * a12
    cx = (a22 * b1 - a12 * b2) / det
    cy = (a11 * b2 - a12 * b1) / det
    if _in_front_of_most(points, headings, cx, cy):
        return cx, cy
    # Rays meeting behind people (they face away from each other): no shared space
    # there; the votes alone.
    n = len(points)
    cx = sum(px + vote_radius * math.cos(h) for (px, _), h in zip(points, headings, strict=True))
    cy = sum(py + vote_radius * math.sin(h) for (_, py), h in zip(points, headings, strict=True))
    return cx / n, cy / n


def _mean_distance(points: Sequence[tuple[float, float]], cx: float, cy: float) -> float:
    return sum(math.hypot(px - cx, py - cy) for px, py in points) / len(points)


def _in_front_of_most(
    points: Sequence[tuple[float, float]], headings: Sequence[float], cx: float, cy: float
) -> bool:
    ahead = 0
    for (px, py), h in zip(points, headings, strict=True):
        if (cx - px) * math.cos(h) + (cy - py) * math.sin(h) > 0.0:
            ahead += 1
    return 2 * ahead >= len(points)


@dataclass(frozen=True)
class RingSpot:
    """A candidate pose on a group's circle and what makes it good or bad."""

    x: float
    y: float
    theta: float
    #: Angle around the o-space centre to the nearest member: how free the spot is.
    gap: float
    #: Distance from the centre; at least the members' radius, more to keep distance.
    radius: float
    #: The closest anyone stands to it.
    clearance: float
    score: float


@dataclass(frozen=True)
class RingRules:
    """What a spot on the circle must satisfy and how spots are ranked."""

    social_distance: float
    max_ring_offset: float
    ring_offset_cost: float
    travel_cost: float
    bounds: Bounds
    clutter_distance: float


def ring_radii(
    angles: np.ndarray,
    space: OSpace,
    people: np.ndarray,
    distance: float,
) -> np.ndarray:
    """For each angle, the least radius >= the o-space's at which nobody is closer than
    `distance`.

    Along the ray at angle a, person p is too close for r in (u·p - s, u·p + s), with
    s = sqrt((u·p)^2 - |p|^2 + d^2); pushing r to the top of any interval it lies in
    until it lies in none gives the least admissible radius (at most one push per person).
    """
    r = np.full(angles.shape, space.radius)
    if len(people) == 0:
        return r
    rel = people - np.array([space.cx, space.cy])  # (N, 2)
    u = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (K, 2)
    up = u @ rel.T  # (K, N)
    disc = up * up - np.einsum("ij,ij->i", rel, rel)[None, :] + distance * distance
    root = np.sqrt(np.maximum(disc, 0.0))
    lo = np.where(disc > 0.0, up - root, np.inf)
    hi = up + root
    for _ in range(len(people)):
        inside = (lo < r[:, None]) & (r[:, None] < hi)
        if not inside.any():
            break
        r = np.maximum(r, np.where(inside, hi, -np.inf).max(axis=1))
    return r


def angular_gaps(angles: np.ndarray, member_angles: np.ndarray) -> np.ndarray:
    """For each angle, the angle around the centre to the nearest member (pi if none)."""
    if len(member_angles) == 0:
        return np.full(angles.shape, math.pi)
    diff = np.abs((angles[:, None] - member_angles[None, :] + math.pi) % (2 * math.pi) - math.pi)
    return diff.min(axis=1)


def best_ring_spot(
    space: OSpace,
    member_angles: np.ndarray,
    people: np.ndarray,
    clutter: np.ndarray,
    robot_xy: tuple[float, float],
    rules: RingRules,
    step: float,
) -> RingSpot | None:
    """The best pose on the group's circle: in the largest gap, at social distance from
    everyone, inside the room, facing the o-space centre; None if no angle admits one."""
    angles = np.arange(0.0, 2 * math.pi, step)
    radii = ring_radii(angles, space, people, rules.social_distance)
    xs = space.cx + radii * np.cos(angles)
    ys = space.cy + radii * np.sin(angles)
    xmin, ymin, xmax, ymax = rules.bounds
    ok = (radii <= space.radius + rules.max_ring_offset) & (xs >= xmin) & (xs <= xmax)
    ok &= (ys >= ymin) & (ys <= ymax)
    if len(clutter):
        d2 = (xs[:, None] - clutter[None, :, 0]) ** 2 + (ys[:, None] - clutter[None, :, 1]) ** 2
        ok &= d2.min(axis=1) >= rules.clutter_distance**2
    if not ok.any():
        return None
    gaps = angular_gaps(angles, member_angles)
    travel = np.hypot(xs - robot_xy[0], ys - robot_xy[1])
    scores = gaps - rules.ring_offset_cost * (radii - space.radius) - rules.travel_cost * travel
    scores = np.where(ok, scores, -np.inf)
    k = int(np.argmax(scores))
    x, y = float(xs[k]), float(ys[k])
    return RingSpot(
        x=x,
        y=y,
        theta=math.atan2(space.cy - y, space.cx - x),
        gap=float(gaps[k]),
        radius=float(radii[k]),
        clearance=float(np.hypot(people[:, 0] - x, people[:, 1] - y).min())
        if len(people)
        else math.inf,
        score=float(scores[k]),
    )


def ring_radius_at(
    angle: float, space: OSpace, people: Sequence[tuple[float, float]], distance: float
) -> float:
    """`ring_radii` for one angle, in plain Python: cheap enough to run every step."""
    ux, uy = math.cos(angle), math.sin(angle)
    intervals = []
    for px, py in people:
        rx, ry = px - space.cx, py - space.cy
        up = ux * rx + uy * ry
        disc = up * up - (rx * rx + ry * ry) + distance * distance
        if disc > 0.0:
            root = math.sqrt(disc)
            intervals.append((up - root, up + root))
    r = space.radius
    for _ in range(len(intervals)):
        pushed = max((hi for lo, hi in intervals if lo < r < hi), default=None)
        if pushed is None:
            break
        r = pushed
    return r


def angular_gap_at(angle: float, member_angles: Sequence[float]) -> float:
    """`angular_gaps` for one angle."""
    return min(
        (abs(wrap_angle(angle - a)) for a in member_angles),
        default=math.pi,
    )


def assess_spot(
    x: float,
    y: float,
    space: OSpace,
    member_angles: Sequence[float],
    people: Sequence[tuple[float, float]],
    robot_xy: tuple[float, float],
    rules: RingRules,
) -> tuple[RingSpot, float]:
    """A given spot scored as best_ring_spot scores candidates, and the radius the group
    would now want at its angle (to tell when the group has grown or shrunk under it)."""
    angle = math.atan2(y - space.cy, x - space.cx)
    radius = math.hypot(x - space.cx, y - space.cy)
    gap = angular_gap_at(angle, member_angles)
    wanted = ring_radius_at(angle, space, people, rules.social_distance)
    travel = math.hypot(x - robot_xy[0], y - robot_xy[1])
    score = (
        gap - rules.ring_offset_cost * max(0.0, radius - space.radius) - rules.travel_cost * travel
    )
    clearance = min((math.hypot(px - x, py - y) for px, py in people), default=math.inf)
    spot = RingSpot(
        x=x,
        y=y,
        theta=math.atan2(space.cy - y, space.cx - x),
        gap=gap,
        radius=radius,
        clearance=clearance,
        score=score,
    )
    return spot, wanted


def in_bounds(x: float, y: float, bounds: Bounds) -> bool:
    return bounds[0] <= x <= bounds[2] and bounds[1] <= y <= bounds[3]


def clamp_to_bounds(x: float, y: float, bounds: Bounds) -> tuple[float, float]:
    return min(max(x, bounds[0]), bounds[2]), min(max(y, bounds[1]), bounds[3])


# --- Detours around discs: a small waypoint planner.


def segment_distance(
    ax: float, ay: float, bx: float, by: float, px: float, py: float
) -> tuple[float, float]:
    """Distance from point p to segment ab, and the segment parameter of the closest point."""
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
    return math.hypot(ax + t * dx - px, ay + t * dy - py), t


def first_blocking(
    start: tuple[float, float], goal: tuple[float, float], circles: Sequence[Circle]
) -> int | None:
    """Index of the first disc the segment start→goal cuts, nearest the start.

    A disc the start or the goal lies in (the robot on a group's circle, a spot on it)
    blocks only a segment that goes deeper into it than they are (0.2 m of slack): a
    step along the circle or straight out of it is allowed, a crossing is not.
    """
    best, best_entry = None, math.inf
    length = math.hypot(goal[0] - start[0], goal[1] - start[1])
    for i, (cx, cy, r) in enumerate(circles):
        d, t = segment_distance(start[0], start[1], goal[0], goal[1], cx, cy)
        limit = min(
            r,
            math.hypot(start[0] - cx, start[1] - cy) - 0.2,
            math.hypot(goal[0] - cx, goal[1] - cy) - 0.2,
        )
        if d >= limit:
            continue
        # Rank by where the segment enters the disc, not by its closest approach: a big
        # disc is met before a small one inside it.
        entry = t * length - math.sqrt(max(0.0, r * r - d * d))
        if entry < best_entry:
            best, best_entry = i, entry
    return best


def cuts(start: tuple[float, float], goal: tuple[float, float], circle: Circle) -> bool:
    """Whether going straight from start to goal enters deeper into the disc than either
    end: a robot already inside may leave or go round, not cross."""
    cx, cy, r = circle
    d, t = segment_distance(start[0], start[1], goal[0], goal[1], cx, cy)
    return 0.0 < t < 1.0 and d < r


def arc_detour(
    start: tuple[float, float],
    goal: tuple[float, float],
    circle: Circle,
    side: int,
    max_step: float = math.radians(40.0),
) -> list[tuple[float, float]]:
    """Waypoints from start round the disc (side +1 counter-clockwise, -1 clockwise) to
    where the goal is visible, or, for a goal inside the disc, to the goal's bearing (the
    last leg then enters radially, as one joins a group from outside its circle)."""
    cx, cy, r = circle
    a_s = math.atan2(start[1] - cy, start[0] - cx)
    d_s = math.hypot(start[0] - cx, start[1] - cy)
    a_g = math.atan2(goal[1] - cy, goal[0] - cx)
    d_g = math.hypot(goal[0] - cx, goal[1] - cy)
    t_s = math.acos(min(1.0, r / d_s)) if d_s > r else 0.0
    t_g = math.acos(min(1.0, r / d_g)) if d_g > r else 0.0
    begin = a_s + side * t_s
    end = a_g - side * t_g
    sweep = (side * (end - begin)) % (2 * math.pi)
    steps = max(1, math.ceil(sweep / max_step))
    # Chords between waypoints on a circle of radius R dip to R cos(step/2): lift them.
    radius = r / math.cos(sweep / steps / 2) * 1.03
    return [
        (
            cx + radius * math.cos(begin + side * sweep * k / steps),
            cy + radius * math.sin(begin + side * sweep * k / steps),
        )
        for k in range(steps + 1)
    ]


def plan_path(
    start: tuple[float, float],
    goal: tuple[float, float],
    circles: Sequence[Circle],
    bounds: Bounds,
    depth: int = 3,
) -> list[tuple[float, float]]:
    """Waypoints (ending at the goal) from start to goal, round any disc in the way.

    Detours go round the first disc the straight line cuts, on the side that is
    shorter and stays in the room and out of other discs; each leg is refined the same
    way, `depth` levels deep. Good enough for a few people and groups in a room, and
    cheap (no grid).
    """
    hit = first_blocking(start, goal, circles)
    if hit is None or depth == 0:
        return [goal]
    options = []
    for side in (1, -1):
        detour = arc_detour(start, goal, circles[hit], side)
        others = [c for i, c in enumerate(circles) if i != hit]
        bad = sum(
            not in_bounds(x, y, bounds)
            or any(math.hypot(x - cx, y - cy) < r for cx, cy, r in others)
            for x, y in detour
        )
        options.append((bad, _polyline_length([start, *detour, goal]), detour))
    _, _, detour = min(options, key=lambda o: (o[0], o[1]))
    path: list[tuple[float, float]] = []
    here = start
    for point in [*detour, goal]:
        path.extend(plan_path(here, point, circles, bounds, depth - 1))
        here = point
    return path


def _polyline_length(points: Sequence[tuple[float, float]]) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points))


def path_length(start: tuple[float, float], path: Sequence[tuple[float, float]]) -> float:
    return _polyline_length([start, *path])


def bearing(from_x: float, from_y: float, to_x: float, to_y: float) -> float:
    return math.atan2(to_y - from_y, to_x - from_x)


def heading_error(target: float, theta: float) -> float:
    return wrap_angle(target - theta)
