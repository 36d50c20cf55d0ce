"""How the robot behaved, from the simulator's truth: what people around a trial see.

Computed from `sim/truth` alone (robot pose, people, the pilot's target and its
goal pose), so a live recording and a lockstep collection are judged alike:

- `target_distance_m`: robot to the pilot's chosen person (mean, median);
- `in_camera_fraction`: share of steps with that person inside the RGB-D cone
  (58°, 0.5-4.5 m), i.e. on the remote visitor's screen;
- `goal_distance_m`: robot to the expert pilot's own goal pose in that state
  (what the expert would do), mean and median;
- `collision_steps`: steps in contact with a person or the furniture.

Steps with no target (between episodes, before the first choice) count only
towards `steps`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from schemas.messages import SimTruth

#: The camera cone of services/sim/sensors.py's RgbdConfig defaults.
FOV_DEG = 58.0
CAMERA_RANGE = (0.5, 4.5)


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "median": None}
    ordered = sorted(values)
    mid = len(ordered) // 2
    median = ordered[mid] if len(ordered) % 2 else (ordered[mid - 1] + ordered[mid]) / 2
    return {"mean": sum(values) / len(values), "median": median}


def in_camera(truth: SimTruth, x: float, y: float, fov_deg: float = FOV_DEG) -> bool:
    """Whether world point (x, y) is inside the robot's camera cone."""
    dx, dy = x - truth.robot.x, y - truth.robot.y
    d = math.hypot(dx, dy)
    bearing = math.remainder(math.atan2(dy, dx) - truth.robot.theta, 2 * math.pi)
    return CAMERA_RANGE[0] <= d <= CAMERA_RANGE[1] and abs(bearing) <= math.radians(fov_deg) / 2


def behaviour(truths: Sequence[SimTruth]) -> dict[str, Any]:
    """The metrics of the module docstring over `truths` (one per step)."""
    distances: list[float] = []
    goals: list[float] = []
    seen = 0
    for truth in truths:
        if truth.goal is not None:
            goals.append(math.hypot(truth.goal.x - truth.robot.x, truth.goal.y - truth.robot.y))
        target = next((p for p in truth.people if p.id == truth.target_id), None)
        if target is None:
            continue
        distances.append(math.hypot(target.x - truth.robot.x, target.y - truth.robot.y))
        seen += in_camera(truth, target.x, target.y)
    return {
        "steps": len(truths),
        "target_steps": len(distances),
        "target_distance_m": _stats(distances),
        "in_camera_fraction": seen / len(distances) if distances else None,
        "goal_distance_m": _stats(goals),
        "collision_steps": sum(1 for t in truths if t.collision),
    }
