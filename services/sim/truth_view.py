"""What the robot could see and how close it is, read off a `SimTruth` message.

Shared by the expert's takeover rule (services/sim/expert/takeover.py) and the
evaluation's metrics, which judge a recording by its truth alone:
- `in_camera`: a world point inside the RGB-D cone (the sensors' defaults:
  58° field of view, 0.5-4.5 m), i.e. on the remote visitor's screen;
- `gap`: the distance between the robot's body and a person's (centre distance
  less both radii; 0 at contact).
"""

from __future__ import annotations

import math

from schemas.messages import PersonTruth, SimTruth
from services.sim.scenarios.approach import ApproachConfig
from services.sim.sensors import RgbdConfig
from services.sim.world import WorldConfig

_RGBD = RgbdConfig()
FOV_DEG = _RGBD.fov_deg
CAMERA_RANGE = (_RGBD.range_min, _RGBD.range_max)
ROBOT_RADIUS = WorldConfig().robot.radius
PERSON_RADIUS = WorldConfig().person_radius
#: The approach scenario's legs: the go leg ends this close to the target, the return
#: leg this close to the start.
REACH_DISTANCE = ApproachConfig().reach_distance
RETURN_DISTANCE = ApproachConfig().return_distance


def in_camera(truth: SimTruth, x: float, y: float, fov_deg: float = FOV_DEG) -> bool:
    """Whether world point (x, y) is inside the robot's camera cone."""
    dx, dy = x - truth.robot.x, y - truth.robot.y
    d = math.hypot(dx, dy)
    bearing = math.remainder(math.atan2(dy, dx) - truth.robot.theta, 2 * math.pi)
    return CAMERA_RANGE[0] <= d <= CAMERA_RANGE[1] and abs(bearing) <= math.radians(fov_deg) / 2


def gap(truth: SimTruth, person: PersonTruth) -> float:
    """Distance between the robot's body and the person's (0 at contact)."""
    d = math.hypot(person.x - truth.robot.x, person.y - truth.robot.y)
    return max(0.0, d - ROBOT_RADIUS - PERSON_RADIUS)


def target_of(truth: SimTruth) -> PersonTruth | None:
    """The pilot's chosen person, if any."""
    return next((p for p in truth.people if p.id == truth.target_id), None)


def group_of_target(truth: SimTruth) -> list[PersonTruth]:
    """The target and the people of its group (the target alone if it has none)."""
    target = target_of(truth)
    if target is None:
        return []
    if target.group is None:
        return [target]
    return [p for p in truth.people if p.group == target.group]
