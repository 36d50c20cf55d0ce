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
from services.sim.truth_view import CAMERA_RANGE, FOV_DEG, in_camera

__all__ = ["CAMERA_RANGE", "FOV_DEG", "behaviour", "in_camera"]


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "median": None}
    ordered = sorted(values)
    mid = len(ordered) // 2
    median = ordered[mid] if len(ordered) % 2 else (ordered[mid - 1] + ordered[mid]) / 2
    return {"mean": sum(values) / len(values), "median": median}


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
