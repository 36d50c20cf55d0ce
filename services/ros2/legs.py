"""People from a 2D laser scan: a simple leg detector, so a ROS LaserScan becomes the
stack's laser Detections (what services/sim/sensors.py's laser people detector gives).

The method, classic and documented rather than learnt:
1. valid ranges only (finite, within range_min..min(range_max, max_range));
2. split the scan into segments wherever two neighbouring points are more than
   `jump` m apart (a break in the surface);
3. a segment is a leg if its width (first to last point) is leg-sized,
   `leg_min`..`leg_max` m, its outline at most twice that, it has at least
   `min_points` points, and it stands in
   front of its neighbours (each more than `jump` m farther, or no return);
4. legs whose centres are within `pair_distance` are one person, at the
   midpoint (confidence 0.9); a leg alone is a person too, at its centre
   (confidence 0.5: a person seen side-on or with one leg hidden).

Furniture legs fool it as they fool the simulated detector, which is why the
tracker weighs laser detections below RGB-D ones.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from schemas.messages import Detection


@dataclass(frozen=True)
class LegConfig:
    max_range: float = 8.0
    jump: float = 0.12
    leg_min: float = 0.05
    leg_max: float = 0.25
    min_points: int = 2
    pair_distance: float = 0.6


def points(scan: Any, config: LegConfig) -> list[tuple[float, float] | None]:
    """The scan's points in the sensor frame; None where a range is not valid."""
    top = min(float(scan.range_max), config.max_range)
    out: list[tuple[float, float] | None] = []
    for i, r in enumerate(scan.ranges):
        r = float(r)
        if not (math.isfinite(r) and scan.range_min <= r <= top):
            out.append(None)
            continue
        angle = scan.angle_min + i * scan.angle_increment
        out.append((r * math.cos(angle), r * math.sin(angle)))
    return out


def legs(scan: Any, config: LegConfig) -> list[tuple[float, float]]:
    """Centres of the leg-sized foreground segments of `scan`."""
    pts = points(scan, config)
    ranges = [math.hypot(*p) if p is not None else math.inf for p in pts]
    found: list[tuple[float, float]] = []
    start = 0
    for end in range(1, len(pts) + 1):
        p, q = pts[end - 1], pts[end] if end < len(pts) else None
        if q is not None and p is not None and math.dist(p, q) <= config.jump:
            continue  # same surface: the segment goes on
        segment = [x for x in pts[start:end] if x is not None]
        if _is_leg(segment, ranges, start, end, config):
            found.append(
                (
                    sum(x for x, _ in segment) / len(segment),
                    sum(y for _, y in segment) / len(segment),
                )
            )
        start = end
    return found


def _is_leg(
    segment: list[tuple[float, float]], ranges: list[float], start: int, end: int, cfg: LegConfig
) -> bool:
    """Leg-sized, and in front of what is beside it: a gap of wall seen between two legs
    is leg-sized too, but its neighbours are nearer than it."""
    if len(segment) < cfg.min_points:
        return False
    if not cfg.leg_min <= math.dist(segment[0], segment[-1]) <= cfg.leg_max:
        return False
    # Its outline is a short arc too (a whole wall round the robot starts and ends together).
    if sum(math.dist(a, b) for a, b in itertools.pairwise(segment)) > 2 * cfg.leg_max:
        return False
    near = min(ranges[start:end])
    beside = [ranges[i] for i in (start - 1, end) if 0 <= i < len(ranges)]
    return all(r > near + cfg.jump for r in beside)


def people(scan: Any, config: LegConfig | None = None) -> list[Detection]:
    """Leg pairs and lone legs as person detections, nearest pairs first (greedy)."""
    config = config or LegConfig()
    remaining = legs(scan, config)
    pairs = sorted(
        (math.dist(a, b), i, j)
        for i, a in enumerate(remaining)
        for j, b in enumerate(remaining)
        if i < j and math.dist(a, b) <= config.pair_distance
    )
    used: set[int] = set()
    out: list[Detection] = []
    for _, i, j in pairs:
        if i in used or j in used:
            continue
        used |= {i, j}
        (ax, ay), (bx, by) = remaining[i], remaining[j]
        out.append(Detection(x=(ax + bx) / 2, y=(ay + by) / 2, confidence=0.9))
    for k, (x, y) in enumerate(remaining):
        if k not in used:
            out.append(Detection(x=x, y=y, confidence=0.5))
    return out
